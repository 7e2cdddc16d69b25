"""The world: a batched, pure transition over B independent copies.

``reset_world`` and ``step_world`` are pure functions of (state, action,
params, rng): the environment classes are thin shells around them
(ARCHITECTURE habit 3). Everything is vectorised over the batch rows; the only
randomness comes from the ``BatchRng`` passed in, and the *number and shape*
of random draws depend on the scenario only, never on the data, so row ``i``
of a batch evolves exactly like a one-row batch with the same seed.

Order of one slot (paper Sec. II, Algorithm 1):
1. apply the action: UAV move, RIS phase deltas, power deltas (eq. 21d, 21f);
2. users move (random walk or trace);
3. draw the channels at the new positions (eqs. 1-4, 7-8);
4. ZF precoding and rates, OMA (eqs. 9-11) or NOMA with the decoding order
   (eqs. 15-21e);
5. propulsion energy of the slot (eq. 5) and the reward (eqs. 24-25).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, fields

import numpy as np
from uavris_common.config import ScenarioConfig

from .layout import MOVE_DIRECTIONS, ActionLayout, ObservationLayout
from .physics import energy, links, mobility, noma, oma, radiomap, ris
from .physics.rng import BatchRng, polar_from_words, uniform_from_words

SPEED_OF_LIGHT_MPS = 299_792_458.0

_FACING = {
    # outward normal, horizontal axis of the UPA along the facade
    "+x": (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])),
    "-x": (np.array([-1.0, 0, 0]), np.array([0, 1.0, 0])),
    "+y": (np.array([0, 1.0, 0]), np.array([1.0, 0, 0])),
    "-y": (np.array([0, -1.0, 0]), np.array([1.0, 0, 0])),
}


def _db_to_lin(db):
    return 10.0 ** (np.asarray(db, dtype=np.float64) / 10.0)


@dataclass(frozen=True)
class WorldParams:
    """Everything derived once from a ScenarioConfig (arrays, units in names)."""

    scenario: ScenarioConfig
    actions: ActionLayout
    observations: ObservationLayout
    num_users: int
    num_antennas: int
    num_elements: int
    num_clusters: int
    area_min_m: np.ndarray
    area_max_m: np.ndarray
    user_min_m: np.ndarray  # (2,) corners of the users' region (the area or a hot-spot)
    user_max_m: np.ndarray
    altitude_m: float
    move_step_m: float
    slot_s: float
    wavelength_m: float
    noise_w: float
    bandwidth_hz: float
    max_tx_power_w: float
    power_step_w: float
    rate_min_bps: float
    ris_position_m: np.ndarray
    ris_normal: np.ndarray
    ris_axis_h: np.ndarray
    ris_axis_v: np.ndarray
    buildings: radiomap.BuildingMap | None
    propulsion: energy.RotaryWingParams
    energy_variant: str
    hover_energy_j: float
    trace: mobility.TraceMobility | None
    # Derived constants of the hot path (built in __post_init__, not compared).
    plan: "_StepPlan" = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if self.plan is None:
            object.__setattr__(self, "plan", _StepPlan.build(self))

    @property
    def has_ris(self) -> bool:
        return self.scenario.ris.mode != "none"

    @property
    def is_noma(self) -> bool:
        return self.scenario.access.multiple_access == "noma"

    @classmethod
    def from_scenario(cls, scenario: ScenarioConfig) -> "WorldParams":
        s = scenario
        area_min = np.array([s.area.x_min_m, s.area.y_min_m])
        area_max = np.array([s.area.x_max_m, s.area.y_max_m])
        normal, axis_h = _FACING[s.ris.facing]
        prop_fields = {f.name for f in fields(energy.RotaryWingParams)}
        prop = energy.RotaryWingParams(
            **{k: v for k, v in s.uav.propulsion.model_dump().items() if k in prop_fields}
        )
        variant = s.uav.propulsion.model
        buildings = None
        if s.channel.mode == "radiomap":
            if s.buildings.source == "list":
                buildings = radiomap.BuildingMap.from_list(
                    [b.model_dump() for b in s.buildings.boxes]
                )
            elif s.buildings.source == "generated":
                rx, ry, _ = s.ris.position_m
                # keep the RIS facade itself free: a 20 m square in front of it
                keep_out = [(rx - 10.0, ry - 10.0, rx + 10.0, ry + 10.0)]
                buildings = radiomap.generate_buildings_itu_p1410(
                    s.area.size_m[0],
                    s.area.size_m[1],
                    s.buildings.built_up_ratio,
                    s.buildings.buildings_per_km2,
                    s.buildings.height_scale_m,
                    np.random.default_rng(s.buildings.map_seed),
                    keep_out_xy_m=keep_out,
                    max_height_m=s.buildings.max_height_m,
                    origin_m=(s.area.x_min_m, s.area.y_min_m),
                )
        trace = None
        if s.users.mobility == "trace":
            trace = mobility.TraceMobility.from_csv(s.users.trace_path)
            if trace.num_users != s.users.num_users:
                raise ValueError(
                    f"users.trace_path has {trace.num_users} users, users.num_users is "
                    f"{s.users.num_users}"
                )
        p_max = s.access.max_tx_power_w
        noise_dbm = s.channel.noise_psd_dbm_hz + 10 * np.log10(s.channel.bandwidth_per_user_hz)
        k = s.users.num_users
        user_min, user_max = (np.array(c, dtype=np.float64)
                              for c in s.users.region_bounds_m(s.area))
        return cls(
            scenario=s,
            actions=ActionLayout.for_scenario(s),
            observations=ObservationLayout.for_scenario(s),
            num_users=k,
            num_antennas=s.uav.num_antennas,
            num_elements=s.ris.num_elements,
            num_clusters=k // 2 if s.access.multiple_access == "noma" else 0,
            area_min_m=area_min,
            area_max_m=area_max,
            user_min_m=user_min,
            user_max_m=user_max,
            altitude_m=s.uav.altitude_m,
            move_step_m=s.uav.speed_mps * s.episode.slot_s,
            slot_s=s.episode.slot_s,
            wavelength_m=SPEED_OF_LIGHT_MPS / (s.channel.carrier_ghz * 1e9),
            noise_w=float(10 ** ((noise_dbm - 30.0) / 10.0)),
            bandwidth_hz=s.channel.bandwidth_per_user_hz,
            max_tx_power_w=p_max,
            power_step_w=p_max / s.access.power_levels,
            rate_min_bps=s.users.rate_min_bps,
            ris_position_m=np.asarray(s.ris.position_m, dtype=np.float64),
            ris_normal=normal,
            ris_axis_h=axis_h,
            ris_axis_v=np.array([0, 0, 1.0]),
            buildings=buildings,
            propulsion=prop,
            energy_variant=variant,
            hover_energy_j=float(energy.rotary_wing_power_w(0.0, prop, variant)) * s.episode.slot_s,
            trace=trace,
        )



def _layout(draws):
    """Columns of a fused draw: normals, then CN(0, 1) words, then uniforms.

    draws: (name, kind, size) in counter order, kind "normal" | "cn" | "uniform".
    Returns (sizes, columns, {name: slice}, n_normal, n_polar).
    """
    order = [d for kind in ("normal", "cn", "uniform") for d in draws if d[1] == kind]
    start, col = {}, 0
    for name, _, size in order:
        start[name] = col
        col += size
    n_normal = sum(size for _, kind, size in draws if kind == "normal")
    n_polar = n_normal + sum(size for _, kind, size in draws if kind == "cn")
    return (tuple(size for _, _, size in draws), tuple(start[name] for name, _, _ in draws),
            {name: slice(start[name], start[name] + size) for name, _, size in draws},
            n_normal, n_polar)


@dataclass(frozen=True, eq=False)
class _StepPlan:
    """Per-scenario constants and draw layouts of reset/step (built once)."""

    links: links.LinkPlan
    channel_draws: tuple  # _layout(...) of draw_channels
    step_draws: tuple  # _layout(...) of step_world
    move_m: np.ndarray  # (5, 2) MOVE_DIRECTIONS * move step
    phi: np.ndarray | None  # (levels,) complex64 reflection coefficient per phase index
    phase_wrap: np.ndarray | None  # (levels + 2,): (index + delta + 1) -> index mod levels
    obs_offset: np.ndarray  # (D,) observation column x -> (x - offset) / scale
    obs_scale: np.ndarray

    @classmethod
    def build(cls, p: "WorldParams") -> "_StepPlan":
        s = p.scenario
        ch = s.channel
        has_ris = s.ris.mode != "none"
        los_model = "radiomap" if p.buildings is not None else (
            "3gpp" if ch.mode == "3gpp" else "open")
        k_ur = np.inf if ch.uav_ris_rician_k_db is None else _db_to_lin(ch.uav_ris_rician_k_db)
        lp = links.LinkPlan.build(
            num_users=p.num_users, num_antennas=p.num_antennas, num_h=s.ris.num_elements_h,
            num_v=s.ris.num_elements_v, has_ris=has_ris, uav_height_m=p.altitude_m,
            user_height_m=s.users.height_m, ris_position_m=p.ris_position_m,
            wavelength_m=p.wavelength_m, ris_axis_h=p.ris_axis_h, ris_axis_v=p.ris_axis_v,
            ris_normal=p.ris_normal, direct_model=ch.direct_link_model,
            carrier_ghz=ch.carrier_ghz, c0_db=ch.ris_c0_db,
            uav_user_exponent=ch.uav_user_exponent, uav_ris_exponent=ch.uav_ris_exponent,
            ris_user_exponent=ch.ris_user_exponent, shadow_fading=ch.shadow_fading,
            direct_k_lin=float(_db_to_lin(ch.direct_los_rician_k_db)),
            ris_user_k_lin=float(_db_to_lin(ch.ris_user_rician_k_db)),
            uav_ris_k_lin=float(k_ur), blocked_ris_loss_db=ch.blocked_ris_link_loss_db,
            los_model=los_model, buildings=p.buildings, area_min_m=p.area_min_m,
            area_max_m=p.area_max_m,
        )
        k = p.num_users
        channel = []
        if los_model == "3gpp":
            channel.append(("los", "uniform", k))
        if lp.shadow_std_db is not None:
            channel.append(("shadow", "normal", k))
        channel += [(f"scatter{i}", "cn", n) for i, n in enumerate(lp.scatter_sizes)]
        step = []
        if s.ris.mode == "random":
            step.append(("phases", "uniform", p.num_elements))
        if p.trace is None:
            step.append(("walk", "normal", k))
        step += channel
        phi = wrap = None
        if has_ris:
            levels = s.ris.phase_levels
            idx = np.arange(levels)[None, :]
            phi = ris.reflection_coefficients(ris.phase_from_index(idx, levels), s.ris.amplitude)[0]
            wrap = np.mod(np.arange(-1, levels + 1), levels)
        lay = p.observations.slices()
        offset, scale = np.zeros(p.observations.dim), np.ones(p.observations.dim)
        scale[lay["phase"]] = s.ris.phase_levels
        for sl in (lay["uav_xy"], lay["user_xy"]):
            offset[sl] = np.resize(p.area_min_m, sl.stop - sl.start)
            scale[sl] = np.resize(p.area_max_m - p.area_min_m, sl.stop - sl.start)
        scale[lay["power"]] = p.max_tx_power_w
        return cls(
            links=lp, channel_draws=_layout(channel), step_draws=_layout(step),
            move_m=MOVE_DIRECTIONS * p.move_step_m, phi=phi, phase_wrap=wrap,
            obs_offset=offset, obs_scale=scale,
        )


@dataclass(frozen=True)
class WorldState:
    """State of B worlds. All arrays have the batch as first dimension."""

    uav_xy_m: np.ndarray  # (B, 2)
    uav_speed_mps: np.ndarray  # (B,) speed in the last slot
    user_xy_m: np.ndarray  # (B, K, 2)
    user_heading_rad: np.ndarray  # (B, K)
    user_speed_mps: np.ndarray  # (B, K)
    phase_index: np.ndarray  # (B, N) int64, theta = 2 pi index / levels
    power_w: np.ndarray  # (B, K) radiated power per beam
    prev_energy_j: np.ndarray  # (B,) E(t) of eq. (25)
    slot: np.ndarray  # (B,) int64 slots elapsed in the episode
    clusters: np.ndarray  # (B, L, 2) NOMA pairs (user indices)
    fixed_strong: np.ndarray  # (B, L) SIC user per cluster for a fixed order
    target_user: np.ndarray  # (B,) user the 'aligned' RIS serves next

    @property
    def batch_size(self) -> int:
        return int(self.uav_xy_m.shape[0])

    def take(self, rows) -> "WorldState":
        return WorldState(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name).copy() for f in fields(self)}


@dataclass(frozen=True)
class SlotOutcome:
    """What one slot produced (per row), beyond the next state."""

    observation: np.ndarray  # (B, D) float32
    reward: np.ndarray  # (B,)
    truncated: np.ndarray  # (B,) bool
    info: dict[str, np.ndarray]


# -- observation ---------------------------------------------------------------


def observe(state: WorldState, params: WorldParams) -> np.ndarray:
    """(B, D) float32 in [0, 1]: phases / levels, UAV and users over the area, powers / P_max."""
    plan = params.plan
    b = state.uav_xy_m.shape[0]
    parts = [state.uav_xy_m, state.user_xy_m.reshape(b, -1), state.power_w]
    if params.observations.num_phases:
        parts.insert(0, state.phase_index)
    # every column as (x - offset) / scale: phase / levels, (xy - min) / span, p / P_max
    x = np.concatenate(parts, axis=1, dtype=np.float64)
    x -= plan.obs_offset
    x /= plan.obs_scale
    np.maximum(x, 0.0, out=x)
    np.minimum(x, 1.0, out=x)
    return x.astype(np.float32)


# -- channels ------------------------------------------------------------------


class Channels:
    """The channels of one slot (eqs. (7)-(8)); complex64, batch first.

    h_direct (B, K, M), h_ris_user (B, K, N) or None, H_uav_ris (B, N, M) or None (no
    RIS); los_uav_user (B, K), los_uav_ris (B,), los_ris_user (B, K) bool. A pure-LoS
    UAV-RIS link is rank one, H_uav_ris = ris_response (B, N) (x) uav_factor (B, M):
    then only the factors are kept and the matrix is formed on first access.
    The arrays are views of the batch-innermost channels ``t`` (:class:`.links.LinkChannelsT`),
    which the hot path uses directly.
    """

    __slots__ = ("t", "_H", "los_uav_user", "los_uav_ris", "los_ris_user")

    def __init__(self, t: links.LinkChannelsT, plan: links.LinkPlan):
        self.t, self._H = t, None
        self.los_uav_user, self.los_uav_ris, self.los_ris_user = links.row_flags(plan, t)

    h_direct = property(lambda self: links.batch_first(self.t.h_direct))
    h_ris_user = property(lambda self: links.batch_first(self.t.h_ris_user))
    ris_response = property(lambda self: links.batch_first(self.t.ris_response))
    uav_factor = property(lambda self: links.batch_first(self.t.uav_factor))

    @property
    def H_uav_ris(self) -> np.ndarray | None:
        if self._H is None:
            if self.t.H_uav_ris is not None:
                self._H = links.batch_first(self.t.H_uav_ris)
            elif self.t.ris_response is not None:
                self._H = self.ris_response[:, :, None] * self.uav_factor[:, None, :]
        return self._H


# Words per block of the polar conversion (its temporaries: ~5 numbers per word).
_POLAR_BLOCK = 32768


def _polar_t(words_t: np.ndarray, n_normal: int, sizes) -> tuple:
    """(normals (n_normal, B) float64, [(magnitude, cos, sin) (n, B) per scatter draw]).

    words_t: a fused batch-innermost draw whose first n_normal rows are normals, then the
    scatter draws of the given sizes: every block is a contiguous row range, so one pass
    converts them all.
    """
    edges = list(itertools.accumulate(sizes, initial=n_normal))
    rows, b = edges[-1], words_t.shape[1]
    step = max(1, _POLAR_BLOCK // b)
    if step >= rows:
        magnitude, phase = polar_from_words(words_t[:rows])
        cos, sin = np.cos(phase), np.sin(phase[n_normal:])
    else:  # blocks of rows, so that the temporaries of the conversion stay in L2
        magnitude = np.empty((rows, b), dtype=np.float32)
        cos = np.empty((rows, b), dtype=np.float32)
        sin = np.empty((rows - n_normal, b), dtype=np.float32)
        for r0 in range(0, rows, step):
            r1 = min(rows, r0 + step)
            magnitude[r0:r1], phase = polar_from_words(words_t[r0:r1])
            np.cos(phase, out=cos[r0:r1])
            if r1 > n_normal:
                lo = max(r0, n_normal)
                np.sin(phase[lo - r0 :], out=sin[lo - n_normal : r1 - n_normal])
    normals = magnitude[:n_normal] * cos[:n_normal]
    blocks = [(magnitude[a:z], cos[a:z], sin[a - n_normal : z - n_normal])
              for a, z in zip(edges[:-1], edges[1:])]
    return _SQRT2 * normals.astype(np.float64), blocks


def _channels(uav_xy_m, user_xy_m, params: WorldParams, words_t, layout, polar=None,
              ris_user: links.RisUserLinks | None = None) -> Channels:
    """Channels from the words of a fused batch-innermost draw laid out by ``layout``
    (``ris_user``: the RIS->user links, drawn ahead from the same words, or None)."""
    _, _, cols, n_normal, n_polar = layout
    lp = params.plan.links
    normals, scatter = polar if polar is not None else _polar_t(words_t, n_normal,
                                                                lp.scatter_sizes)
    shadow = normals[cols["shadow"]] if "shadow" in cols else None
    los_u = uniform_from_words(words_t[cols["los"]]) if "los" in cols else None
    t = links.draw_links_t(lp, np.ascontiguousarray(uav_xy_m.T),
                           np.ascontiguousarray(user_xy_m.transpose(2, 1, 0)), scatter, shadow,
                           los_u, ris_user)
    return Channels(t, lp)


def draw_channels(uav_xy_m, user_xy_m, params: WorldParams, rng: BatchRng) -> Channels:
    """Eqs. (1)-(4) for the direct link, C0 d^-alpha RIS links (Table II).

    Draws, in this order: the 3GPP LoS uniforms (3gpp mode), the shadowing
    normals (UMi-AV with shadow fading), the CN(0, 1) scatter of the direct, the
    UAV-RIS (finite K only) and the RIS-user links. See :mod:`.physics.links`.
    """
    layout = params.plan.channel_draws
    words_t = rng.words_t(layout[0], layout[1])
    return _channels(np.asarray(uav_xy_m, dtype=np.float64),
                     np.asarray(user_xy_m, dtype=np.float64), params, words_t, layout)


# -- rates -----------------------------------------------------------------------


def _aligned_phase_index(ch: Channels, target_user: np.ndarray, params: WorldParams) -> np.ndarray:
    """Closed-form RIS alignment (Wu & Zhang 2019) on one user per row.

    The UAV beam toward that user is MRT on its direct link; every reflected
    term is rotated onto the direct term, then quantised to the RIS levels.
    """
    rows = np.arange(ch.h_direct.shape[0])
    hd = ch.h_direct[rows, target_user]  # (B, M) row h_d^H
    norm = np.linalg.norm(hd, axis=1, keepdims=True)
    w = np.conj(hd) / np.maximum(norm, 1e-30)
    direct_term = np.sum(hd * w, axis=1)
    cascade = ch.h_ris_user[rows, target_user] * np.einsum("bnm,bm->bn", ch.H_uav_ris, w)
    theta = ris.coherent_phases(direct_term, cascade)
    return ris.quantise_phase_index(theta, params.scenario.ris.phase_levels)


def combined(ch: Channels, phase_index: np.ndarray, params: WorldParams) -> np.ndarray:
    """Combined rows h_k^H = h_direct + (h_ris_user * phi) @ H_uav_ris (eqs. (7)-(8)).

    (B, K, M) complex64: a view of :func:`combined_t`.
    """
    return links.batch_first(combined_t(ch, phase_index, params))


def _fold_sum(x: np.ndarray) -> np.ndarray:
    """Sum over axis 1 by halving it: elementwise adds only, so every row of the batch
    gets the same numbers whatever the batch size (a reduction would sum a one-row
    batch in another order)."""
    n = x.shape[1]
    while n > 1:
        h = n // 2
        y = x[:, :h] + x[:, h : 2 * h]
        if n % 2:
            y[:, 0] += x[:, 2 * h]
        x, n = y, h
    return x[:, 0]


def combined_t(ch: Channels, phase_index: np.ndarray, params: WorldParams) -> np.ndarray:
    """:func:`combined` batch innermost: (K, M, B) complex64.

    With a pure-LoS UAV-RIS link H_uav_ris = a b^T is rank one, and the product is
    ((h_ris_user * phi) . a) b^T: a dot product per user instead of a matrix product.
    """
    t = ch.t
    if not params.has_ris:
        return t.h_direct
    phi_t = params.plan.phi.take(phase_index.T)  # (N, B)
    if t.ris_response is not None:
        weights = phi_t * t.ris_response  # (N, B)
        s = _fold_sum(t.h_ris_user * weights[None])  # (K, B)
        out = s[:, None, :] * t.uav_factor[None]
        out += t.h_direct
        return out
    Hh = ris.combined_channel(ch.h_direct, ch.h_ris_user, ch.H_uav_ris, phi_t.T)
    return np.ascontiguousarray(np.moveaxis(Hh, 0, -1))


@dataclass(frozen=True)
class RateOutcome:
    rate_bps: np.ndarray  # (B, K)
    sinr: np.ndarray  # (B, K)
    strong_index: np.ndarray | None  # (B, L)
    sic_ok: np.ndarray | None  # (B, L)


def compute_rates(Hh, state: WorldState, params: WorldParams) -> RateOutcome:
    """Rates of combined rows Hh (B, K, M)."""
    return _rates(np.moveaxis(Hh, 0, -1), state.power_w, state.clusters, state.fixed_strong,
                  params)


def _rates(Hh_t, power_w, clusters, fixed_strong, params: WorldParams) -> RateOutcome:
    """Rates from the batch-innermost combined rows Hh_t (K, M, B)."""
    if params.is_noma:
        # The world's inputs are valid by construction: the unchecked kernel.
        fixed = params.scenario.access.decoding_order == "fixed"
        out = noma.noma_rates_t(
            Hh_t,
            power_w,
            clusters,
            params.noise_w,
            params.bandwidth_hz,
            params.rate_min_bps,
            strong_index=fixed_strong if fixed else None,
        )
        return RateOutcome(out.rate_bps, out.sinr, out.strong_index, out.sic_ok)
    out = oma.oma_rates_bps(links.batch_first(Hh_t), power_w, params.noise_w,
                            params.bandwidth_hz)
    return RateOutcome(out.rate_bps, out.sinr, None, None)


# -- energy and reward -------------------------------------------------------------


def slot_energy(speed_mps, prev_speed_mps, params: WorldParams):
    """(propulsion power W, slot energy J) per row, eq. (5) / Zeng eq. (12).

    Same numbers as energy.rotary_wing_power_w and energy.slot_energy_j, with
    the power computed once (the speeds come from the world, already valid).
    """
    power = energy.power_unchecked(np.asarray(speed_mps, dtype=np.float64), params.propulsion,
                                   params.energy_variant)
    e = power * float(params.slot_s)
    if params.scenario.uav.propulsion.include_acceleration_energy:
        v, v_prev = speed_mps, prev_speed_mps
        e = e + 0.5 * params.propulsion.mass_kg * np.abs(v * v - v_prev * v_prev)
    return power, e


def reward_of(energy_j, prev_energy_j, satisfied, rate_bps, params: WorldParams):
    """Eq. (25) ('paper'), the shaped variant, or the max-EE objective; plus terms."""
    cfg = params.scenario.reward
    k = params.num_users
    n_sat = satisfied.sum(axis=1).astype(np.float64)
    c = cfg.penalty_c
    if cfg.variant == "paper":
        # Eq. (25) lists E(t+1) > E(t) and E(t+1) = E(t); a decrease is read as
        # "did not increase" (the = branch). Relative tolerance for float equality.
        all_sat = n_sat == k
        increased = energy_j > prev_energy_j * (1 + 1e-9) + 1e-12
        deficit = n_sat - k
        r = np.where(
            all_sat,
            np.where(increased, -energy_j, energy_j),
            np.where(increased, c * deficit * energy_j, deficit * energy_j),
        )
        terms = {"increased": increased.astype(np.float64), "deficit": deficit}
    elif cfg.variant == "shaped":
        energy_term = -energy_j / params.hover_energy_j
        sat_term = -c * (k - n_sat) / k
        r = energy_term + sat_term
        terms = {"energy_term": energy_term, "satisfaction_term": sat_term}
    else:
        # Sum rate per joule, normalised by (K R_min) / E_hover so that 1 means
        # "every user at R_min while hovering"; the same rate penalty as 'shaped'.
        ee = rate_bps.sum(axis=1) / energy_j
        ee_norm = ee / (k * params.rate_min_bps / params.hover_energy_j)
        sat_term = -c * (k - n_sat) / k
        r = ee_norm + sat_term
        terms = {"energy_efficiency_bits_per_j": ee, "satisfaction_term": sat_term}
    terms["num_satisfied"] = n_sat
    return r.astype(np.float64, copy=False), terms


# -- transitions ---------------------------------------------------------------------

_SQRT2 = np.sqrt(2.0)


def _evaluate(ch: Channels, uav_xy, user_xy, phase_index, power_w, clusters, fixed_strong,
              target_user, params: WorldParams, moved_speed_mps, prev_speed_mps):
    """Non-agent phases, rates, energy and the info of a slot; no reward yet.

    Returns (phase_index, target_user, info).
    """
    mode = params.scenario.ris.mode
    if mode == "aligned":
        phase_index = _aligned_phase_index(ch, target_user, params)
    rates = _rates(combined_t(ch, phase_index, params), power_w, clusters, fixed_strong, params)
    power, energy_j = slot_energy(moved_speed_mps, prev_speed_mps, params)
    rate = rates.rate_bps
    satisfied = rate >= params.rate_min_bps
    # The aligned reference serves the user with the least rate margin next.
    target = np.argmin(rate / params.rate_min_bps, axis=1)
    b = uav_xy.shape[0]
    uav3 = np.empty((b, 3))
    uav3[:, :2] = uav_xy
    uav3[:, 2] = params.altitude_m
    info = {
        "propulsion_power_w": power,
        "energy_j": energy_j,
        "rates_bps": rate,
        "sum_rate_bps": rate.sum(axis=1),
        "rate_min_bps": np.full(b, params.rate_min_bps),
        "satisfied": satisfied,
        "uav_position_m": uav3,
        "user_positions_m": user_xy.copy(),
        "tx_power_w": power_w.sum(axis=1),
        "los_uav_user": ch.los_uav_user,
        "los_uav_ris": ch.los_uav_ris,
        "los_ris_user": ch.los_ris_user,
    }
    if params.is_noma:
        info["decoding_order"] = rates.strong_index
        info["sic_ok"] = rates.sic_ok
    return phase_index, target, info


def _initial_power(b: int, clusters: np.ndarray, params: WorldParams) -> np.ndarray:
    k = params.num_users
    acc = params.scenario.access
    rows = np.arange(b)[:, None]
    if params.is_noma:
        # Each cluster gets an equal share; the weak user (clusters[..., 1], the
        # weaker at reset, pair_strong_weak) the larger part, as NOMA needs.
        if acc.power_allocation == "fixed":
            p_cluster = params.max_tx_power_w / params.num_clusters
            weak = acc.fixed_weak_power_fraction * p_cluster
            strong = p_cluster - weak
        else:  # agent-controlled: the same split in whole power steps
            units = acc.power_levels // params.num_clusters
            weak_units = int(round(acc.fixed_weak_power_fraction * units))
            weak = weak_units * params.power_step_w
            strong = (units - weak_units) * params.power_step_w
        power = np.zeros((b, k))
        power[rows, clusters[..., 0]] = strong
        power[rows, clusters[..., 1]] = weak
        return power
    if acc.power_allocation == "fixed":
        return np.full((b, k), params.max_tx_power_w / k)
    # Agent-controlled OMA: equal split in whole power steps.
    return np.full((b, k), (acc.power_levels // k) * params.power_step_w)


def reset_world(params: WorldParams, rng: BatchRng) -> tuple[WorldState, SlotOutcome]:
    """Fresh episodes in every row (Algorithm 1: random UAV point, random phases)."""
    s = params.scenario
    b = rng.batch_size
    k, n = params.num_users, params.num_elements
    span = params.area_max_m - params.area_min_m
    if s.uav.start == "random":
        uav_xy = params.area_min_m + rng.uniform((b, 2)) * span
    else:
        uav_xy = np.broadcast_to(params.area_min_m + span / 2, (b, 2)).copy()
    if params.trace is not None:
        user_xy = np.broadcast_to(params.trace.positions_at(0.0), (b, k, 2)).copy()
    else:
        user_xy = mobility.start_unchecked(rng.uniform((b, k, 2)), params.user_min_m,
                                          params.user_max_m)
    heading = 2 * np.pi * rng.uniform((b, k))
    speed = s.users.speed_mps * (0.5 + rng.uniform((b, k)))
    if params.has_ris:
        phase_index = np.floor(rng.uniform((b, n)) * s.ris.phase_levels).astype(np.int64)
    else:
        phase_index = np.zeros((b, 0), dtype=np.int64)
    l_count = max(params.num_clusters, 0)
    clusters = np.zeros((b, l_count, 2), dtype=np.int64)
    if params.is_noma:
        # Pair by the combined channel gain at reset: strongest with weakest.
        ch = draw_channels(uav_xy, user_xy, params, rng)
        gain = np.sum(np.abs(combined(ch, phase_index, params)) ** 2, axis=2)
        clusters = noma.pair_strong_weak(gain).astype(np.int64)
    fixed_strong = np.zeros((b, l_count), dtype=np.int64)
    power_w = _initial_power(b, clusters, params)
    zero = np.zeros(b)
    ch = draw_channels(uav_xy, user_xy, params, rng)
    target0 = np.zeros(b, dtype=np.int64)
    phase_index, target, info = _evaluate(ch, uav_xy, user_xy, phase_index, power_w, clusters,
                                          fixed_strong, target0, params, zero, zero)
    reward, terms = reward_of(
        info["energy_j"], np.full(b, params.hover_energy_j), info["satisfied"],
        info["rates_bps"], params
    )
    info["reward_terms"] = terms
    state = WorldState(
        uav_xy_m=uav_xy,
        uav_speed_mps=np.zeros(b),
        user_xy_m=user_xy,
        user_heading_rad=heading,
        user_speed_mps=speed,
        phase_index=phase_index,
        power_w=power_w,
        prev_energy_j=info["energy_j"],
        slot=np.zeros(b, dtype=np.int64),
        clusters=clusters,
        fixed_strong=fixed_strong,
        target_user=target,
    )
    return state, SlotOutcome(observe(state, params), np.zeros(b), np.zeros(b, dtype=bool), info)


def _apply_power_deltas(power_w, delta, params: WorldParams):
    """Power actions in steps p~ within [0, P_max] per user and sum <= P_max (eq. 21f).

    Increases that would break the budget are undone, highest user index first,
    so the outcome is deterministic.
    """
    levels = params.scenario.access.power_levels
    units = np.rint(power_w / params.power_step_w).astype(np.int64)
    new = np.minimum(np.maximum(units + delta, 0), levels)
    increased = new > units
    excess = new.sum(axis=1) - levels
    if excess.max() > 0:
        # cumulative count of increases from the last user backwards: column i counts the
        # increases of users >= i (an integer product, cheaper than a reversed cumsum)
        k = increased.shape[1]
        undo_order = increased.astype(np.int64) @ np.tril(np.ones((k, k), dtype=np.int64))
        new = new - (increased & (undo_order <= excess[:, None]))
    return new * params.power_step_w


@dataclass(frozen=True, eq=False)
class StepPrep:
    """The part of the next slot that no action can change, drawn ahead of the action.

    Every random number of the slot (one fused draw), the users' move, the RIS->user
    links at the new positions and, for the 'random' RIS baseline, the fresh phases.
    :func:`step_world` with a prep gives the
    same numbers as without one: the RNG is counter based, so drawing earlier draws the
    same words. The simulator node computes it while the agent thinks.
    """

    state: WorldState  # the state it was prepared from
    words: np.ndarray  # (words, B) uint64, the slot's fused draw (plan.step_draws)
    polar: tuple  # _polar_t(words): normals and the scatter draws' polar form
    random_phase_index: np.ndarray | None  # (B, N) int64, 'random' RIS mode only
    user_xy_m: np.ndarray  # (B, K, 2) positions at the end of the slot
    user_heading_rad: np.ndarray  # (B, K)
    ris_user: links.RisUserLinks | None = None  # the RIS->user links at those positions


def prepare_step(state: WorldState, params: WorldParams, rng: BatchRng,
                 ris_links: bool = True) -> StepPrep:
    """The action-independent part of ``step_world(state, ...)``; advances ``rng`` as the
    step would. ``ris_links``: also draw the RIS->user links (they depend on the users
    only); the step then computes the UAV's links alone (the same numbers; worth it when
    this runs while the agent acts, not when the step calls it: two passes over the links
    cost more numpy calls than one)."""
    s = params.scenario
    plan = params.plan
    sizes, columns, cols, n_normal, _ = plan.step_draws
    # Every random number of the slot in one hash pass (same streams as separate draws).
    words = rng.words_t(sizes, columns)  # (words, B): each draw a block of rows
    random_phase = None
    if s.ris.mode == "random":  # fresh random phases (the 'random' baseline)
        u = uniform_from_words(words[cols["phases"]])
        random_phase = np.ascontiguousarray(
            np.floor(u * s.ris.phase_levels).astype(np.int64).T)
    polar = _polar_t(words, n_normal, plan.links.scatter_sizes)
    if params.trace is not None:
        t_next = (state.slot + 1) * params.slot_s
        user_xy = np.broadcast_to(params.trace.positions_at(float(t_next[0])),
                                  state.user_xy_m.shape).copy()
        heading = state.user_heading_rad
    else:
        user_xy, heading = mobility.walk_unchecked(
            state.user_xy_m, state.user_heading_rad, state.user_speed_mps, params.slot_s,
            s.users.turn_std_rad, params.user_min_m, params.user_max_m,
            polar[0][cols["walk"]].T,
        )
    ris_user = None
    if ris_links and params.has_ris:
        ris_user = links.draw_ris_user_t(plan.links,
                                         np.ascontiguousarray(user_xy.transpose(2, 1, 0)),
                                         polar[1][-1])  # the RIS-user scatter: the last draw
    return StepPrep(state, words, polar, random_phase, user_xy, heading, ris_user)


def step_world(
    state: WorldState, actions: np.ndarray, params: WorldParams, rng: BatchRng,
    prep: StepPrep | None = None,
) -> tuple[WorldState, SlotOutcome]:
    """One slot of every row. ``prep``: :func:`prepare_step` of this ``state``, drawn
    ahead (then ``rng`` is not used), or None to draw it here."""
    s = params.scenario
    plan = params.plan
    b = state.uav_xy_m.shape[0]
    a = params.actions.validate(actions, b)  # before any draw: a bad action draws nothing
    lay = params.actions
    if prep is None:
        prep = prepare_step(state, params, rng, ris_links=False)
    elif prep.state is not state:
        raise ValueError("prep was prepared from another state")

    # 1. UAV move (eq. 21d keeps it in the area); the speed is what was flown.
    if s.uav.mobility == "mobile":
        target = state.uav_xy_m + plan.move_m[a[:, 0]]
        new_uav = np.minimum(np.maximum(target, params.area_min_m), params.area_max_m)
        moved = new_uav - state.uav_xy_m
        speed = np.sqrt((moved * moved).sum(axis=1)) / params.slot_s
    else:
        new_uav = state.uav_xy_m.copy()
        speed = np.zeros(b)

    # RIS phases: agent deltas, or fresh random phases (the 'random' baseline).
    phase_index = state.phase_index
    if s.ris.mode == "controlled":
        # theta_n + delta in [-1, levels]: wrap by a table (same as mod, cheaper for ints)
        phase_index = plan.phase_wrap.take(phase_index + a[:, lay.phase_slice])
    elif s.ris.mode == "random":
        phase_index = prep.random_phase_index

    power_w = state.power_w
    if s.access.power_allocation == "agent":
        power_w = _apply_power_deltas(power_w, a[:, lay.power_slice] - 1, params)

    # 2. Users move (in the prep); 3. channels at the new positions.
    slot = state.slot + 1
    user_xy, heading = prep.user_xy_m, prep.user_heading_rad
    ch = _channels(new_uav, user_xy, params, prep.words, plan.step_draws, prep.polar,
                   prep.ris_user)

    # 4-5. Rates, energy, reward.
    phase_index, target, info = _evaluate(
        ch, new_uav, user_xy, phase_index, power_w, state.clusters, state.fixed_strong,
        state.target_user, params, speed, state.uav_speed_mps,
    )
    reward, terms = reward_of(
        info["energy_j"], state.prev_energy_j, info["satisfied"], info["rates_bps"], params
    )
    info["reward_terms"] = terms
    new_state = WorldState(
        uav_xy_m=new_uav,
        uav_speed_mps=speed,
        user_xy_m=user_xy,
        user_heading_rad=heading,
        user_speed_mps=state.user_speed_mps,
        phase_index=phase_index,
        power_w=power_w,
        prev_energy_j=info["energy_j"],
        slot=slot,
        clusters=state.clusters,
        fixed_strong=state.fixed_strong,
        target_user=target,
    )
    truncated = slot >= s.episode.length_slots
    return new_state, SlotOutcome(observe(new_state, params), reward, truncated, info)
