"""Propulsion energy of a slot (eq. (5)) and the reward (eqs. (24)-(25))."""

from __future__ import annotations

import numpy as np

from ..physics import energy
from .params import WorldParams


def slot_energy(speed_mps, prev_speed_mps, params: WorldParams, velocity_mps=None,
                prev_velocity_mps=None):
    """(propulsion power W, slot energy J) per row, eq. (5) / Zeng eq. (12), plus the
    acceleration cost of ``uav.propulsion.acceleration_energy``.

    Same numbers as energy.rotary_wing_power_w and energy.slot_energy_j, with
    the power computed once (the speeds come from the world, already valid).
    velocity_mps, prev_velocity_mps: (B, 2), needed by the 'vector' model only.
    """
    power = energy.power_unchecked(np.asarray(speed_mps, dtype=np.float64), params.propulsion,
                                   params.energy_variant)
    e = power * float(params.slot_s)
    model = params.scenario.uav.propulsion.acceleration_energy
    if model == "speed":
        v, v_prev = speed_mps, prev_speed_mps
        e = e + 0.5 * params.propulsion.mass_kg * np.abs(v * v - v_prev * v_prev)
    elif model == "vector":
        e = e + energy.velocity_change_work_unchecked(velocity_mps, prev_velocity_mps,
                                                      params.propulsion.mass_kg)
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
    elif cfg.variant == "energy_efficiency":
        # Sum rate per joule, normalised by (K R_min) / E_hover so that 1 means
        # "every user at R_min while hovering"; the same rate penalty as 'shaped'.
        ee = rate_bps.sum(axis=1) / energy_j
        ee_norm = ee / (k * params.rate_min_bps / params.hover_energy_j)
        sat_term = -c * (k - n_sat) / k
        r = ee_norm + sat_term
        terms = {"energy_efficiency_bits_per_j": ee, "satisfaction_term": sat_term}
    else:
        raise ValueError(f"unknown reward variant {cfg.variant!r}")
    terms["num_satisfied"] = n_sat
    return r.astype(np.float64, copy=False), terms
