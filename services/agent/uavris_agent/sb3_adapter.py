"""Stable-Baselines3 on the batched simulator: the external reference a user would pick.

``BatchedSimVecEnv`` is an SB3 ``VecEnv`` over one ``BatchedSim`` (B rows in one numpy
pass). All rows end together at the time limit; the next episode then starts at once
(SB3's autoreset contract: ``terminal_observation`` in the infos, truncation flagged as
``TimeLimit.truncated`` so SB3 bootstraps through it). The first reset seeds row i with
``seed + i``, later resets continue each row's stream, as ``SimRun`` does, so
``train_ppo`` sees the same episodes as ``uavris train`` with the same seed.

``SB3Policy`` wraps a trained model in the ``Policy`` protocol for evaluation.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from uavris_common.config import ScenarioConfig, load_scenario
from uavris_sim import BatchedSim

from .baselines import _Stateless
from .networks import joint_to_branches

__all__ = ["BatchedSimVecEnv", "SB3Policy", "PPO_DEFAULTS", "train_ppo"]

try:  # SB3 is a dev extra; importing this module without it names what is missing
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("uavris_agent.sb3_adapter needs stable-baselines3 "
                      "(pip install -e '.[dev]')") from exc


class BatchedSimVecEnv(VecEnv):
    """SB3 VecEnv over a BatchedSim of ``num_envs`` rows.

    Args:
        scenario: ScenarioConfig or packaged name (``overrides`` applied).
        num_envs: B.
        seed: row i's first episode uses seed + i.
        discrete: expose one Discrete joint action (for SB3 DQN; small action sets
            only) instead of the simulator's MultiDiscrete.
    """

    def __init__(self, scenario: ScenarioConfig | str, num_envs: int = 16, seed: int = 0,
                 discrete: bool = False, overrides: dict[str, Any] | None = None):
        self.sim = BatchedSim(load_scenario(scenario, overrides or None), int(num_envs))
        self.nvec = np.asarray(self.sim.action_nvec, dtype=np.int64)
        self.discrete = bool(discrete)
        obs_space = self.sim.single_observation_space()
        act_space = (gym.spaces.Discrete(int(np.prod(self.nvec))) if self.discrete
                     else self.sim.single_action_space())
        super().__init__(int(num_envs), obs_space, act_space)
        self._seed = int(seed)
        self._seeded = False
        self._actions = None
        self.last_info: dict[str, Any] = {}
        # one metrics row per round (learner.METRIC_COLUMNS): a learning curve for PPO too
        self.rounds: list[dict[str, float]] = []
        self.rounds_before = 0  # rounds of earlier sittings (a resumed run numbers on)
        self.env_steps = 0
        self._clear_sums()

    def _clear_sums(self) -> None:
        b = self.num_envs
        self._ret, self._energy = np.zeros(b), np.zeros(b)
        self._power = self._rate = 0.0
        self._sat = self._sat_n = self._slots = 0
        self._t0 = time.perf_counter()

    def _accumulate(self, reward, info) -> None:
        self._ret += reward
        self._energy += np.asarray(info["energy_j"], dtype=np.float64)
        self._power += float(np.mean(info["propulsion_power_w"]))
        self._rate += float(np.mean(info["sum_rate_bps"]))
        sat = np.asarray(info["satisfied"], dtype=bool)
        self._sat += int(sat.sum())
        self._sat_n += int(sat.size)
        self._slots += 1
        self.env_steps += self.num_envs

    def _finish_round(self) -> None:
        n = max(self._slots, 1)
        self.rounds.append({
            "episode": self.rounds_before + len(self.rounds),
            "reward": float(self._ret.mean()), "energy_j": float(self._energy.mean()),
            "mean_power_w": self._power / n,
            "satisfied_fraction": self._sat / self._sat_n if self._sat_n else float("nan"),
            "sum_rate_mbps": self._rate / n / 1e6, "loss": float("nan"),
            "lr": float("nan"), "epsilon": float("nan"), "env_steps": int(self.env_steps),
            "wall_s": time.perf_counter() - self._t0})
        self._clear_sums()

    def reset(self):
        obs, info = self.sim.reset(self._seed if not self._seeded else None)
        self._seeded = True
        self.last_info = info
        return obs

    def step_async(self, actions):
        a = np.asarray(actions, dtype=np.int64)
        self._actions = joint_to_branches(a.reshape(-1), self.nvec) if self.discrete else a

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.sim.step(self._actions)
        self.last_info = info
        self._accumulate(reward, info)
        done = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        if done.all():
            self._finish_round()
            for i in range(self.num_envs):
                infos[i] = {"terminal_observation": obs[i],
                            "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
            obs, self.last_info = self.sim.reset(None)
        return obs, reward.astype(np.float32), done, infos

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name, None)] * self.num_envs

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [None] * self.num_envs

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs

    def seed(self, seed=None):
        return [None] * self.num_envs


class SB3Policy(_Stateless):
    """A trained SB3 model as a ``Policy`` (deterministic actions; nothing to learn)."""

    def __init__(self, model, nvec):
        self.model = model
        self.nvec = np.asarray(nvec, dtype=np.int64)

    def act(self, obs, explore: bool = False) -> np.ndarray:
        a, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=not explore)
        a = np.asarray(a, dtype=np.int64)
        if a.ndim == 1:  # a Discrete joint action
            a = joint_to_branches(a, self.nvec)
        return a


# PPO as SB3's defaults, with the rollout sized to the batched simulator: 64 slots x B
# rows per rollout, gamma 0.95 as ddqn-tuned (a 60-slot horizon), [128, 128] networks.
PPO_DEFAULTS: dict[str, Any] = {
    "n_steps": 64,
    "batch_size": 256,
    "n_epochs": 10,
    "gamma": 0.95,
    "gae_lambda": 0.95,
    "learning_rate": 3e-4,
    "ent_coef": 0.01,
    "net_arch": [128, 128],
}


def train_ppo(scenario: ScenarioConfig | str, episodes: int, seed: int, out_dir: str | Path,
              num_envs: int = 16, overrides: dict[str, Any] | None = None,
              options: dict[str, Any] | None = None, resume: bool = False):
    """Train SB3 PPO (MultiDiscrete) for ``episodes`` rounds of ``num_envs`` episodes;
    saves ``out_dir/ppo.zip`` (and continues from it with ``resume``). Returns the model.
    """
    import torch
    from stable_baselines3 import PPO

    from .run_files import METRICS_NAME, append_metrics, write_metrics

    opts = {**PPO_DEFAULTS, **(options or {})}
    net = opts.pop("net_arch")
    env = BatchedSimVecEnv(scenario, num_envs, seed, overrides=overrides)
    length = env.sim.scenario.episode.length_slots
    total = int(episodes) * length * int(num_envs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "ppo.zip"
    metrics = out / METRICS_NAME
    if resume and path.is_file():
        model = PPO.load(path, env=env, device="cpu")
        remaining = max(0, total - int(model.num_timesteps))
        if remaining == 0:  # nothing to learn: leave the run's files as they are
            return model
        env.rounds_before = int(model.num_timesteps) // (length * int(num_envs))
        env.env_steps = int(model.num_timesteps)
        # the env restarts its streams from the seed: resumed runs are not bit-identical
        model.learn(remaining, reset_num_timesteps=False)
    else:
        model = PPO("MlpPolicy", env, device="cpu", seed=int(seed), verbose=0,
                    policy_kwargs={"net_arch": {"pi": net, "vf": net},
                                   "activation_fn": torch.nn.ReLU}, **opts)
        write_metrics(metrics, [])
        model.learn(total)
    model.save(path)
    if not metrics.is_file():  # a run made before PPO wrote its curve
        write_metrics(metrics, [])
    for row in env.rounds:  # the rounds of this sitting (with exploration, as DQN's)
        append_metrics(metrics, row)
    return model
