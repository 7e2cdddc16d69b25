"""The RL view of the world: the action table and the observation layout.

Kept apart from the physics (ARCHITECTURE habit 11) so that a new action
encoding or observation feature is a change here only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from uavris_common.config import ScenarioConfig

# Paper Sec. III.B.2: Delta c_UAV in {(-1,0), (1,0), (0,0), (0,-1), (0,1)}, in this order.
MOVE_DIRECTIONS = np.array([[-1, 0], [1, 0], [0, 0], [0, -1], [0, 1]], dtype=np.float64)
MOVE_NAMES = ("-x", "+x", "stay", "-y", "+y")
MOVE_STAY = 2
# uav.move_action: toward_user: 0 = stay, k + 1 = one step toward user k
TOWARD_USER_STAY = 0
# Phase and power branches: index 0 = -step, 1 = no change, 2 = +step.
DELTA_NOOP = 1
# Power transfer branches (access.power_action: transfer), one per NOMA cluster:
# 0 = one step from the weak to the strong user, 1 = keep, 2 = one step strong -> weak.
TRANSFER_NOOP = 1
# Power split branches (access.power_action: split), one per NOMA cluster: the value is
# the number of the cluster's power_levels // L steps its weak user gets (0..that).
# Observation feedback: a user's rate is shown as min(rate / R_min, cap) / cap.
FEEDBACK_RATE_CAP = 4.0


@dataclass(frozen=True)
class ActionLayout:
    """Which branches the MultiDiscrete action has, for one scenario.

    Branches the scenario fixes are left out (a static UAV keeps a move
    branch of size 1, so the action is never empty).
    """

    nvec: tuple[int, ...]
    names: tuple[str, ...]
    noop: tuple[int, ...]
    move_slice: slice
    phase_slice: slice
    power_slice: slice
    # "delta": one branch per user (its power +-p~); "transfer": one branch per NOMA
    # cluster moving p~ between its strong and weak user (the cluster total is kept);
    # "split": one branch per NOMA cluster setting its weak user's steps outright
    power_action: str = "delta"
    # "compass": the paper's five moves; "toward_user": stay or a step toward user k
    move_action: str = "compass"

    @property
    def num_branches(self) -> int:
        return len(self.nvec)

    @classmethod
    def for_scenario(cls, scenario: ScenarioConfig) -> "ActionLayout":
        nvec: list[int] = []
        names: list[str] = []
        noop: list[int] = []
        move_action = scenario.uav.move_action
        if scenario.uav.mobility != "mobile":
            nvec.append(1)
            noop.append(0)
            names.append("move")
        elif move_action == "toward_user":
            nvec.append(scenario.users.num_users + 1)
            noop.append(TOWARD_USER_STAY)
            names.append("move_to_user")  # another name: a compass reader must not misread it
        else:
            nvec.append(5)
            noop.append(MOVE_STAY)
            names.append("move")
        start = len(nvec)
        if scenario.ris.mode == "controlled":
            n = scenario.ris.num_elements
            nvec += [3] * n
            noop += [DELTA_NOOP] * n
            names += [f"phase_{i}" for i in range(n)]
        phase_slice = slice(start, len(nvec))
        start = len(nvec)
        power_action = scenario.access.power_action
        if scenario.access.power_allocation == "agent":
            if power_action == "transfer":
                n_clusters = scenario.users.num_users // 2
                nvec += [3] * n_clusters
                noop += [TRANSFER_NOOP] * n_clusters
                names += [f"transfer_{i}" for i in range(n_clusters)]
            elif power_action == "split":
                n_clusters = scenario.users.num_users // 2
                units = scenario.access.power_levels // n_clusters
                nvec += [units + 1] * n_clusters
                # "no change" has no meaning for an absolute split: the no-op is the
                # initial split (fixed_weak_power_fraction), what the references keep
                weak_units = int(round(scenario.access.fixed_weak_power_fraction * units))
                noop += [weak_units] * n_clusters
                names += [f"split_{i}" for i in range(n_clusters)]
            else:
                k = scenario.users.num_users
                nvec += [3] * k
                noop += [DELTA_NOOP] * k
                names += [f"power_{i}" for i in range(k)]
        power_slice = slice(start, len(nvec))
        return cls(tuple(nvec), tuple(names), tuple(noop), slice(0, 1), phase_slice, power_slice,
                   power_action, move_action)

    def __post_init__(self):
        # nvec as uint64: one unsigned compare also catches negative actions
        object.__setattr__(self, "_nvec_u64", np.asarray(self.nvec, dtype=np.uint64))

    def validate(self, actions: np.ndarray, batch_size: int) -> np.ndarray:
        """(B, branches) integer actions, or a ValueError naming the bad branch."""
        a = actions if type(actions) is np.ndarray else np.asarray(actions)
        if a.ndim == 1 and batch_size == 1:
            a = a[None, :]
        if a.shape != (batch_size, self.num_branches):
            raise ValueError(
                f"action must have shape ({batch_size}, {self.num_branches}) "
                f"(branches {', '.join(self.names[:3])}...), got {a.shape}"
            )
        if a.dtype != np.int64:
            if a.dtype.kind not in "iu":
                if not np.all(np.mod(a, 1) == 0):
                    raise ValueError("action entries must be integers")
            a = a.astype(np.int64)
        if (a.view(np.uint64) >= self._nvec_u64).any():
            nvec = np.asarray(self.nvec)
            row, col = np.argwhere((a < 0) | (a >= nvec[None, :]))[0]
            raise ValueError(
                f"action[{row}] branch {self.names[col]!r} = {a[row, col]} is outside "
                f"[0, {nvec[col] - 1}]"
            )
        return a


@dataclass(frozen=True)
class ObservationLayout:
    """The paper's state (Sec. III.B.1), each part normalised to [0, 1]:
    RIS phases / 2pi (when there is a RIS), UAV (x, y), users (x, y), powers / P_max.

    With ``observation.feedback`` (off by default) the last slot's per-user feedback a
    base station has from CQI follows, also in [0, 1]: rate as min(R / R_min, cap) / cap
    (cap = FEEDBACK_RATE_CAP, so R_min shows as 0.25), the satisfied flag, and for NOMA
    the user's role in the last slot (1 = its cluster's SIC / strong user, 0 = weak), its
    partner's index / (K - 1) and its cluster's index / max(L - 1, 1).
    """

    num_phases: int
    num_users: int
    feedback: bool = False
    num_clusters: int = 0  # L, NOMA clusters (0 for OMA)

    @property
    def feedback_parts(self) -> tuple[str, ...]:
        if not self.feedback:
            return ()
        if self.num_clusters:
            return ("rate", "satisfied", "role", "partner", "cluster")
        return ("rate", "satisfied")

    @property
    def dim(self) -> int:
        return self.num_phases + 2 + (3 + len(self.feedback_parts)) * self.num_users

    @classmethod
    def for_scenario(cls, scenario: ScenarioConfig) -> "ObservationLayout":
        n = 0 if scenario.ris.mode == "none" else scenario.ris.num_elements
        k = scenario.users.num_users
        clusters = k // 2 if scenario.access.multiple_access == "noma" else 0
        return cls(n, k, scenario.observation.feedback, clusters)

    def slices(self) -> dict[str, slice]:
        n, k = self.num_phases, self.num_users
        out = {
            "phase": slice(0, n),
            "uav_xy": slice(n, n + 2),
            "user_xy": slice(n + 2, n + 2 + 2 * k),
            "power": slice(n + 2 + 2 * k, n + 2 + 3 * k),
        }
        col = n + 2 + 3 * k
        for part in self.feedback_parts:
            out[part] = slice(col, col + k)
            col += k
        return out
