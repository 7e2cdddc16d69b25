"""The state of B worlds and what one slot produced."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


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
    # (B, K) standardised shadowing of the UAV-user links (N(0, 1); the dB value is sigma
    # times it), carried so that it is correlated along the paths; (B, 0) without shadowing
    shadow_normal: np.ndarray
    uav_velocity_mps: np.ndarray  # (B, 2) velocity flown in the last slot (0 at reset)
    last_rate_bps: np.ndarray  # (B, K) rates of the last slot (the feedback from CQI)
    last_strong_index: np.ndarray  # (B, L) 0/1 SIC member of each cluster in the last slot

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


def slot_info(*, propulsion_power_w, energy_j, rates_bps, sum_rate_bps, rate_min_bps,
              satisfied, uav_position_m, user_positions_m, tx_power_w, los_uav_user,
              los_uav_ris, los_ris_user, decoding_order=None, sic_ok=None) -> dict:
    """The info of a slot (its keys are the telemetry's): per row, batch first.

    Both implementations build it here (the reference and :mod:`..kernels.step`), so the
    keys cannot drift apart; ``decoding_order`` and ``sic_ok`` are NOMA's (None for OMA).
    ``reward_terms`` is added by the caller once the reward is known.
    """
    info = {
        "propulsion_power_w": propulsion_power_w,
        "energy_j": energy_j,
        "rates_bps": rates_bps,
        "sum_rate_bps": sum_rate_bps,
        "rate_min_bps": rate_min_bps,
        "satisfied": satisfied,
        "uav_position_m": uav_position_m,
        "user_positions_m": user_positions_m.copy(),
        "tx_power_w": tx_power_w,
        "los_uav_user": los_uav_user,
        "los_uav_ris": los_uav_ris,
        "los_ris_user": los_ris_user,
    }
    if decoding_order is not None:
        info["decoding_order"] = decoding_order
        info["sic_ok"] = sic_ok
    return info


def world_state(*, uav_xy_m, uav_speed_mps, uav_velocity_mps, user_xy_m, user_heading_rad,
                user_speed_mps, phase_index, power_w, energy_j, slot, clusters, fixed_strong,
                target_user, shadow_t, rate_bps, strong_index) -> WorldState:
    """The state after a slot (or a reset) from what the slot computed.

    shadow_t: (K, B) standardised shadowing of the UAV-user links, or None / no rows
    without shadowing; rate_bps: (B, K) the slot's rates (kept as the next feedback);
    strong_index: (B, L) the slot's SIC members, or None for OMA.
    """
    b = uav_xy_m.shape[0]
    if shadow_t is None or not shadow_t.shape[0]:
        shadow = np.zeros((b, 0))
    else:
        shadow = np.ascontiguousarray(shadow_t.T)
    if strong_index is None:
        strong = np.zeros(clusters.shape[:2], dtype=np.int64)
    else:
        strong = np.asarray(strong_index, dtype=np.int64)
    # the fields straight into a new instance: the frozen dataclass' __init__ would set
    # each of the 16 through object.__setattr__, a few us of a slot that takes ~45 us on
    # the compiled path at B = 1 (the same object: tests/sim/test_world_state.py)
    state = object.__new__(WorldState)
    state.__dict__.update(
        uav_xy_m=uav_xy_m,
        uav_speed_mps=uav_speed_mps,
        user_xy_m=user_xy_m,
        user_heading_rad=user_heading_rad,
        user_speed_mps=user_speed_mps,
        phase_index=phase_index,
        power_w=power_w,
        prev_energy_j=energy_j,
        slot=slot,
        clusters=clusters,
        fixed_strong=fixed_strong,
        target_user=target_user,
        shadow_normal=shadow,
        uav_velocity_mps=uav_velocity_mps,
        last_rate_bps=rate_bps.copy(),
        last_strong_index=strong,
    )
    return state
