"""Rotary-wing propulsion power and per-slot energy (seed paper eq. (5)).

Model: Zeng, Xu, Zhang, "Energy Minimization for Wireless Communication With
Rotary-Wing UAV", IEEE TWC 18(4) 2019, eq. (12):

    P(V) = P0 (1 + 3 V^2 / Utip^2)
         + Pi (sqrt(1 + V^4 / (4 v0^4)) - V^2 / (2 v0^2))^(1/2)
         + 1/2 d0 rho s A V^3,

with P0 = delta/8 rho s A Omega^3 R^3 (blade profile) and
Pi = (1 + k) W^(3/2) / sqrt(2 rho A) (induced), both in hover.

Variants (``variant=``):
- ``"zeng"``: eq. (12) above (default).
- ``"paper_eq5"``: the seed's eq. (5) as printed, i.e. the induced term
  without the outer square root. It underestimates the induced power at speed.

The optimal speeds have no closed form; they are found numerically by a grid
search refined with golden-section search (pure numpy, no scipy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.81
VARIANTS = ("zeng", "paper_eq5")
# What a change of the flight between slots costs on top of P(V) (slot_energy_j).
ACCELERATION_MODELS = ("none", "speed", "vector")

# Search range for the optimal speeds: well past any rotary-wing cruise speed.
_SEARCH_MAX_SPEED_MPS = 60.0
_GRID_POINTS = 6001
_GOLDEN_ITERS = 80


@dataclass(frozen=True)
class RotaryWingParams:
    """Rotary-wing aircraft parameters; defaults are Zeng et al. 2019, Table I."""

    weight_n: float = 20.0  # W, aircraft weight in N
    air_density_kg_m3: float = 1.225  # rho
    rotor_radius_m: float = 0.4  # R
    rotor_disc_area_m2: float = 0.503  # A = pi R^2
    blade_angular_velocity_rad_s: float = 300.0  # Omega
    tip_speed_mps: float = 120.0  # Utip = Omega R
    rotor_solidity: float = 0.05  # s = b c / (pi R)
    fuselage_drag_ratio: float = 0.6  # d0 = S_FP / (s A)
    induced_power_correction: float = 0.1  # k
    profile_drag_coefficient: float = 0.012  # delta
    mean_induced_velocity_hover_mps: float = 4.03  # v0 = sqrt(W / (2 rho A))
    # Documentation only (they enter through s and d0 above):
    num_blades: int = 4  # b
    blade_chord_m: float = 0.0157  # c
    fuselage_flat_plate_area_m2: float = 0.0151  # S_FP

    def __post_init__(self):
        for name in (
            "weight_n",
            "air_density_kg_m3",
            "rotor_radius_m",
            "rotor_disc_area_m2",
            "blade_angular_velocity_rad_s",
            "tip_speed_mps",
            "rotor_solidity",
            "fuselage_drag_ratio",
            "profile_drag_coefficient",
            "mean_induced_velocity_hover_mps",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        k = self.induced_power_correction
        if not (np.isfinite(k) and k >= 0):
            raise ValueError(f"induced_power_correction must be >= 0, got {k!r}")

    @property
    def blade_profile_power_w(self) -> float:
        """P0 = delta/8 rho s A Omega^3 R^3 (Zeng eq. (12)); 79.86 W for Table I."""
        return (
            self.profile_drag_coefficient
            / 8.0
            * self.air_density_kg_m3
            * self.rotor_solidity
            * self.rotor_disc_area_m2
            * self.blade_angular_velocity_rad_s**3
            * self.rotor_radius_m**3
        )

    @property
    def induced_power_w(self) -> float:
        """Pi = (1 + k) W^1.5 / sqrt(2 rho A) (Zeng eq. (12)); 88.63 W for Table I."""
        return (
            (1.0 + self.induced_power_correction)
            * self.weight_n**1.5
            / np.sqrt(2.0 * self.air_density_kg_m3 * self.rotor_disc_area_m2)
        )

    @property
    def mass_kg(self) -> float:
        """m = W / g, used by the acceleration (kinetic-energy) costs."""
        return self.weight_n / GRAVITY_MPS2


ZENG_TABLE_I = RotaryWingParams()


def _check_variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    return variant


def _speed(name: str, speed_mps) -> np.ndarray:
    v = np.asarray(speed_mps, dtype=np.float64)
    if not np.all(np.isfinite(v) & (v >= 0.0)):
        raise ValueError(f"{name} must be finite and >= 0 (m/s)")
    return v


def _power(v: np.ndarray, p: RotaryWingParams, variant: str) -> np.ndarray:
    v2 = v * v
    v0_2 = p.mean_induced_velocity_hover_mps**2
    profile = p.blade_profile_power_w * (1.0 + 3.0 * v2 / p.tip_speed_mps**2)
    # sqrt(1 + x^2) - x with x = V^2/(2 v0^2), written as 1/(sqrt(1 + x^2) + x):
    # same value, no cancellation at high speed.
    x = v2 / (2.0 * v0_2)
    bracket = 1.0 / (np.sqrt(1.0 + x * x) + x)
    induced = p.induced_power_w * (np.sqrt(bracket) if variant == "zeng" else bracket)
    parasite = (
        0.5
        * p.fuselage_drag_ratio
        * p.air_density_kg_m3
        * p.rotor_solidity
        * p.rotor_disc_area_m2
        * v2
        * v
    )
    return profile + induced + parasite


def power_unchecked(speed_mps: np.ndarray, params: RotaryWingParams, variant: str) -> np.ndarray:
    """:func:`rotary_wing_power_w` on trusted float64 speeds and a known variant."""
    return _power(speed_mps, params, variant)


def rotary_wing_power_w(speed_mps, params: RotaryWingParams = ZENG_TABLE_I, variant="zeng"):
    """Propulsion power at constant level speed (Zeng eq. (12); seed eq. (5)).

    speed_mps: (...) float, horizontal speed V in m/s, >= 0.
    params: aircraft parameters (default Zeng Table I).
    variant: ``"zeng"`` (default) or ``"paper_eq5"`` (see module docstring).
    Returns (...) float64, power in W.
    """
    _check_variant(variant)
    return _power(_speed("speed_mps", speed_mps), params, variant)


def hover_power_w(params: RotaryWingParams = ZENG_TABLE_I) -> float:
    """Hover power P(0) = P0 + Pi (both variants agree); 168.49 W for Table I."""
    return float(params.blade_profile_power_w + params.induced_power_w)


def _golden_min(f, lo: float, hi: float, iters: int = _GOLDEN_ITERS) -> float:
    """Golden-section search of a unimodal f on [lo, hi]."""
    inv_phi = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - inv_phi * (b - a), a + inv_phi * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - inv_phi * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + inv_phi * (b - a)
            fd = f(d)
    return 0.5 * (a + b)


def _argmin_speed(objective, v_min: float) -> float:
    # A fine grid finds the basin (no unimodality assumption); golden-section
    # search then refines inside the two neighbouring grid cells.
    grid = np.linspace(v_min, _SEARCH_MAX_SPEED_MPS, _GRID_POINTS)
    i = int(np.argmin(objective(grid)))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    return _golden_min(lambda v: float(objective(np.float64(v))), float(lo), float(hi))


def min_power_speed_mps(params: RotaryWingParams = ZENG_TABLE_I, variant="zeng") -> float:
    """Speed minimising P(V) (the maximum-endurance speed); ~10.2 m/s for Table I."""
    _check_variant(variant)
    return _argmin_speed(lambda v: _power(v, params, variant), 0.0)


def max_range_speed_mps(params: RotaryWingParams = ZENG_TABLE_I, variant="zeng") -> float:
    """Speed minimising energy per metre P(V)/V (maximum range); ~18.3 m/s for Table I."""
    _check_variant(variant)
    return _argmin_speed(lambda v: _power(v, params, variant) / v, 1e-3)


def speed_change_work_j(speed_mps, previous_speed_mps, mass_kg: float) -> np.ndarray:
    """``1/2 m |V^2 - V_prev^2|``: the kinetic-energy change from the speeds alone.

    Charged for speeding up and slowing down alike, but blind to the direction: a turn
    or a reversal at constant speed costs nothing (the ``"speed"`` model).
    """
    v = _speed("speed_mps", speed_mps)
    v_prev = _speed("previous_speed_mps", previous_speed_mps)
    return 0.5 * float(mass_kg) * np.abs(v * v - v_prev * v_prev)


def velocity_change_work_j(velocity_mps, previous_velocity_mps, mass_kg: float) -> np.ndarray:
    """Work to change the velocity *vector* from ``v0`` to ``v1`` (the ``"vector"`` model).

    Newton's second law: the net force F = m a does work at the rate ``m a . v``. With
    the change made at constant acceleration, ``v(tau) = v0 + tau dv`` (dv = v1 - v0,
    tau in [0, 1]), and braking work charged like driving work (a multirotor spends
    thrust to slow down and recovers nothing), the cost is

        m int_0^1 |a . v| dt = m int_0^1 |A + B tau| dtau,   A = dv . v0,  B = |dv|^2,

    which is ``1/2 m | |v1|^2 - |v0|^2 |`` (the speed model) when ``A + B tau`` keeps its
    sign, and ``m (A^2 + (A + B)^2) / (2 B)`` when it changes sign at tau = -A / B in
    (0, 1). So a straight line at constant speed costs 0, a start or stop 1/2 m V^2,
    a 90 degree turn at speed V 1/2 m V^2 and a 180 degree reversal m V^2 (stop, then
    start again).

    velocity_mps, previous_velocity_mps: (..., D) float, finite (D = 2 or 3).
    Returns (...) float64 in J.
    """
    v1 = np.asarray(velocity_mps, dtype=np.float64)
    v0 = np.asarray(previous_velocity_mps, dtype=np.float64)
    if v1.shape != v0.shape or v1.ndim < 1:
        raise ValueError(f"velocity_mps {v1.shape} and previous_velocity_mps {v0.shape} must "
                         "have the same shape (..., D)")
    if not (np.all(np.isfinite(v1)) and np.all(np.isfinite(v0))):
        raise ValueError("velocity_mps and previous_velocity_mps must be finite (m/s)")
    return _velocity_change_work(v1, v0, float(mass_kg))


def _velocity_change_work(v1: np.ndarray, v0: np.ndarray, mass_kg: float) -> np.ndarray:
    dv = v1 - v0
    a = (dv * v0).sum(axis=-1)
    b = (dv * dv).sum(axis=-1)
    same_sign = (a >= 0.0) | (a + b <= 0.0)  # the root -A/B is outside (0, 1)
    one_piece = np.abs(a + 0.5 * b)
    two_pieces = (a * a + (a + b) ** 2) / (2.0 * np.where(same_sign, 1.0, b))
    return mass_kg * np.where(same_sign, one_piece, two_pieces)


def velocity_change_work_unchecked(v1: np.ndarray, v0: np.ndarray, mass_kg: float):
    """:func:`velocity_change_work_j` on trusted float64 (B, D) arrays."""
    return _velocity_change_work(v1, v0, mass_kg)


def slot_energy_j(
    speed_mps,
    slot_s: float,
    params: RotaryWingParams = ZENG_TABLE_I,
    variant="zeng",
    previous_speed_mps=None,
    include_acceleration: bool = False,
    acceleration: str | None = None,
    velocity_mps=None,
    previous_velocity_mps=None,
):
    """Propulsion energy of one slot flown at constant speed.

    speed_mps: (...) float, speed during the slot in m/s, >= 0 (0 = hover).
    slot_s: slot length in s, > 0.
    params, variant: as :func:`rotary_wing_power_w`.
    acceleration: what the change from the previous slot's flight costs on top:
    ``"none"`` (the paper's steady-flight eq. (5) alone: Zeng's eq. (12) holds for
    steady flight), ``"speed"`` (:func:`speed_change_work_j`, needs
    ``previous_speed_mps``) or ``"vector"`` (:func:`velocity_change_work_j`, needs
    ``velocity_mps`` and ``previous_velocity_mps`` of shape (..., D)).
    include_acceleration: the older switch, True = ``"speed"``.
    Returns (...) float64, energy in J: ``P(V) slot_s`` (+ the acceleration cost).
    """
    if not (np.isfinite(slot_s) and slot_s > 0):
        raise ValueError(f"slot_s must be finite and > 0 (s), got {slot_s!r}")
    if acceleration is None:
        acceleration = "speed" if include_acceleration else "none"
    if acceleration not in ACCELERATION_MODELS:
        raise ValueError(f"acceleration must be one of {ACCELERATION_MODELS}, got "
                         f"{acceleration!r}")
    energy = rotary_wing_power_w(speed_mps, params, variant) * float(slot_s)
    if acceleration == "speed":
        if previous_speed_mps is None:
            raise ValueError("previous_speed_mps is required for the 'speed' acceleration cost")
        energy = energy + speed_change_work_j(speed_mps, previous_speed_mps, params.mass_kg)
    elif acceleration == "vector":
        if velocity_mps is None or previous_velocity_mps is None:
            raise ValueError("velocity_mps and previous_velocity_mps are required for the "
                             "'vector' acceleration cost")
        energy = energy + velocity_change_work_j(velocity_mps, previous_velocity_mps,
                                                 params.mass_kg)
    return energy
