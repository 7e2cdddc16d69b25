"""Tabular Q-learning baseline (eq. (22), "conventional Q-learning" of Fig. 3).

Q(s_t, a_t) <- (1 - alpha) Q(s_t, a_t) + alpha [r_t + gamma max_a Q(s_{t+1}, a)]   (22)

on a uniformly discretised observation. Decisions:

* State: each observation entry (in [0, 1]) is cut into ``bins`` equal bins; the tuple
  of bin indices is the table key. The table is sparse (dict), rows appear on the
  first update of a state; unseen states read as ``init_q``.
* Action: the joint set 5 * 3^N * 3^K of the paper cannot be tabulated, so the default
  ``table="factored"`` keeps one table per branch, Q_d(s, a_d), updated with the same
  common target as the branching DQN:
  y = r + gamma (1 - done) (1/nb) sum_d max_{a_d} Q_d(s', a_d),
  Q_d(s, a_d) <- (1 - alpha) Q_d(s, a_d) + alpha y  for every branch d.
  With one branch this is exactly eq. (22). ``table="joint"`` is eq. (22) on the joint
  action (only when prod(nvec) <= max_joint_actions).
* Updates are online, as in eq. (22): ``observe`` applies them to the batch rows in row
  order. ``update()`` only reports 1/2 * mean squared TD error of the transitions applied
  since the previous call (None if none), matching the DQN loss scale.
* ``dones`` are terminated flags only (truncated episodes keep bootstrapping).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from .configs import QLearningConfig  # torch-free, so that the gateway can validate options
from .networks import branches_to_joint, joint_to_branches
from .schedules import (
    EpsilonGreedy,
    check_actions,
    learning_rate_for_episode,
    validate_nvec,
    validate_obs_dim,
)

__all__ = ["StateDiscretiser", "QLearningConfig", "QLearningAgent"]


class StateDiscretiser:
    """Uniform bins on [0, 1] per observation entry.

    Args:
        obs_dim: observation length D.
        bins_per_dim: int (same for all entries) or a length-D list, each >= 1.

    Values are clipped to [0, 1] first (guards against rounding at the edges); x = 1
    falls in the last bin.
    """

    def __init__(self, obs_dim: int, bins_per_dim: int | list[int] = 10):
        self.obs_dim = validate_obs_dim(obs_dim)
        bins = np.asarray(bins_per_dim)
        if bins.ndim == 0:
            bins = np.full(self.obs_dim, bins)
        if bins.shape != (self.obs_dim,) or np.any(bins < 1) or np.any(bins != np.round(bins)):
            raise ValueError(
                f"bins_per_dim must be an integer >= 1 or a list of {self.obs_dim} of them, "
                f"got {bins_per_dim!r}"
            )
        self.bins = bins.astype(np.int64)

    def __call__(self, obs) -> np.ndarray:
        """obs (B, D) float in [0, 1] -> bin indices (B, D) int64."""
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"obs must have shape (B, {self.obs_dim}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("obs must be finite")
        idx = np.floor(np.clip(x, 0.0, 1.0) * self.bins).astype(np.int64)
        return np.minimum(idx, self.bins - 1)

    def keys(self, obs) -> list[bytes]:
        """Hashable table keys, one per row."""
        return [row.tobytes() for row in self(obs)]


class QLearningAgent:
    """Tabular Q-learning over a MultiDiscrete action (implements ``Policy``)."""

    def __init__(self, obs_dim: int, nvec, config: QLearningConfig | None = None):
        self.config = config if config is not None else QLearningConfig()
        cfg = self.config
        self.nvec = validate_nvec(nvec)
        self.n_branches = int(self.nvec.size)
        self.discretiser = StateDiscretiser(obs_dim, cfg.bins_per_dim)
        self.obs_dim = self.discretiser.obs_dim
        self._template = self._make_template(cfg)
        self.table: dict[bytes, np.ndarray] = {}
        self._rng = np.random.default_rng(cfg.seed)
        self._explorer = EpsilonGreedy(cfg.epsilon, mode=cfg.exploration)
        self._lr = float(cfg.lr0)
        self.episodes = 0
        self._td_sq_sum = 0.0
        self._td_count = 0

    def _make_template(self, cfg: QLearningConfig) -> np.ndarray:
        """Row of a state not visited yet: (1, prod(nvec)) joint or (nb, max_n) factored."""
        if cfg.table == "joint":
            n_joint = math.prod(int(n) for n in self.nvec)
            if n_joint > cfg.max_joint_actions:
                raise ValueError(
                    f"joint Q-table needs prod(nvec) = {n_joint} actions for nvec "
                    f"{self.nvec.tolist()}, above max_joint_actions={cfg.max_joint_actions}; "
                    f"use table='factored'"
                )
            return np.full((1, n_joint), cfg.init_q, dtype=np.float64)
        template = np.full((self.n_branches, int(self.nvec.max())), -np.inf)
        for d, n in enumerate(self.nvec):
            template[d, :n] = cfg.init_q
        return template

    @property
    def learning_rate(self) -> float:
        return self._lr

    @property
    def epsilon(self) -> float:
        return self._explorer.epsilon

    @property
    def n_states(self) -> int:
        """Number of discretised states with a table row."""
        return len(self.table)

    def _lookup(self, key: bytes) -> np.ndarray:
        return self.table.get(key, self._template)

    def q_values(self, obs) -> np.ndarray:
        """(B, nb, max_n) factored (padded -inf) or (B, 1, prod(nvec)) joint."""
        return np.stack([self._lookup(k) for k in self.discretiser.keys(obs)])

    def greedy(self, obs) -> np.ndarray:
        idx = self.q_values(obs).argmax(axis=-1)  # first maximum on ties
        if self.config.table == "joint":
            return joint_to_branches(idx[:, 0], self.nvec)
        return idx.astype(np.int64)

    def act(self, obs, explore: bool = True) -> np.ndarray:
        greedy = self.greedy(obs)
        if not explore:
            return greedy
        return self._explorer.select(greedy, self.nvec, self._rng)

    def observe(self, obs, actions, rewards, next_obs, dones) -> None:
        """Apply eq. (22) to each of the B transitions, in row order."""
        keys = self.discretiser.keys(obs)
        next_keys = self.discretiser.keys(next_obs)
        b = len(keys)
        actions = np.asarray(actions)
        rewards = np.asarray(rewards, dtype=np.float64) * self.config.reward_scale
        dones = np.asarray(dones, dtype=bool)
        if len(next_keys) != b or actions.shape != (b, self.n_branches):
            raise ValueError(
                f"need next_obs ({b}, {self.obs_dim}) and actions ({b}, {self.n_branches}), "
                f"got {len(next_keys)} rows and {actions.shape}"
            )
        if rewards.shape != (b,) or dones.shape != (b,):
            raise ValueError(f"rewards and dones must have shape ({b},)")
        if not np.all(np.isfinite(rewards)):
            raise ValueError("rewards must be finite")
        actions = check_actions(actions, self.nvec).astype(np.int64)
        joint = self.config.table == "joint"
        if joint:
            cols = branches_to_joint(actions, self.nvec)
        gamma, lr = self.config.gamma, self._lr
        for i in range(b):
            nq = self._lookup(next_keys[i])
            boot = nq.max(axis=-1).mean()  # joint: one row, so this is max_a Q(s', a)
            y = rewards[i] + (0.0 if dones[i] else gamma * boot)
            row = self.table.get(keys[i])
            if row is None:
                row = self._template.copy()
                self.table[keys[i]] = row
            if joint:
                sel = (np.zeros(1, dtype=np.int64), cols[i : i + 1])
            else:
                sel = (np.arange(self.n_branches), actions[i])
            td = y - row[sel]
            row[sel] = (1.0 - lr) * row[sel] + lr * y
            self._td_sq_sum += float(np.mean(td**2))
            self._td_count += 1

    def update(self) -> float | None:
        """1/2 mean squared TD error since the last call (learning happens in observe)."""
        if self._td_count == 0:
            return None
        out = 0.5 * self._td_sq_sum / self._td_count
        self._td_sq_sum, self._td_count = 0.0, 0
        return out

    def on_episode_end(self, n_e: int) -> None:
        """Learning rate for training episode ``n_e``: eq. (28) or fixed lr0."""
        self._lr = learning_rate_for_episode(self.config, n_e)
        self.episodes = int(n_e)

    def state_dict(self) -> dict:
        """Table as tensors (keys (n, D) int64 bin indices, values (n, rows, cols)),
        RNG state and counters; loads with ``torch.load(weights_only=True)``."""
        n = len(self.table)
        keys = np.array(
            [np.frombuffer(k, dtype=np.int64) for k in self.table], dtype=np.int64
        ).reshape(n, self.obs_dim)
        values = (
            np.stack(list(self.table.values())) if n else np.zeros((0,) + self._template.shape)
        )
        return copy.deepcopy(
            {
                "kind": "qlearning",
                "config": self.config.model_dump(),
                "obs_dim": self.obs_dim,
                "nvec": self.nvec.tolist(),
                "keys": torch.from_numpy(keys),
                "values": torch.from_numpy(values.astype(np.float64)),
                "rng": self._rng.bit_generator.state,
                "lr": self._lr,
                "episodes": self.episodes,
                "td_sq_sum": self._td_sq_sum,
                "td_count": self._td_count,
            }
        )

    def load_state_dict(self, state: dict) -> None:
        if state.get("kind") != "qlearning":
            raise ValueError(f"state kind must be 'qlearning', got {state.get('kind')!r}")
        if int(state["obs_dim"]) != self.obs_dim or list(state["nvec"]) != self.nvec.tolist():
            raise ValueError(
                f"checkpoint is for obs_dim={state['obs_dim']}, nvec={list(state['nvec'])}; "
                f"agent has obs_dim={self.obs_dim}, nvec={self.nvec.tolist()}"
            )
        state = copy.deepcopy(state)
        cfg = QLearningConfig(**state["config"])
        values = state["values"].numpy()
        if values.shape[1:] != self._template.shape or cfg.table != self.config.table:
            raise ValueError("checkpoint table layout does not match this agent")
        self.config = cfg
        self._template = self._make_template(cfg)
        self.discretiser = StateDiscretiser(self.obs_dim, cfg.bins_per_dim)
        self._explorer = EpsilonGreedy(cfg.epsilon, mode=cfg.exploration)
        keys = state["keys"].numpy().astype(np.int64)
        self.table = {k.tobytes(): v.copy() for k, v in zip(keys, values)}
        self._rng.bit_generator.state = state["rng"]
        self._lr = float(state["lr"])
        self.episodes = int(state["episodes"])
        self._td_sq_sum = float(state["td_sq_sum"])
        self._td_count = int(state["td_count"])
