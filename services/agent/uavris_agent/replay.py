"""Experience replay memory D of Algorithm 1 (seed paper, Section III; size e = 10000 in
Table II) as a numpy ring buffer fed by a batched (vector) environment."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["ReplayBuffer"]

_FIELDS = ("obs", "actions", "rewards", "next_obs", "dones", "horizons")


class ReplayBuffer:
    """Ring buffer of transitions (s, a, r, s', done).

    Storage: ``obs``/``next_obs`` float32 (capacity, obs_dim), ``actions`` int64
    (capacity, n_branches), ``rewards`` float32 (capacity,), ``dones`` bool (capacity,),
    ``horizons`` int16 (capacity,): how many rewards ``rewards`` sums (1 for a one-step
    transition, n for an n-step return), so the target discounts s' by gamma^horizon.
    When full, the oldest transitions are overwritten first.

    ``dones`` must be the *terminated* flags only: an episode cut by the time limit
    (truncated) still bootstraps from s'.
    """

    def __init__(self, capacity: int, obs_dim: int, n_branches: int):
        for name, v in (("capacity", capacity), ("obs_dim", obs_dim), ("n_branches", n_branches)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.n_branches = int(n_branches)
        self._obs = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self._next_obs = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self._actions = np.zeros((self.capacity, self.n_branches), dtype=np.int64)
        self._rewards = np.zeros(self.capacity, dtype=np.float32)
        self._dones = np.zeros(self.capacity, dtype=bool)
        self._horizons = np.ones(self.capacity, dtype=np.int16)
        self._pos = 0  # next write index
        self._size = 0

    def __len__(self) -> int:
        return self._size

    @property
    def position(self) -> int:
        """Index the next transition is written to."""
        return self._pos

    def add_batch(self, obs, actions, rewards, next_obs, dones, horizons=None) -> None:
        """Append B transitions, row order = time order.

        Args:
            obs, next_obs: (B, obs_dim) float, observations s and s'.
            actions: (B, n_branches) integer action indices.
            rewards: (B,) float rewards.
            dones: (B,) bool, terminated flags (not truncation).
            horizons: (B,) int >= 1, rewards summed per transition (None: all 1).
        """
        obs = np.asarray(obs, dtype=np.float32)
        next_obs = np.asarray(next_obs, dtype=np.float32)
        actions = np.asarray(actions)
        rewards = np.asarray(rewards, dtype=np.float32)
        dones = np.asarray(dones)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must have shape (B, {self.obs_dim}), got {obs.shape}")
        b = obs.shape[0]
        if next_obs.shape != (b, self.obs_dim):
            raise ValueError(
                f"next_obs must have shape ({b}, {self.obs_dim}), got {next_obs.shape}"
            )
        if actions.shape != (b, self.n_branches) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(
                f"actions must be integers of shape ({b}, {self.n_branches}), "
                f"got {actions.dtype} {actions.shape}"
            )
        if rewards.shape != (b,):
            raise ValueError(f"rewards must have shape ({b},), got {rewards.shape}")
        if dones.shape != (b,):
            raise ValueError(f"dones must have shape ({b},), got {dones.shape}")
        horizons = (np.ones(b, dtype=np.int16) if horizons is None
                    else np.asarray(horizons))
        if horizons.shape != (b,) or np.any(horizons < 1) or np.any(horizons > 1000):
            raise ValueError(f"horizons must be ({b},) integers in [1, 1000]")
        if b == 0:
            return
        if b > self.capacity:  # only the newest `capacity` rows can survive
            skip = b - self.capacity
            obs, actions, rewards, next_obs, dones, horizons = (
                x[skip:] for x in (obs, actions, rewards, next_obs, dones, horizons)
            )
            self._pos = (self._pos + skip) % self.capacity
            b = self.capacity
        idx = (self._pos + np.arange(b)) % self.capacity
        self._obs[idx] = obs
        self._next_obs[idx] = next_obs
        self._actions[idx] = actions
        self._rewards[idx] = rewards
        self._dones[idx] = dones.astype(bool)
        self._horizons[idx] = horizons.astype(np.int16)
        self._pos = int((self._pos + b) % self.capacity)
        self._size = min(self._size + b, self.capacity)

    def _chronological_indices(self) -> np.ndarray:
        if self._size < self.capacity:
            return np.arange(self._size)
        return (self._pos + np.arange(self.capacity)) % self.capacity

    def contents(self) -> dict[str, np.ndarray]:
        """All stored transitions, oldest first (copies)."""
        idx = self._chronological_indices()
        return self._gather(idx)

    def _gather(self, idx) -> dict[str, np.ndarray]:
        return {
            "obs": self._obs[idx],
            "actions": self._actions[idx],
            "rewards": self._rewards[idx],
            "next_obs": self._next_obs[idx],
            "dones": self._dones[idx],
            "horizons": self._horizons[idx],
        }

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Uniform sample with replacement of ``batch_size`` transitions (numpy dict).

        Keys: obs (n, D) float32, actions (n, nb) int64, rewards (n,) float32,
        next_obs (n, D) float32, dones (n,) bool, horizons (n,) int16. Only ``rng``
        supplies randomness.
        """
        if int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self._size, size=int(batch_size))
        return self._gather(idx)

    def state_dict(self) -> dict:
        """Exact snapshot (filled part, write position, size) as torch tensors and ints,
        so it survives ``torch.save`` / ``torch.load(weights_only=True)``."""
        n = self._size  # before the first wrap rows 0..size-1 are the filled ones
        return {
            "capacity": self.capacity,
            "obs_dim": self.obs_dim,
            "n_branches": self.n_branches,
            "pos": self._pos,
            "size": self._size,
            "obs": torch.from_numpy(self._obs[:n].copy()),
            "actions": torch.from_numpy(self._actions[:n].copy()),
            "rewards": torch.from_numpy(self._rewards[:n].copy()),
            "next_obs": torch.from_numpy(self._next_obs[:n].copy()),
            "dones": torch.from_numpy(self._dones[:n].copy()),
            "horizons": torch.from_numpy(self._horizons[:n].copy()),
        }

    def load_state_dict(self, state: dict) -> None:
        for key in ("capacity", "obs_dim", "n_branches"):
            if int(state[key]) != getattr(self, key):
                raise ValueError(
                    f"replay state has {key}={state[key]}, buffer has {getattr(self, key)}"
                )
        n = int(state["size"])
        pos = int(state["pos"])
        if not (0 <= n <= self.capacity) or not (0 <= pos < self.capacity):
            raise ValueError(f"replay state has invalid size={n} or pos={pos}")
        for name in _FIELDS:
            if name == "horizons" and name not in state:  # checkpoints before n-step
                self._horizons[:] = 1
                continue
            arr = np.asarray(state[name].numpy() if torch.is_tensor(state[name]) else state[name])
            if arr.shape[0] != n:
                raise ValueError(f"replay state field {name} has {arr.shape[0]} rows, size is {n}")
            dest = getattr(self, "_" + name)
            dest[:n] = arr
            dest[n:] = 0
        self._pos = pos
        self._size = n
