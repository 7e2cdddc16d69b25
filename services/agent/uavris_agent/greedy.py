"""A non-learning reference the paper lacks: move only when a user is failing.

Run it on a scenario with ``ris.mode = aligned`` (the simulator then aligns
the RIS phases in closed form every slot, Wu & Zhang 2019): the policy keeps
the UAV still while every rate constraint holds, and otherwise flies toward
the user with the smallest rate margin; power steps move from the user with
the largest margin to the one with the smallest. It needs the last slot's
rates, so it reads ``info`` (the trainer and the agent node pass it).
"""

from __future__ import annotations

import numpy as np

# move indices of the simulator's action table: -x, +x, stay, -y, +y
_MINUS_X, _PLUS_X, _STAY, _MINUS_Y, _PLUS_Y = range(5)


class GreedyPolicy:
    needs_info = True
    learning_rate = None
    epsilon = None

    def __init__(self, branch_names: list[str], noop: list[int], nvec: list[int]):
        self.names = list(branch_names)
        self.noop = np.asarray(noop, dtype=np.int64)
        self.nvec = np.asarray(nvec, dtype=np.int64)
        self.can_move = self.nvec[0] == 5
        self.power_branches = np.array(
            [i for i, n in enumerate(self.names) if n.startswith("power_")], dtype=np.int64
        )

    def act(self, obs: np.ndarray, explore: bool = False, info: dict | None = None) -> np.ndarray:
        b = obs.shape[0]
        actions = np.tile(self.noop, (b, 1))
        if info is None:
            return actions
        rates = np.asarray(info["rates_bps"], dtype=np.float64).reshape(b, -1)
        rate_min = np.asarray(info["rate_min_bps"], dtype=np.float64).reshape(b, -1)[:, :1]
        margin = rates / rate_min
        worst = np.argmin(margin, axis=1)
        failing = margin[np.arange(b), worst] < 1.0
        if self.can_move:
            uav = np.asarray(info["uav_position_m"]).reshape(b, -1)[:, :2]
            users = np.asarray(info["user_positions_m"]).reshape(b, -1, 2)
            delta = users[np.arange(b), worst] - uav
            along_x = np.abs(delta[:, 0]) >= np.abs(delta[:, 1])
            move = np.where(
                along_x,
                np.where(delta[:, 0] > 0, _PLUS_X, _MINUS_X),
                np.where(delta[:, 1] > 0, _PLUS_Y, _MINUS_Y),
            )
            actions[:, 0] = np.where(failing, move, _STAY)
        if self.power_branches.size:
            best = np.argmax(margin, axis=1)
            rows = np.nonzero(failing & (best != worst))[0]
            actions[rows, self.power_branches[worst[rows]]] = 2  # +p~ to the worst
            actions[rows, self.power_branches[best[rows]]] = 0  # -p~ from the best
        return actions

    # the Policy protocol, nothing to learn
    def observe(self, *args, **kwargs) -> None:
        return None

    def update(self):
        return None

    def on_episode_end(self, episode: int) -> None:
        return None

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        return None
