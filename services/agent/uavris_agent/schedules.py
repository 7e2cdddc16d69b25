"""Learning-rate decay (eq. (28)) and epsilon-greedy exploration (eq. (27)).

Both follow Section III of Liu, Liu, Chen, IEEE JSAC 39(7) 2021 (the seed paper).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

__all__ = ["decaying_learning_rate", "EpsilonGreedy", "validate_nvec", "validate_obs_dim",
           "check_actions", "epsilon_for_episode", "linear_epsilon"]


def validate_nvec(nvec) -> np.ndarray:
    """Check a branch-size vector (``MultiDiscrete.nvec``) and return it as int64 (nb,).

    Every branch must have at least one action and there must be at least one branch.
    """
    arr = np.asarray(nvec)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"nvec must be a non-empty 1-D sequence of branch sizes, got {nvec!r}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError(f"nvec must contain integers >= 1, got {nvec!r}")
    arr = arr.astype(np.int64)
    if np.any(arr < 1):
        raise ValueError(f"nvec entries must be >= 1, got {nvec!r}")
    return arr


def validate_obs_dim(obs_dim) -> int:
    """An observation length: an integer >= 1."""
    if int(obs_dim) != obs_dim or obs_dim < 1:
        raise ValueError(f"obs_dim must be an integer >= 1, got {obs_dim!r}")
    return int(obs_dim)


def check_actions(actions, nvec: np.ndarray, batch: int | None = None) -> np.ndarray:
    """Branch indices ``0 <= a[:, d] < nvec[d]``, of shape (batch, nb) when ``batch`` is
    given; returned as an array (its dtype unchanged)."""
    a = np.asarray(actions)
    if batch is not None and a.shape != (batch, nvec.size):
        raise ValueError(f"actions must have shape ({batch}, {nvec.size}), got {a.shape}")
    if np.any(a < 0) or np.any(a >= nvec):
        raise ValueError(f"actions must satisfy 0 <= a[:, d] < nvec[d] = {nvec.tolist()}")
    return a


def decaying_learning_rate(
    alpha0: float, eta: float, episode: int, floor: float | None = None
) -> float:
    """Learning rate at training episode ``episode``: alpha0 / (1 + eta * n_e), eq. (28).

    Args:
        alpha0: initial learning rate alpha_0 (> 0); Table II uses 0.1.
        eta: decay constant eta (>= 0); Table II uses 0.001. eta = 0 is a fixed rate.
        episode: number of completed training episodes n_e (>= 0).
        floor: optional lower clamp (>= 0). The paper says the rate "decays from 0.1 to
            0.001" (Section V) without saying how it stops; the clamp makes that explicit.

    Returns:
        The learning rate (float, unitless).
    """
    if not (math.isfinite(alpha0) and alpha0 > 0):
        raise ValueError(f"alpha0 must be a finite number > 0, got {alpha0!r}")
    if not (math.isfinite(eta) and eta >= 0):
        raise ValueError(f"eta must be a finite number >= 0, got {eta!r}")
    if int(episode) != episode or episode < 0:
        raise ValueError(f"episode must be an integer >= 0, got {episode!r}")
    if floor is not None and not (math.isfinite(floor) and floor >= 0):
        raise ValueError(f"floor must be None or a finite number >= 0, got {floor!r}")
    lr = alpha0 / (1.0 + eta * int(episode))
    if floor is not None:
        lr = max(lr, floor)
    return float(lr)


class EpsilonGreedy:
    """Epsilon-greedy selection of eq. (27).

    Eq. (27): the greedy action is taken with probability 1 - eps, and each of the
    *other* |A| - 1 actions with probability eps / (|A| - 1). (Algorithm 1's wording
    "uniformly with probability eps" would let the random draw hit the greedy action;
    eq. (27) is the precise statement and is what this class implements.)

    Branching (factored) actions, ``mode="per_branch"`` (default): eq. (27) is applied to
    every branch d independently, with |A| replaced by the branch size n_d. The joint
    action then differs from the greedy one with probability 1 - (1 - eps)^D, which is
    what a branching agent needs to explore all D branches (Tavakoli et al., AAAI 2018,
    explore per branch). A branch of size 1 always takes its only action.

    ``mode="joint"`` applies eq. (27) to the joint action set (size prod(nvec)): with
    probability eps, a uniformly random joint action other than the greedy one (drawn by
    rejection, so prod(nvec) never has to be formed). With a single branch both modes
    are identical.

    Random numbers: every call draws the same amount from ``rng`` whatever the outcome
    (except the rare rejection redraws of ``mode="joint"``), so runs are reproducible.
    """

    def __init__(self, epsilon: float, mode: Literal["per_branch", "joint"] = "per_branch"):
        if not (math.isfinite(epsilon) and 0.0 <= epsilon <= 1.0):
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
        if mode not in ("per_branch", "joint"):
            raise ValueError(f"mode must be 'per_branch' or 'joint', got {mode!r}")
        self.epsilon = float(epsilon)
        self.mode = mode

    def select(self, greedy, nvec, rng: np.random.Generator) -> np.ndarray:
        """Apply exploration to greedy actions.

        Args:
            greedy: int array (B, nb), greedy index per branch, 0 <= greedy[:, d] < nvec[d].
            nvec: branch sizes (nb,).
            rng: numpy Generator, the only source of randomness.

        Returns:
            int64 array (B, nb) of chosen actions.
        """
        nvec = validate_nvec(nvec)
        greedy = np.asarray(greedy)
        if greedy.ndim != 2 or greedy.shape[1] != nvec.size:
            raise ValueError(
                f"greedy must have shape (B, {nvec.size}), got {greedy.shape}"
            )
        greedy = greedy.astype(np.int64)
        if np.any(greedy < 0) or np.any(greedy >= nvec):
            raise ValueError("greedy actions must satisfy 0 <= greedy[:, d] < nvec[d]")
        if self.mode == "per_branch":
            return self._per_branch(greedy, nvec, rng)
        return self._joint(greedy, nvec, rng)

    def _per_branch(self, greedy, nvec, rng):
        b, nb = greedy.shape
        explore = rng.random((b, nb)) < self.epsilon
        # An offset in {1, ..., n_d - 1} added modulo n_d is uniform over the other actions.
        offset = 1 + np.floor(rng.random((b, nb)) * (nvec - 1)).astype(np.int64)
        other = (greedy + offset) % nvec
        explore &= nvec > 1
        return np.where(explore, other, greedy)

    def _joint(self, greedy, nvec, rng):
        b, nb = greedy.shape
        out = greedy.copy()
        explore = rng.random(b) < self.epsilon
        if np.all(nvec == 1):
            return out
        rows = np.flatnonzero(explore)
        draw = rng.integers(0, nvec, size=(rows.size, nb))
        same = np.all(draw == greedy[rows], axis=1)
        while np.any(same):  # reject the greedy action itself: uniform over the others
            draw[same] = rng.integers(0, nvec, size=(int(same.sum()), nb))
            same = np.all(draw == greedy[rows], axis=1)
        out[rows] = draw
        return out

    @staticmethod
    def probabilities(greedy_index: int, n_actions: int, epsilon: float) -> np.ndarray:
        """Selection probabilities of eq. (27) for one branch of ``n_actions`` actions."""
        if n_actions < 1 or not (0 <= greedy_index < n_actions):
            raise ValueError("need n_actions >= 1 and 0 <= greedy_index < n_actions")
        if n_actions == 1:
            return np.ones(1)
        p = np.full(n_actions, epsilon / (n_actions - 1))
        p[greedy_index] = 1.0 - epsilon
        return p


def learning_rate_for_episode(config, n_e) -> float:
    """The learning rate of training episode ``n_e`` for a DQN or Q-learning config:
    eq. (28) for ``lr_schedule == "decaying"``, else the fixed ``lr0``."""
    if int(n_e) != n_e or n_e < 0:
        raise ValueError(f"n_e must be an integer >= 0, got {n_e!r}")
    if config.lr_schedule == "decaying":
        return decaying_learning_rate(config.lr0, config.lr_decay_eta, int(n_e), config.lr_floor)
    return float(config.lr0)




def linear_epsilon(start: float, final: float, decay_episodes: int, episode: int) -> float:
    """Exploration ratio after ``episode`` training episodes: linear from ``start`` to
    ``final`` over ``decay_episodes``, then ``final`` (the schedule of Mnih et al.,
    Nature 2015, counted in episodes here because the learning rate is too)."""
    for name, v in (("start", start), ("final", final)):
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise ValueError(f"{name} must be in [0, 1], got {v!r}")
    if int(decay_episodes) != decay_episodes or decay_episodes < 0:
        raise ValueError(f"decay_episodes must be an integer >= 0, got {decay_episodes!r}")
    if int(episode) != episode or episode < 0:
        raise ValueError(f"episode must be an integer >= 0, got {episode!r}")
    if decay_episodes == 0 or episode >= decay_episodes:
        return float(final)
    return float(start + (final - start) * episode / decay_episodes)


def epsilon_for_episode(config, n_e) -> float:
    """The exploration ratio of training episode ``n_e`` for a DQN config: the constant
    ``epsilon`` of eq. (27) (Table II: 0.1) unless ``epsilon_start`` sets a linear decay
    from ``epsilon_start`` to ``epsilon`` over ``epsilon_decay_episodes``."""
    start = getattr(config, "epsilon_start", None)
    if start is None:
        return float(config.epsilon)
    return linear_epsilon(start, config.epsilon, config.epsilon_decay_episodes, int(n_e))
