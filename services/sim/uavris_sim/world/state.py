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
