"""Batched PPO over B worlds: the rollout lives in preallocated torch tensors.

PPO with the clipped surrogate (Schulman, Wolski, Dhariwal, Radford, Klimov 2017,
"Proximal Policy Optimization Algorithms", eq. (7)) and GAE(lambda) (Schulman, Moritz,
Levine, Jordan, Abbeel, ICLR 2016, eq. (16)), with the details that matter in
practice (Huang et al., "The 37 implementation details of PPO", ICLR blog track 2022;
Andrychowicz et al., "What matters in on-policy RL", ICLR 2021): separate actor and
critic MLPs with tanh, orthogonal initial weights (gain sqrt 2; 0.01 for the policy
head, 1 for the value head), advantages whitened per minibatch, one global
gradient-norm clip, Adam.

The action is MultiDiscrete: the actor gives one categorical per branch, and the
log-probability of an action is the sum over branches (independent branches, as SB3
and CleanRL treat MultiDiscrete). Logits are laid out (B, nb, max_n) with the slots
past a branch's size at -inf, so every branch is one tensor operation.

``PPOAgent`` answers the policy protocol ``AgentRun`` drives (act / observe / update /
on_episode_end / state_dict), so the same learner runs in-process (``uavris train``)
and as the twin's agent node. Per record it does tensor work on the whole batch and no
per-row Python:

* ``act(obs, explore)`` samples each branch (Gumbel-max on the generator), or takes
  its mode, and keeps the log-probability and value of what it chose;
* ``observe(...)`` writes slot t of the rollout tensors (T, B, ...);
* ``update()`` runs the epochs once the rollout holds ``rollout_steps`` slots, else
  returns None;
* ``on_episode_end(n_e)`` closes the rollout at an episode's end: the time limit is not
  terminal, so the last slot's bootstrap gamma V(s_T) goes into its reward and the
  advantage recursion does not run across the boundary.

A checkpoint holds the partly filled rollout too, so a resumed run continues exactly.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .configs import MAX_ROLLOUT_SAMPLES, PPOConfig
from .devices import resolve_device, to_cpu
from .schedules import (check_actions, learning_rate_for_episode, validate_nvec,
                        validate_obs_dim)

__all__ = ["PPOConfig", "PPOAgent", "ActorCritic", "gae"]

_STRUCTURAL = ("hidden", "num_hidden_layers", "activation")


def gae(rewards: torch.Tensor, values: torch.Tensor, next_value: torch.Tensor,
        continues: torch.Tensor, gamma: float, lam: float
        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates and the value targets of a rollout.

    Args (all float, T slots by B worlds):
        rewards: (T, B) r_t; values: (T, B) V(s_t) when acting; next_value: (B,)
        V(s_T), the state after the last slot; continues: (T, B) 1 where slot t + 1
        continues slot t's episode (0 after a terminal state or at a cut).
    Returns: advantages A_t = sum_l (gamma lambda)^l delta_{t+l} with delta_t = r_t +
    gamma c_t V(s_{t+1}) - V(s_t), and returns A_t + V(s_t); both (T, B).
    """
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(next_value)
    for t in range(steps - 1, -1, -1):  # T iterations of batch-wide tensor work
        following = next_value if t == steps - 1 else values[t + 1]
        delta = rewards[t] + gamma * continues[t] * following - values[t]
        running = delta + gamma * lam * continues[t] * running
        advantages[t] = running
    return advantages, advantages + values


def _mlp(obs_dim: int, hidden: int, layers: int, out: int, activation: str) -> nn.Sequential:
    mods: list[nn.Module] = []
    width = obs_dim
    act = nn.Tanh if activation == "tanh" else nn.ReLU
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), act()]
        width = hidden
    mods.append(nn.Linear(width, out))
    return nn.Sequential(*mods)


def _orthogonal(net: nn.Sequential, last_gain: float, generator: torch.Generator) -> None:
    linears = [m for m in net if isinstance(m, nn.Linear)]
    for i, m in enumerate(linears):
        gain = last_gain if i == len(linears) - 1 else math.sqrt(2.0)
        nn.init.orthogonal_(m.weight, gain=gain, generator=generator)
        nn.init.zeros_(m.bias)


class ActorCritic(nn.Module):
    """Actor: obs -> sum(nvec) logits, laid out (batch, nb, max_n) with -inf padding;
    critic: obs -> V(s). Separate trunks (the usual choice for PPO on vector states)."""

    def __init__(self, obs_dim: int, nvec, hidden: int, num_hidden_layers: int,
                 generator: torch.Generator, activation: str = "tanh"):
        super().__init__()
        nv = validate_nvec(nvec)
        with torch.random.fork_rng(devices=[]):  # weights come from `generator` only
            layers = (int(obs_dim), int(hidden), int(num_hidden_layers))
            self.actor = _mlp(*layers, int(nv.sum()), activation)
            self.critic = _mlp(*layers, 1, activation)
        _orthogonal(self.actor, 0.01, generator)
        _orthogonal(self.critic, 1.0, generator)
        max_n = int(nv.max())
        offsets = np.concatenate([[0], np.cumsum(nv)[:-1]])
        cols = np.arange(max_n)
        mask = cols[None, :] < nv[:, None]
        index = np.where(mask, offsets[:, None] + cols[None, :], 0)
        self.register_buffer("_index", torch.as_tensor(index, dtype=torch.long),
                             persistent=False)
        self.register_buffer("_mask", torch.as_tensor(mask), persistent=False)

    def log_probs(self, obs: torch.Tensor) -> torch.Tensor:
        """Per-branch log-probabilities (batch, nb, max_n); padding at -inf."""
        logits = self.actor(obs)[:, self._index].masked_fill(~self._mask, float("-inf"))
        return torch.log_softmax(logits, dim=-1)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)

    def evaluate(self, obs: torch.Tensor, actions: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """log pi(a | s) (batch,), the policy's entropy (batch,) and V(s) (batch,)."""
        logp = self.log_probs(obs)
        chosen = logp.gather(2, actions[:, :, None]).squeeze(2).sum(dim=1)
        p = logp.exp()
        entropy = -(p * logp.masked_fill(~self._mask, 0.0)).sum(dim=(1, 2))
        return chosen, entropy, self.value(obs)


class PPOAgent:
    """PPO over a MultiDiscrete action for B parallel worlds (implements ``Policy``).

    Args:
        obs_dim: observation length D; nvec: branch sizes (nb,);
        config: PPOConfig; device: 'auto' | 'cpu' | 'cuda[:N]' (``resolve_device``).
    The networks' initial weights are drawn on the CPU from ``config.seed``, so they are
    the same on every device; sampling uses a generator on the device.
    """

    needs_info = False

    def __init__(self, obs_dim: int, nvec, config: PPOConfig | None = None,
                 device: str | torch.device | None = "cpu"):
        self.config = config if config is not None else PPOConfig()
        self.obs_dim = validate_obs_dim(obs_dim)
        self.nvec = validate_nvec(nvec)
        self.n_branches = int(self.nvec.size)
        self.device = resolve_device(device)
        cfg = self.config
        init_gen = torch.Generator().manual_seed(cfg.seed)
        self.net = ActorCritic(self.obs_dim, self.nvec, cfg.hidden, cfg.num_hidden_layers,
                               init_gen, cfg.activation).to(self.device)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(cfg.seed + 1)
        self._lr = float(cfg.lr0)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self._lr, eps=1e-5)
        self._nvec_t = torch.as_tensor(self.nvec, device=self.device)
        self._rollout: dict[str, torch.Tensor] | None = None  # allocated at the first observe
        self._t = 0
        self._acted: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self._last_next_obs: torch.Tensor | None = None
        self.grad_steps = 0
        self.rollouts = 0
        self.episodes = 0
        self.last_stats: dict[str, float] = {}

    # --- Policy protocol -------------------------------------------------------------

    @property
    def learning_rate(self) -> float:
        return self._lr

    @property
    def epsilon(self) -> None:
        return None  # exploration is the policy's own sampling

    def _as_obs(self, obs, name: str = "obs") -> torch.Tensor:
        # contiguous: torch's kernels round differently on strided input, and a run must
        # give the same numbers whether its observations arrive as views (in-process) or
        # decoded (over Zenoh)
        arr = np.ascontiguousarray(obs, dtype=np.float32)
        if arr.ndim != 2 or arr.shape[1] != self.obs_dim:
            raise ValueError(f"{name} must have shape (B, {self.obs_dim}), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite")
        return torch.from_numpy(arr).to(self.device)

    def act(self, obs, explore: bool = True) -> np.ndarray:
        """Actions (B, nb) int64: sampled from the policy (``explore``) or its mode."""
        x = self._as_obs(obs)
        with torch.no_grad():
            logp = self.net.log_probs(x)
            if explore:
                u = torch.rand(logp.shape, generator=self._gen, device=self.device)
                gumbel = -torch.log(-torch.log(u.clamp_min(1e-20)))
                actions = (logp + gumbel).argmax(dim=-1)
            else:
                actions = logp.argmax(dim=-1)
            chosen = logp.gather(2, actions[:, :, None]).squeeze(2).sum(dim=1)
            value = self.net.value(x)
        self._acted = (x, actions, chosen, value)
        return actions.cpu().numpy().astype(np.int64, copy=False)

    def _allocate(self, b: int) -> None:
        t, cfg = self.config.rollout_steps, self.config
        if t * b > MAX_ROLLOUT_SAMPLES:
            raise ValueError(f"rollout_steps x num_envs = {t} x {b} = {t * b} samples is above "
                             f"{MAX_ROLLOUT_SAMPLES}; lower rollout_steps")
        if b * t < cfg.minibatches:
            raise ValueError(f"a rollout of {t} x {b} samples cannot make "
                             f"{cfg.minibatches} minibatches; lower minibatches")
        z = {"device": self.device}
        self._rollout = {
            "obs": torch.zeros((t, b, self.obs_dim), dtype=torch.float32, **z),
            "actions": torch.zeros((t, b, self.n_branches), dtype=torch.long, **z),
            "logp": torch.zeros((t, b), **z),
            "values": torch.zeros((t, b), **z),
            "rewards": torch.zeros((t, b), **z),
            "continues": torch.zeros((t, b), **z),
        }

    def observe(self, obs, actions, rewards, next_obs, dones) -> None:
        """Write one slot of B transitions. ``dones``: terminated flags only."""
        x = self._as_obs(obs)
        nx = self._as_obs(next_obs, "next_obs")
        b = x.shape[0]
        a = check_actions(actions, self.nvec, b)
        r = np.asarray(rewards, dtype=np.float32)
        if r.shape != (b,) or not np.isfinite(r).all():
            raise ValueError(f"rewards must be {b} finite numbers")
        if self._rollout is None or self._rollout["obs"].shape[1] != b:
            if self._t:
                raise ValueError(f"batch size changed from {self._rollout['obs'].shape[1]} to "
                                 f"{b} in the middle of a rollout")
            self._allocate(b)
        if self._t >= self.config.rollout_steps:
            raise RuntimeError("the rollout is full: call update() before observe()")
        at = torch.from_numpy(a.astype(np.int64, copy=False)).to(self.device)
        acted = self._acted
        if acted is not None and acted[0].shape == x.shape and torch.equal(acted[1], at):
            logp, value = acted[2], acted[3]
        else:  # not the action act() just chose (a caller's own): score it now
            with torch.no_grad():
                logp, _, value = self.net.evaluate(x, at)
        self._acted = None
        buf, t = self._rollout, self._t
        buf["obs"][t] = x
        buf["actions"][t] = at
        buf["logp"][t] = logp
        buf["values"][t] = value
        buf["rewards"][t] = torch.from_numpy(r).to(self.device) * self.config.reward_scale
        buf["continues"][t] = torch.from_numpy(~np.asarray(dones, dtype=bool)).to(self.device)
        self._last_next_obs = nx
        self._t += 1

    def on_episode_end(self, n_e: int) -> None:
        """The episode ended at the time limit (or terminally): cut the rollout there.

        gamma (1 - done) V(s_T) goes into the last slot's reward (truncation is not
        terminal) and that slot does not continue into the next episode's first."""
        if self._t and self._last_next_obs is not None:
            buf, t = self._rollout, self._t - 1
            with torch.no_grad():
                boot = self.net.value(self._last_next_obs)
            buf["rewards"][t] += self.config.gamma * buf["continues"][t] * boot
            buf["continues"][t] = 0.0
        self.episodes = int(n_e)
        self._lr = learning_rate_for_episode(self.config, n_e)
        for group in self.optimizer.param_groups:
            group["lr"] = self._lr

    def update(self) -> float | None:
        """The PPO epochs on a full rollout (mean loss), else None."""
        cfg = self.config
        if self._t < cfg.rollout_steps:
            return None
        buf = self._rollout
        with torch.no_grad():
            next_value = self.net.value(self._last_next_obs)
            adv, ret = gae(buf["rewards"], buf["values"], next_value, buf["continues"],
                           cfg.gamma, cfg.gae_lambda)
        n = adv.numel()
        obs = buf["obs"].reshape(n, self.obs_dim)
        actions = buf["actions"].reshape(n, self.n_branches)
        old_logp, old_v = buf["logp"].reshape(n), buf["values"].reshape(n)
        adv, ret = adv.reshape(n), ret.reshape(n)
        losses, kls, clips, entropies = [], [], [], []
        for _ in range(cfg.epochs):
            perm = torch.randperm(n, generator=self._gen, device=self.device)
            for idx in torch.tensor_split(perm, cfg.minibatches):
                logp, entropy, v = self.net.evaluate(obs[idx], actions[idx])
                log_ratio = logp - old_logp[idx]
                ratio = log_ratio.exp()
                a = adv[idx]
                if cfg.normalize_advantages and a.numel() > 1:
                    a = (a - a.mean()) / (a.std() + 1e-8)
                pg = torch.max(-a * ratio,
                               -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
                if cfg.clip_value:
                    v_clip = old_v[idx] + (v - old_v[idx]).clamp(-cfg.clip_coef, cfg.clip_coef)
                    v_loss = 0.5 * torch.max((v - ret[idx]) ** 2, (v_clip - ret[idx]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((v - ret[idx]) ** 2).mean()
                ent = entropy.mean()
                loss = pg - cfg.entropy_coef * ent + cfg.value_coef * v_loss
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm is not None:
                    nn.utils.clip_grad_norm_(self.net.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                self.grad_steps += 1
                with torch.no_grad():
                    kls.append(((ratio - 1) - log_ratio).mean())
                    clips.append(((ratio - 1).abs() > cfg.clip_coef).float().mean())
                losses.append(loss.detach())
                entropies.append(ent.detach())
            if cfg.target_kl is not None and float(kls[-1]) > cfg.target_kl:
                break
        with torch.no_grad():
            var = ret.var()
            explained = 1.0 - (ret - old_v).var() / var if var > 0 else torch.tensor(float("nan"))
        self.last_stats = {
            "approx_kl": float(torch.stack(kls).mean()),
            "clip_fraction": float(torch.stack(clips).mean()),
            "entropy": float(torch.stack(entropies).mean()),
            "explained_variance": float(explained),
        }
        self._t = 0
        self.rollouts += 1
        return float(torch.stack(losses).mean())

    # --- checkpoints -----------------------------------------------------------------

    def state_dict(self) -> dict:
        """Everything a bit-identical resume needs, as CPU tensors and Python values
        (loads with ``torch.load(weights_only=True)``); the filled part of the rollout
        included."""
        rollout = ({k: v[: self._t] for k, v in self._rollout.items()}
                   if self._rollout is not None and self._t else {})
        return to_cpu({
            "kind": "ppo",
            "config": self.config.model_dump(),
            "obs_dim": self.obs_dim,
            "nvec": self.nvec.tolist(),
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self._gen.get_state(),
            "generator_device": self.device.type,
            "rollout": rollout,
            "rollout_width": (int(self._rollout["obs"].shape[1])
                              if self._rollout is not None else 0),
            "last_next_obs": self._last_next_obs if self._t else None,
            "grad_steps": self.grad_steps,
            "rollouts": self.rollouts,
            "episodes": self.episodes,
            "lr": self._lr,
        })

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict()`` onto this agent's device."""
        if state.get("kind") != "ppo":
            raise ValueError(f"state kind must be 'ppo', got {state.get('kind')!r}")
        if int(state["obs_dim"]) != self.obs_dim or list(state["nvec"]) != self.nvec.tolist():
            raise ValueError(
                f"checkpoint is for obs_dim={state['obs_dim']}, nvec={list(state['nvec'])}; "
                f"agent has obs_dim={self.obs_dim}, nvec={self.nvec.tolist()}")
        loaded = PPOConfig(**state["config"])
        for key in _STRUCTURAL:
            if getattr(loaded, key) != getattr(self.config, key):
                raise ValueError(f"checkpoint config has {key}={getattr(loaded, key)!r}, agent "
                                 f"was built with {getattr(self.config, key)!r}")
        self.config = loaded
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])  # moves the moments to the device
        if state.get("generator_device", "cpu") == self.device.type:
            self._gen.set_state(state["generator"])
        else:  # another device's generator state has another layout: a stated new stream
            self._gen.manual_seed(self.config.seed + 1 + int(state["rollouts"]))
        self._rollout, self._t = None, 0
        rollout = state.get("rollout") or {}
        if rollout:
            self._allocate(int(state["rollout_width"]))
            self._t = int(rollout["obs"].shape[0])
            for k, v in rollout.items():
                self._rollout[k][: self._t] = v.to(self.device)
        nx = state.get("last_next_obs")
        self._last_next_obs = nx.to(self.device) if nx is not None else None
        self._acted = None
        self.grad_steps = int(state["grad_steps"])
        self.rollouts = int(state["rollouts"])
        self.episodes = int(state["episodes"])
        self._lr = float(state["lr"])
        for group in self.optimizer.param_groups:
            group["lr"] = self._lr
