"""Non-learning references the paper lacks.

``GreedyPolicy``: move only when a user is failing.

Run it on a scenario with ``ris.mode = aligned`` (the simulator then aligns
the RIS phases in closed form every slot, Wu & Zhang 2019): the policy keeps
the UAV still while every rate constraint holds, and otherwise flies toward
the user with the smallest rate margin; power steps move from the user with
the largest margin to the one with the smallest. It needs the last slot's
rates, so it reads ``info`` (the trainer and the agent node pass it).

``WeakestUserPolicy`` ("fly toward the weakest user"): every slot, fly one step toward
the user with the smallest rate margin in the last slot, satisfied or not, and leave
the powers at their initial split. It never hovers: under Zeng's model cruising at
5 m/s costs less than hovering (docs/model.md), so a heuristic that keeps flying, and
flies where the weakest link is, is the obvious hand-made controller to beat.
"""

from __future__ import annotations

import numpy as np

from .baselines import _Stateless

# move indices of the simulator's action table: -x, +x, stay, -y, +y
_MINUS_X, _PLUS_X, _STAY, _MINUS_Y, _PLUS_Y = range(5)


def _toward(delta: np.ndarray) -> np.ndarray:
    """Move index (B,) of the axis step that closes most of ``delta`` (B, 2) metres."""
    along_x = np.abs(delta[:, 0]) >= np.abs(delta[:, 1])
    return np.where(
        along_x,
        np.where(delta[:, 0] > 0, _PLUS_X, _MINUS_X),
        np.where(delta[:, 1] > 0, _PLUS_Y, _MINUS_Y),
    )


def _margins(info: dict, b: int) -> np.ndarray:
    rates = np.asarray(info["rates_bps"], dtype=np.float64).reshape(b, -1)
    rate_min = np.asarray(info["rate_min_bps"], dtype=np.float64).reshape(b, -1)[:, :1]
    return rates / rate_min


def _worst_user_delta(info: dict, b: int, worst: np.ndarray) -> np.ndarray:
    uav = np.asarray(info["uav_position_m"]).reshape(b, -1)[:, :2]
    users = np.asarray(info["user_positions_m"]).reshape(b, -1, 2)
    return users[np.arange(b), worst] - uav


class _Reference(_Stateless):
    """A non-learning reference that reads ``info``."""

    needs_info = True

    def __init__(self, branch_names: list[str], noop: list[int], nvec: list[int]):
        self.names = list(branch_names)
        self.noop = np.asarray(noop, dtype=np.int64)
        self.nvec = np.asarray(nvec, dtype=np.int64)
        # the simulator's move branch: the paper's compass ('move', 5 values) or
        # 'move_to_user' (0 = stay, k + 1 = a step toward user k)
        self.to_user = self.names[0] == "move_to_user"
        self.can_move = self.to_user or (self.names[0] == "move" and self.nvec[0] == 5)
        self.stay = 0 if self.to_user else _STAY
        self.power_branches = np.array(
            [i for i, n in enumerate(self.names) if n.startswith("power_")], dtype=np.int64
        )


    def _move_to(self, info: dict, b: int, user: np.ndarray) -> np.ndarray:
        """Move index (B,) toward ``user`` (B,) with this scenario's move branch."""
        if self.to_user:
            return user + 1
        return _toward(_worst_user_delta(info, b, user))


class WeakestUserPolicy(_Reference):
    """Fly toward the user with the smallest rate margin, always; powers unchanged."""

    def act(self, obs: np.ndarray, explore: bool = False, info: dict | None = None) -> np.ndarray:
        b = obs.shape[0]
        actions = np.tile(self.noop, (b, 1))
        if info is None or not self.can_move:
            return actions
        worst = np.argmin(_margins(info, b), axis=1)
        actions[:, 0] = self._move_to(info, b, worst)
        return actions


class GreedyPolicy(_Reference):
    """Move only toward a failing user; shift one power step from best to worst."""

    def act(self, obs: np.ndarray, explore: bool = False, info: dict | None = None) -> np.ndarray:
        b = obs.shape[0]
        actions = np.tile(self.noop, (b, 1))
        if info is None:
            return actions
        margin = _margins(info, b)
        worst = np.argmin(margin, axis=1)
        failing = margin[np.arange(b), worst] < 1.0
        if self.can_move:
            move = self._move_to(info, b, worst)
            actions[:, 0] = np.where(failing, move, self.stay)
        if self.power_branches.size:
            best = np.argmax(margin, axis=1)
            rows = np.nonzero(failing & (best != worst))[0]
            actions[rows, self.power_branches[worst[rows]]] = 2  # +p~ to the worst
            actions[rows, self.power_branches[best[rows]]] = 0  # -p~ from the best
        return actions
