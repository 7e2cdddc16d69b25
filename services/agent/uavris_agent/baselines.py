"""The common ``Policy`` protocol and two non-learning baselines.

Every controller (DQNAgent, QLearningAgent, RandomPolicy, StaticPolicy) works on
MultiDiscrete index vectors: ``act(obs (B, D), explore) -> (B, nb) int64``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .schedules import validate_nvec

__all__ = ["Policy", "RandomPolicy", "StaticPolicy", "default_noop_action"]


@runtime_checkable
class Policy(Protocol):
    """What a training / evaluation loop may call.

    * ``act(obs, explore)``: actions (B, nb) for observations (B, D).
    * ``observe(obs, actions, rewards, next_obs, dones)``: B transitions; ``dones`` are
      the terminated flags only (truncation keeps bootstrapping).
    * ``update()``: one learning step; returns a loss or None (nothing to learn yet).
    * ``on_episode_end(n_e)``: n_e completed training episodes (drives eq. (28)).
    * ``state_dict()`` / ``load_state_dict()``: exact checkpoint / resume.
    * ``learning_rate`` / ``epsilon``: current values, None where not applicable.
    """

    def act(self, obs, explore: bool = True) -> np.ndarray: ...

    def observe(self, obs, actions, rewards, next_obs, dones) -> None: ...

    def update(self) -> float | None: ...

    def on_episode_end(self, n_e: int) -> None: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...

    @property
    def learning_rate(self) -> float | None: ...

    @property
    def epsilon(self) -> float | None: ...


def default_noop_action(nvec) -> np.ndarray:
    """The "change nothing" action of the paper's action set, from branch sizes alone.

    Branch of 5 (UAV move, order -x, +x, stay, -y, +y): 2 (stay). Branch of 3 (phase
    step -pi/10, 0, +pi/10, or power step -p, 0, +p): 1. Branch of 1 (fixed UAV): 0.
    """
    nv = validate_nvec(nvec)
    lookup = {5: 2, 3: 1, 1: 0}
    bad = [int(n) for n in nv if int(n) not in lookup]
    if bad:
        raise ValueError(f"no known no-op for branch sizes {bad}; allowed sizes are 1, 3, 5")
    return np.array([lookup[int(n)] for n in nv], dtype=np.int64)


def _batch_size(obs) -> int:
    arr = np.asarray(obs)
    if arr.ndim != 2:
        raise ValueError(f"obs must have shape (B, D), got {arr.shape}")
    return arr.shape[0]


class _NonLearning:
    def observe(self, obs, actions, rewards, next_obs, dones) -> None:
        return None

    def update(self) -> float | None:
        return None

    def on_episode_end(self, n_e: int) -> None:
        return None

    @property
    def learning_rate(self) -> float | None:
        return None

    @property
    def epsilon(self) -> float | None:
        return None


class _Stateless(_NonLearning):
    """A non-learning policy with nothing to checkpoint."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        return None


class RandomPolicy(_NonLearning):
    """Uniformly random index on every branch, independently (both explore modes)."""

    def __init__(self, nvec, seed: int = 0):
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        self.nvec = validate_nvec(nvec)
        self._rng = np.random.default_rng(int(seed))

    def act(self, obs, explore: bool = True) -> np.ndarray:
        b = _batch_size(obs)
        return self._rng.integers(0, self.nvec, size=(b, self.nvec.size)).astype(np.int64)

    def state_dict(self) -> dict:
        return {"kind": "random", "nvec": self.nvec.tolist(), "rng": self._rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        if state.get("kind") != "random" or list(state["nvec"]) != self.nvec.tolist():
            raise ValueError("state is not a RandomPolicy state for this nvec")
        self._rng.bit_generator.state = state["rng"]


class StaticPolicy(_NonLearning):
    """Always the same action vector, e.g. the no-op [2, 1, ..., 1] (hover, keep phases
    and powers); see ``default_noop_action``."""

    def __init__(self, noop_action, nvec=None):
        a = np.asarray(noop_action)
        if a.ndim != 1 or a.size == 0 or not np.issubdtype(a.dtype, np.integer) or np.any(a < 0):
            raise ValueError(
                f"noop_action must be a non-empty 1-D vector of integers >= 0, got {noop_action!r}"
            )
        if nvec is not None:
            nv = validate_nvec(nvec)
            if nv.size != a.size or np.any(a >= nv):
                raise ValueError(
                    f"noop_action {a.tolist()} must satisfy 0 <= a[d] < nvec[d] = {nv.tolist()}"
                )
        self.action = a.astype(np.int64)

    def act(self, obs, explore: bool = True) -> np.ndarray:
        b = _batch_size(obs)
        return np.tile(self.action, (b, 1))

    def state_dict(self) -> dict:
        return {"kind": "static", "action": self.action.tolist()}

    def load_state_dict(self, state: dict) -> None:
        if state.get("kind") != "static":
            raise ValueError("state is not a StaticPolicy state")
        self.action = np.asarray(state["action"], dtype=np.int64)
