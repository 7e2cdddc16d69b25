"""Q-networks for a MultiDiscrete action (seed paper, Section III and Section V).

The paper uses "a 3 layer CNN with 50 nodes in hidden layer" on a flat state vector
(UAV and user coordinates, RIS phases, powers). On a flat vector a convolution has no
spatial structure to exploit, so the faithful reading is an MLP:
obs -> 50 -> 50 -> output (ReLU). Two output layouts:

* ``BranchingQNetwork``: shared trunk + one linear head per action branch (action
  branching, Tavakoli, Pardo, Kormushev, AAAI 2018). Outputs sum(nvec) values instead
  of prod(nvec) = 5 * 3^N * 3^K, which keeps the paper's action set tractable.
* ``JointQNetwork``: one output per joint action, as in plain DQN; only for small
  scenarios.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .configs import DEFAULT_MAX_JOINT_ACTIONS
from .schedules import validate_nvec, validate_obs_dim

__all__ = [
    "BranchingQNetwork",
    "JointQNetwork",
    "joint_to_branches",
    "branches_to_joint",
    "DEFAULT_MAX_JOINT_ACTIONS",
]


def _mlp_trunk(obs_dim: int, hidden: int, num_hidden_layers: int) -> nn.Sequential:
    validate_obs_dim(obs_dim)
    if int(hidden) != hidden or hidden < 1:
        raise ValueError(f"hidden must be an integer >= 1, got {hidden!r}")
    if int(num_hidden_layers) != num_hidden_layers or num_hidden_layers < 1:
        raise ValueError(f"num_hidden_layers must be an integer >= 1, got {num_hidden_layers!r}")
    layers: list[nn.Module] = []
    width = int(obs_dim)
    for _ in range(int(num_hidden_layers)):
        layers += [nn.Linear(width, int(hidden)), nn.ReLU()]
        width = int(hidden)
    return nn.Sequential(*layers)


def _init_linear(module: nn.Module, generator: torch.Generator | None) -> None:
    """PyTorch's default nn.Linear initialisation, but drawn from ``generator`` so that
    building a network does not touch (or depend on) the global torch RNG."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.kaiming_uniform_(m.weight, a=math.sqrt(5), generator=generator)
            bound = 1.0 / math.sqrt(m.in_features)
            nn.init.uniform_(m.bias, -bound, bound, generator=generator)


class BranchingQNetwork(nn.Module):
    """Shared MLP trunk and one linear head per branch: Q_d(s, a_d), d = 1..nb.

    Args:
        obs_dim: length D of the flat observation.
        nvec: branch sizes n_d (nb,), e.g. [5, 3, ..., 3].
        hidden: width of each hidden layer (paper: 50).
        num_hidden_layers: number of hidden layers (2: obs -> 50 -> 50 -> heads).
        dueling: if True, add a state-value stream, Q_d = V(s) + A_d - mean(A_d)
            (the BDQ form of Tavakoli et al. 2018). Off by default because the paper
            uses a plain Q-network.
        generator: torch Generator for the initial weights (None: global RNG).

    forward(obs (batch, D) float32) -> (batch, nb, max(nvec)) float32; slots
    a_d >= n_d are -inf so max/argmax over the last axis ignore them.
    """

    def __init__(
        self,
        obs_dim: int,
        nvec,
        hidden: int = 50,
        num_hidden_layers: int = 2,
        dueling: bool = False,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        nv = validate_nvec(nvec)
        self.obs_dim = int(obs_dim)
        self.nvec = tuple(int(n) for n in nv)
        self.dueling = bool(dueling)
        # nn.Linear's constructor draws default weights from the global RNG; fork it so
        # building a network leaves global state alone (weights come from `generator`).
        with torch.random.fork_rng(devices=[]):
            self.trunk = _mlp_trunk(obs_dim, hidden, num_hidden_layers)
            # One Linear with sum(nvec) outputs == nb independent linear heads side by side.
            self.heads = nn.Linear(int(hidden), int(nv.sum()))
            self.value = nn.Linear(int(hidden), 1) if self.dueling else None
        max_n = int(nv.max())
        offsets = np.concatenate([[0], np.cumsum(nv)[:-1]])
        cols = np.arange(max_n)
        mask = cols[None, :] < nv[:, None]
        index = np.where(mask, offsets[:, None] + cols[None, :], 0)
        self.register_buffer("_index", torch.as_tensor(index, dtype=torch.long), persistent=False)
        self.register_buffer("_mask", torch.as_tensor(mask), persistent=False)
        self.register_buffer(
            "_counts", torch.as_tensor(nv, dtype=torch.float32), persistent=False
        )
        _init_linear(self, generator)

    @property
    def n_branches(self) -> int:
        return len(self.nvec)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = self.trunk(obs)
        flat = self.heads(z)  # (batch, sum(nvec))
        q = flat[:, self._index]  # (batch, nb, max_n)
        if self.dueling:
            adv = q.masked_fill(~self._mask, 0.0)
            mean = adv.sum(dim=-1, keepdim=True) / self._counts[:, None]
            q = self.value(z)[:, :, None] + q - mean
        return q.masked_fill(~self._mask, float("-inf"))


class JointQNetwork(nn.Module):
    """MLP with one output per joint action (prod(nvec) outputs), plain DQN; with
    ``dueling`` a state-value stream is added (Wang et al., ICML 2016).

    The joint index is the mixed-radix number of the branch indices, first branch most
    significant (``branches_to_joint``).

    Raises:
        ValueError: when prod(nvec) > max_joint_actions (the paper's full action set
            5 * 3^N * 3^K is far too large; use BranchingQNetwork).
    """

    def __init__(
        self,
        obs_dim: int,
        nvec,
        hidden: int = 50,
        num_hidden_layers: int = 2,
        max_joint_actions: int = DEFAULT_MAX_JOINT_ACTIONS,
        generator: torch.Generator | None = None,
        dueling: bool = False,
    ):
        super().__init__()
        nv = validate_nvec(nvec)
        n_joint = math.prod(int(n) for n in nv)  # Python int: no overflow
        if n_joint > max_joint_actions:
            raise ValueError(
                f"joint action head needs prod(nvec) = {n_joint} outputs for nvec with "
                f"{nv.size} branches {nv.tolist()}, above max_joint_actions="
                f"{max_joint_actions}; use the branching head for this scenario size"
            )
        self.obs_dim = int(obs_dim)
        self.nvec = tuple(int(n) for n in nv)
        self.n_joint = int(n_joint)
        self.dueling = bool(dueling)
        with torch.random.fork_rng(devices=[]):  # see BranchingQNetwork
            self.trunk = _mlp_trunk(obs_dim, hidden, num_hidden_layers)
            self.head = nn.Linear(int(hidden), self.n_joint)
            self.value = nn.Linear(int(hidden), 1) if self.dueling else None
        _init_linear(self, generator)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (batch, D) -> Q (batch, prod(nvec)).

        Dueling (Wang et al., ICML 2016): Q = V(s) + A(s, a) - mean_a A(s, a)."""
        z = self.trunk(obs)
        q = self.head(z)
        if self.dueling:
            q = self.value(z) + q - q.mean(dim=-1, keepdim=True)
        return q


def _radix_weights(nv: np.ndarray) -> np.ndarray:
    # weight of branch d = prod(nvec[d+1:]); first branch most significant
    w = np.ones(nv.size, dtype=np.int64)
    for d in range(nv.size - 2, -1, -1):
        w[d] = w[d + 1] * nv[d + 1]
    return w


def branches_to_joint(actions, nvec) -> np.ndarray:
    """Branch indices (..., nb) -> joint index (...,) int64, mixed radix, first branch
    most significant: j = sum_d a_d * prod(nvec[d+1:])."""
    nv = validate_nvec(nvec)
    if math.prod(int(n) for n in nv) > np.iinfo(np.int64).max:
        raise ValueError(f"prod(nvec) for nvec={nv.tolist()} does not fit in int64")
    a = np.asarray(actions, dtype=np.int64)
    if a.shape[-1:] != (nv.size,):
        raise ValueError(f"actions must have last axis {nv.size}, got shape {a.shape}")
    if np.any(a < 0) or np.any(a >= nv):
        raise ValueError("actions must satisfy 0 <= a[..., d] < nvec[d]")
    return (a * _radix_weights(nv)).sum(axis=-1)


def joint_to_branches(joint, nvec) -> np.ndarray:
    """Joint index (...,) -> branch indices (..., nb) int64; inverse of branches_to_joint."""
    nv = validate_nvec(nvec)
    n_joint = math.prod(int(n) for n in nv)
    if n_joint > np.iinfo(np.int64).max:
        raise ValueError(f"prod(nvec) for nvec={nv.tolist()} does not fit in int64")
    j = np.asarray(joint, dtype=np.int64)
    if np.any(j < 0) or np.any(j >= n_joint):
        raise ValueError(f"joint indices must be in [0, {n_joint})")
    w = _radix_weights(nv)
    return (j[..., None] // w) % nv
