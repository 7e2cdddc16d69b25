"""D-DQN agent: DQN with the decaying learning rate of eq. (28) (seed paper, Algorithm 1).

Works from (obs_dim, nvec) only: observations are flat float vectors, actions are
MultiDiscrete index vectors (B, nb).

Decisions (see also docs/model.md):

* Optimiser: plain SGD by default. Algorithm 1's update is
  theta <- theta - alpha (1/I) sum_i [y_i - Q(s_i, a_i)] grad Q (sign slip aside), i.e.
  one gradient-descent step; alpha_0 = 0.1 decaying to 0.001 (Table II, Section V) is a
  sensible SGD step size and would be far too large for Adam. Adam is an option.
* Loss: ``loss="mse"`` is 1/2 * mean_i (y_i - Q(s_i, a_i))^2 (eq. (26) as a batch
  mean). The 1/2 makes one SGD step with rate alpha exactly Algorithm 1's update, and
  makes "mse" and "huber" (smooth L1, delta = 1) agree for small errors.
* Joint head: y = r + gamma (1 - done) max_a Q_target(s', a) (Algorithm 1).
* Branching head (Tavakoli et al., AAAI 2018, BDQ): one common target per transition,
  y = r + gamma (1 - done) (1/nb) sum_d max_{a_d} Q_target_d(s', a_d), and the loss is
  the mean over branches of the per-branch losses against that y.
* Target network: theta* <- theta every ``target_update_every`` gradient steps
  (Algorithm 1 prints it reversed as theta <- theta*).
* Practitioner options, all off by default (the paper has none of them; ``ddqn-tuned``
  turns them on: ``uavris_common.algorithms.TUNED_OPTIONS``): Double-DQN targets
  (``double_q``, van Hasselt, Guez, Silver, AAAI 2016: the online network picks argmax_a'
  Q(s', a'), the target network values it), n-step returns (``n_step``, Sutton & Barto
  2018 Sec. 7.1; y = sum_{i<n} gamma^i r_{t+i} + gamma^n max Q(s_{t+n}), cut at a terminal
  step, and shorter at an episode's end, where the window bootstraps from the last state:
  truncation is not terminal), a linear epsilon schedule (``epsilon_start`` -> ``epsilon``
  over ``epsilon_decay_episodes``), dueling streams for both heads.
* Exploration: eq. (27) per branch (``EpsilonGreedy``). While the replay holds fewer
  than ``learning_starts`` transitions, exploring actions are uniform per branch
  ("at the early stage of training, the agent carries out random actions", Sec. III).
* Truncation: ``dones`` passed to ``observe`` must be the *terminated* flags only.
  Episodes that end by the time limit are truncated, not terminal, so the target keeps
  bootstrapping from s' through them.
* ``update()`` performs exactly one gradient step; a training loop calls it
  ``config.updates_per_step`` times per (vector) environment step.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from .configs import DQNConfig  # torch-free, so that the gateway can validate options
from .networks import (
    BranchingQNetwork,
    JointQNetwork,
    branches_to_joint,
    joint_to_branches,
)
from .devices import resolve_device, to_cpu
from .replay import ReplayBuffer
from .schedules import (
    EpsilonGreedy,
    check_actions,
    epsilon_for_episode,
    learning_rate_for_episode,
    validate_nvec,
    validate_obs_dim,
)

__all__ = ["DQNConfig", "DQNAgent", "joint_td_target", "branching_td_target"]


# Config fields that fix the shapes of networks, optimiser state and replay.
_STRUCTURAL = (
    "head", "dueling", "hidden", "num_hidden_layers", "max_joint_actions", "optimizer",
    "replay_capacity",
)


def _discount(gamma: float, dones, horizons, n: int, device=None) -> torch.Tensor:
    """gamma^horizon (1 - done) per transition; horizon 1 when ``horizons`` is None."""
    d = torch.as_tensor(dones, dtype=torch.bool, device=device)
    if horizons is None:
        h = torch.ones(n, dtype=torch.float32, device=device)
    else:
        h = torch.as_tensor(np.asarray(horizons), dtype=torch.float32, device=device)
    return torch.pow(torch.tensor(float(gamma), device=device), h) * (~d).float()


def _next_value(next_q: torch.Tensor, next_online_q) -> torch.Tensor:
    """max_a Q_target(s', a), or Q_target(s', argmax_a Q_online(s', a)) (Double DQN)."""
    if next_online_q is None:
        return next_q.max(dim=-1).values
    pick = torch.as_tensor(next_online_q, dtype=torch.float32,
                           device=next_q.device).argmax(dim=-1, keepdim=True)
    return next_q.gather(-1, pick).squeeze(-1)


def joint_td_target(rewards, dones, next_q, gamma: float, horizons=None,
                    next_online_q=None) -> torch.Tensor:
    """y = r + gamma^h (1 - done) max_a Q_target(s', a) (Algorithm 1; h = 1 there).

    Args:
        rewards: (n,) float, the (possibly n-step discounted) reward sums;
        dones: (n,) bool (terminated); next_q: (n, A) target Q(s', .);
        horizons: (n,) ints h, rewards summed (None: 1);
        next_online_q: (n, A) online Q(s', .) for the Double-DQN argmax (None: plain max).
    Returns: (n,) float32 targets.
    """
    nq = torch.as_tensor(next_q, dtype=torch.float32)
    r = torch.as_tensor(rewards, dtype=torch.float32, device=nq.device)
    disc = _discount(gamma, dones, horizons, r.shape[0], nq.device)
    return r + disc * _next_value(nq, next_online_q)


def branching_td_target(rewards, dones, next_q, gamma: float, horizons=None,
                        next_online_q=None) -> torch.Tensor:
    """BDQ common target y = r + gamma^h (1 - done) (1/nb) sum_d max_{a_d} Q_target_d(s', a_d).

    Args:
        rewards: (n,); dones: (n,) bool; next_q: (n, nb, max_n), padded with -inf;
        horizons, next_online_q: as for ``joint_td_target`` (per branch for the argmax).
    Returns: (n,) float32 targets (one per transition, shared by all branches).
    """
    nq = torch.as_tensor(next_q, dtype=torch.float32)
    r = torch.as_tensor(rewards, dtype=torch.float32, device=nq.device)
    value = _next_value(nq, next_online_q).mean(dim=-1)
    return r + _discount(gamma, dones, horizons, r.shape[0], nq.device) * value


class DQNAgent:
    """DQN / D-DQN agent over a MultiDiscrete action (implements ``Policy``).

    Args:
        obs_dim: observation length D.
        nvec: branch sizes (nb,).
        config: DQNConfig (defaults: Table II, decaying rate, branching head, SGD).
        device: 'auto' | 'cpu' | 'cuda[:N]' for the networks (the replay stays in host
            memory; initial weights are drawn on the CPU, the same on every device).

    "DQN with a fixed learning rate" (Fig. 3 of the paper) is this class with
    ``lr_schedule="fixed"``.
    """

    def __init__(self, obs_dim: int, nvec, config: DQNConfig | None = None,
                 device: str | torch.device | None = "cpu"):
        self.config = config if config is not None else DQNConfig()
        self.obs_dim = validate_obs_dim(obs_dim)
        self.nvec = validate_nvec(nvec)
        self.n_branches = int(self.nvec.size)
        self.device = resolve_device(device)
        cfg = self.config

        # Independent streams: exploration, minibatch sampling, torch (init).
        act_ss, sample_ss = np.random.SeedSequence(cfg.seed).spawn(2)
        self._act_rng = np.random.default_rng(act_ss)
        self._sample_rng = np.random.default_rng(sample_ss)
        self._torch_gen = torch.Generator().manual_seed(cfg.seed)

        self.online = self._build()
        self.target = self._build()
        self.target.load_state_dict(self.online.state_dict())  # theta* = theta
        for p in self.target.parameters():
            p.requires_grad_(False)

        self._lr = float(cfg.lr0)
        if cfg.optimizer == "sgd":
            self.optimizer: torch.optim.Optimizer = torch.optim.SGD(
                self.online.parameters(), lr=self._lr
            )
        else:
            self.optimizer = torch.optim.Adam(self.online.parameters(), lr=self._lr)
        self._loss_fn = (
            nn.MSELoss() if cfg.loss == "mse" else nn.SmoothL1Loss(beta=1.0)
        )
        self._explorer = EpsilonGreedy(epsilon_for_episode(cfg, 0), mode=cfg.exploration)
        self.replay = ReplayBuffer(cfg.replay_capacity, self.obs_dim, self.n_branches)
        self._pending: list[tuple] = []  # the open n-step window, oldest first
        self.grad_steps = 0
        self.episodes = 0

    def _build(self) -> nn.Module:
        cfg = self.config
        if cfg.head == "branching":
            net: nn.Module = BranchingQNetwork(
                self.obs_dim, self.nvec, cfg.hidden, cfg.num_hidden_layers,
                dueling=cfg.dueling, generator=self._torch_gen,
            )
        else:
            net = JointQNetwork(
                self.obs_dim, self.nvec, cfg.hidden, cfg.num_hidden_layers,
                max_joint_actions=cfg.max_joint_actions, generator=self._torch_gen,
                dueling=cfg.dueling,
            )
        return net.to(self.device)

    def _tensor(self, obs, name: str = "obs") -> torch.Tensor:
        return torch.from_numpy(self._as_obs(obs, name)).to(self.device)

    # --- Policy protocol -------------------------------------------------------------

    @property
    def learning_rate(self) -> float:
        return self._lr

    @property
    def epsilon(self) -> float:
        return self._explorer.epsilon

    def _as_obs(self, obs, name: str = "obs") -> np.ndarray:
        arr = np.asarray(obs, dtype=np.float32)
        if arr.ndim != 2 or arr.shape[1] != self.obs_dim:
            raise ValueError(f"{name} must have shape (B, {self.obs_dim}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite")
        return arr

    def q_values(self, obs) -> torch.Tensor:
        """Online Q-values: (B, nb, max_n) for the branching head, (B, prod(nvec)) joint."""
        x = self._tensor(obs)
        with torch.no_grad():
            return self.online(x)

    def greedy(self, obs) -> np.ndarray:
        """argmax_a Q(s, a) as branch indices (B, nb) int64 (first maximum on ties)."""
        q = self.q_values(obs)
        idx = q.argmax(dim=-1).cpu().numpy().astype(np.int64)
        if self.config.head == "joint":
            return joint_to_branches(idx, self.nvec)
        return idx

    def act(self, obs, explore: bool = True) -> np.ndarray:
        """Actions (B, nb) int64 for observations (B, D); eq. (27) when ``explore``."""
        greedy = self.greedy(obs)
        if not explore:
            return greedy
        if self.config.random_warmup and len(self.replay) < self.config.learning_starts:
            return self._act_rng.integers(0, self.nvec, size=greedy.shape).astype(np.int64)
        return self._explorer.select(greedy, self.nvec, self._act_rng)

    def observe(self, obs, actions, rewards, next_obs, dones) -> None:
        """Store B transitions. ``dones``: terminated flags only (not truncation)."""
        obs = self._as_obs(obs)
        next_obs = self._as_obs(next_obs, "next_obs")
        actions = check_actions(actions, self.nvec, obs.shape[0])
        rewards = np.asarray(rewards, dtype=np.float64)
        if not np.all(np.isfinite(rewards)):
            raise ValueError("rewards must be finite")
        step = (obs, actions.astype(np.int64), rewards * self.config.reward_scale, next_obs,
                np.asarray(dones, dtype=bool))
        if self.config.n_step == 1:
            self.replay.add_batch(*step)
            return
        self._pending.append(step)
        if len(self._pending) == self.config.n_step:
            self._emit_oldest()

    def _emit_oldest(self) -> None:
        """Store the n-step transition that starts at the oldest open step.

        Per row: R = sum_{i<h} gamma^i r_i, with h the window length, or the first
        terminal step + 1; s' is the state after step h - 1; done if it was terminal."""
        window = self._pending
        obs, actions = window[0][0], window[0][1]
        b = obs.shape[0]
        ret = np.zeros(b)
        horizon = np.zeros(b, dtype=np.int16)
        done = np.zeros(b, dtype=bool)
        next_obs = window[0][3].copy()
        alive = np.ones(b, dtype=bool)
        for i, (_, _, r, s_next, d) in enumerate(window):
            ret += np.where(alive, self.config.gamma ** i * r, 0.0)
            horizon += alive
            next_obs[alive] = s_next[alive]
            done |= alive & d
            alive &= ~d
        self.replay.add_batch(obs, actions, ret, next_obs, done, horizon)
        self._pending.pop(0)

    def flush_pending(self) -> None:
        """Store the shorter windows left at an episode's end (called by on_episode_end);
        they bootstrap from the episode's last state, as truncation is not terminal."""
        while self._pending:
            self._emit_oldest()

    def td_target(self, rewards, next_obs, dones, horizons=None) -> torch.Tensor:
        """TD targets (n,) from the target network for a batch of (r, s', done[, h])."""
        x = self._tensor(next_obs, "next_obs")
        with torch.no_grad():
            nq = self.target(x)
            online = self.online(x) if self.config.double_q else None
        fn = branching_td_target if self.config.head == "branching" else joint_td_target
        return fn(np.asarray(rewards, dtype=np.float32), np.asarray(dones, dtype=bool),
                  nq, self.config.gamma, horizons=horizons, next_online_q=online)

    def loss_on_batch(self, batch: dict) -> torch.Tensor:
        """Loss of eq. (26) on a batch dict (obs, actions, rewards, next_obs, dones[,
        horizons])."""
        y = self.td_target(batch["rewards"], batch["next_obs"], batch["dones"],
                           batch.get("horizons"))
        q = self.online(self._tensor(batch["obs"]))
        a = np.asarray(batch["actions"], dtype=np.int64)
        if self.config.head == "branching":
            q_sa = q.gather(2, torch.from_numpy(a).to(self.device)[:, :, None]).squeeze(2)
            target = y[:, None].expand_as(q_sa)
        else:
            j = torch.from_numpy(branches_to_joint(a, self.nvec)).to(self.device)
            q_sa = q.gather(1, j[:, None]).squeeze(1)
            target = y
        # "mse": 1/2 mean (y - Q)^2 so that an SGD step is Algorithm 1's update exactly;
        # mean over batch and branches = mean over branches of per-branch losses.
        scale = 0.5 if self.config.loss == "mse" else 1.0
        return scale * self._loss_fn(q_sa, target)

    def update(self) -> float | None:
        """One gradient step on a uniform minibatch; None before ``learning_starts``."""
        cfg = self.config
        if len(self.replay) < cfg.learning_starts:
            return None
        batch = self.replay.sample(cfg.batch_size, self._sample_rng)
        loss = self.loss_on_batch(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip_norm is not None:
            nn.utils.clip_grad_norm_(self.online.parameters(), cfg.grad_clip_norm)
        self.optimizer.step()
        self.grad_steps += 1
        if self.grad_steps % cfg.target_update_every == 0:
            self.sync_target()
        return float(loss.detach())

    def sync_target(self) -> None:
        """theta* <- theta (Algorithm 1, order corrected)."""
        self.target.load_state_dict(self.online.state_dict())

    def on_episode_end(self, n_e: int) -> None:
        """Set the learning rate for training episode ``n_e`` (eq. (28), or lr0 if fixed)
        and its exploration ratio; close the episode's open n-step windows."""
        self.flush_pending()
        self._lr = learning_rate_for_episode(self.config, n_e)
        self._explorer.epsilon = epsilon_for_episode(self.config, n_e)
        self.episodes = int(n_e)
        for group in self.optimizer.param_groups:
            group["lr"] = self._lr

    # --- checkpoints -----------------------------------------------------------------

    def state_dict(self) -> dict:
        """Everything needed for a bit-identical resume; tensors and Python values only
        (loads with ``torch.load(weights_only=True)``), tensors on the CPU."""
        return to_cpu(copy.deepcopy(
            {
                "kind": "dqn",
                "config": self.config.model_dump(),
                "obs_dim": self.obs_dim,
                "nvec": self.nvec.tolist(),
                "online": self.online.state_dict(),
                "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "replay": self.replay.state_dict(),
                "pending": [
                    {k: torch.from_numpy(np.asarray(v).copy()) for k, v in
                     zip(("obs", "actions", "rewards", "next_obs", "dones"), step)}
                    for step in self._pending
                ],
                "act_rng": self._act_rng.bit_generator.state,
                "sample_rng": self._sample_rng.bit_generator.state,
                "torch_rng": self._torch_gen.get_state(),
                "grad_steps": self.grad_steps,
                "episodes": self.episodes,
                "lr": self._lr,
            }
        ), copy=False)

    @classmethod
    def from_state_dict(cls, state: dict) -> "DQNAgent":
        """Build an agent from a checkpoint (config, obs_dim, nvec taken from it)."""
        agent = cls(int(state["obs_dim"]), list(state["nvec"]), DQNConfig(**state["config"]))
        agent.load_state_dict(state)
        return agent

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict()``; the agent must have the same obs_dim, nvec and
        network/optimiser layout. Other config fields are taken from the checkpoint."""
        if state.get("kind") != "dqn":
            raise ValueError(f"state kind must be 'dqn', got {state.get('kind')!r}")
        if int(state["obs_dim"]) != self.obs_dim or list(state["nvec"]) != self.nvec.tolist():
            raise ValueError(
                f"checkpoint is for obs_dim={state['obs_dim']}, nvec={list(state['nvec'])}; "
                f"agent has obs_dim={self.obs_dim}, nvec={self.nvec.tolist()}"
            )
        state = copy.deepcopy(state)
        loaded = DQNConfig(**state["config"])
        for key in _STRUCTURAL:
            if getattr(loaded, key) != getattr(self.config, key):
                raise ValueError(
                    f"checkpoint config has {key}={getattr(loaded, key)!r}, agent was built "
                    f"with {getattr(self.config, key)!r}; use DQNAgent.from_state_dict"
                )
        self.config = loaded
        self._explorer = EpsilonGreedy(epsilon_for_episode(self.config, int(state["episodes"])),
                                       mode=self.config.exploration)
        self._loss_fn = nn.MSELoss() if self.config.loss == "mse" else nn.SmoothL1Loss(beta=1.0)
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.replay = ReplayBuffer(self.config.replay_capacity, self.obs_dim, self.n_branches)
        self.replay.load_state_dict(state["replay"])
        self._pending = [
            tuple(step[k].numpy() for k in ("obs", "actions", "rewards", "next_obs", "dones"))
            for step in state.get("pending", [])
        ]
        self._act_rng.bit_generator.state = state["act_rng"]
        self._sample_rng.bit_generator.state = state["sample_rng"]
        self._torch_gen.set_state(state["torch_rng"])
        self.grad_steps = int(state["grad_steps"])
        self.episodes = int(state["episodes"])
        self._lr = float(state["lr"])
        for group in self.optimizer.param_groups:
            group["lr"] = self._lr
