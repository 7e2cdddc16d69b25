"""The agent side of a run, free of transport: records in, actions out.

``AgentRun.on_record`` answers every ``StepRecord``-like object (episode, step,
observations, rewards, terminated, truncated, info) the simulator side emits. The
in-process trainer passes ``uavris_sim.runner.StepRecord`` objects; the Zenoh agent
node passes decoded State messages with the same fields. Nothing here imports the
simulator.

Algorithm 1 of the seed paper, in lockstep form: at step k the agent sees s_k and the
reward r_k of the action a_{k-1} it sent for s_{k-1}; it stores (s_{k-1}, a_{k-1}, r_k,
s_k, terminated_k), runs ``updates_per_step`` gradient steps and picks a_k for s_k. The
episode's last record (every row truncated or terminated) is stored and learned from
but not answered; ``policy.on_episode_end(n_e)`` then sets the learning rate of eq.
(28) for the next episode. Truncation (the time limit) is never stored as terminal.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from uavris_common.algorithms import algo_scenario_overrides

from .algorithms import ALGORITHMS, TUNED_OPTIONS, agent_config
from .baselines import RandomPolicy, StaticPolicy
from .dqn import DQNAgent
from .greedy import GreedyPolicy, WeakestUserPolicy
from .qlearning import QLearningAgent

__all__ = ["ALGOS", "METRIC_COLUMNS", "make_policy", "AgentRun", "algo_needs_aligned_ris",
           "algo_scenario_overrides", "TUNED_OPTIONS"]

ALGOS = tuple(ALGORITHMS)  # the registry's names (== uavris_common.algorithms.ALGORITHMS)

# One row per episode; the units are in the names (reward is unitless).
METRIC_COLUMNS = (
    "episode",
    "reward",
    "energy_j",
    "mean_power_w",
    "satisfied_fraction",
    "sum_rate_mbps",
    "loss",
    "lr",
    "epsilon",
    "env_steps",
    "wall_s",
)

_FORMAT = "uavris-agentrun"


def algo_needs_aligned_ris(algo: str) -> bool:
    """The references only move the UAV and powers: the RIS must be 'aligned'."""
    return algo_scenario_overrides(algo).get("ris.mode") == "aligned"


def make_policy(algo: str, spec: dict[str, Any], options: dict[str, Any] | None, seed: int,
                device: str = "cpu"):
    """A controller for ``spec`` (a SimRun / EnvSpec dict).

    ``algo`` names an entry of ``algorithms.ALGORITHMS``: 'ddqn' (DQNAgent, eq. (28)
    decaying rate), 'dqn' (fixed rate ``options['lr']``, e.g. 0.1, 0.01 or 0.005 as in
    Fig. 3), 'ddqn-tuned' (DQNAgent with ``TUNED_OPTIONS`` under the user's options),
    'qlearning' (tabular, eq. (22)), 'random', 'static' (the no-op: hover, keep phases and
    powers), 'greedy' (GreedyPolicy) and 'weakest' (WeakestUserPolicy; both with
    ``ris.mode = aligned``, see algo_scenario_overrides). ``options``: fields of the
    algorithm's config model (``lr`` = ``lr0``), validated by ``algorithms.agent_config``;
    the baselines take none. ``device`` ('auto' | 'cpu' | 'cuda[:N]'): where a torch
    learner keeps its networks (the DQN agents and PPO; the others ignore it).
    """
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    config = agent_config(algo, options, int(seed))  # ValueError naming the option
    kind = ALGORITHMS[algo].policy
    obs_dim = int(spec["observation_dim"])
    nvec = [int(n) for n in spec["action_nvec"]]
    if kind == "dqn":
        return DQNAgent(obs_dim, nvec, config, device=device)
    if kind == "ppo":
        from .ppo import PPOAgent

        return PPOAgent(obs_dim, nvec, config, device=device)
    if kind == "qlearning":
        return QLearningAgent(obs_dim, nvec, config)
    if kind == "random":
        return RandomPolicy(nvec, seed=int(seed))
    if kind == "static":
        return StaticPolicy(np.asarray(spec["noop_action"], dtype=np.int64), nvec)
    cls = GreedyPolicy if kind == "greedy" else WeakestUserPolicy
    return cls(list(spec["action_branch_names"]), list(spec["noop_action"]), nvec)


def _nan_if_none(x) -> float:
    return float("nan") if x is None else float(x)


class AgentRun:
    """Answers the records of a run and keeps one metrics row per finished episode.

    Args:
        spec: the SimRun / EnvSpec dict (num_envs, observation_dim, action_nvec, ...).
        algo, options, seed: as for ``make_policy``.
        learn: store transitions, update, advance the lr schedule (False for evaluation).
        explore: eq. (27) exploration (False: greedy actions).
        device: where a torch learner runs ('auto' | 'cpu' | 'cuda[:N]'); not part of the
            options, so a run trained on a GPU evaluates on a CPU.
        metrics_kept: hold only the newest this many rows (None: every row). A node
            streams each row to metrics.csv, so a 50,000-episode run need not keep
            50,000 rows in memory and in every checkpoint.

    ``on_record(record)`` returns (B, nb) int64 actions, or None for an episode's last
    record; ``metrics`` is the list of finished rows (``METRIC_COLUMNS``; the newest
    ``metrics_kept``), ``metrics_count`` how many rows the run has finished in all,
    ``last_metrics`` the latest one.
    """

    def __init__(
        self,
        spec: dict[str, Any],
        algo: str,
        options: dict[str, Any] | None = None,
        seed: int = 0,
        learn: bool = True,
        explore: bool = True,
        device: str = "cpu",
        metrics_kept: int | None = None,
    ):
        if metrics_kept is not None and (isinstance(metrics_kept, bool)
                                         or int(metrics_kept) != metrics_kept
                                         or metrics_kept < 1):
            raise ValueError(f"metrics_kept must be an integer >= 1 or None, got "
                             f"{metrics_kept!r}")
        self.metrics_kept = None if metrics_kept is None else int(metrics_kept)
        self.spec = dict(spec)
        self.algo = algo  # checked by make_policy
        self.options = dict(options or {})
        self.seed = int(seed)
        self.learn = bool(learn)
        self.explore = bool(explore)
        self.policy = make_policy(algo, self.spec, self.options, self.seed, device)
        self.device = str(getattr(self.policy, "device", "cpu"))
        cfg = getattr(self.policy, "config", None)
        self.updates_per_step = int(getattr(cfg, "updates_per_step", 1))
        # gradient steps per transition, independent of B (None: updates_per_step per
        # record); counted from env_steps, so a resumed run does the same updates
        self.updates_per_env_step = getattr(cfg, "updates_per_env_step", None)
        self._needs_info = bool(getattr(self.policy, "needs_info", False))
        self.num_envs = int(self.spec["num_envs"])
        self.num_branches = len(self.spec["action_nvec"])
        self.episodes_done = 0  # n_e of eq. (28): finished training episodes
        self.env_steps = 0  # transitions seen, over all rows
        self.metrics: list[dict[str, float]] = []
        self.metrics_count = 0  # rows finished, including those no longer held
        self._reset_episode()

    # -- the lockstep answer ------------------------------------------------------
    def _reset_episode(self) -> None:
        self._episode: int | None = None
        self._prev_obs: np.ndarray | None = None
        self._prev_actions: np.ndarray | None = None
        self._next_step = 0
        self._reward_sum = np.zeros(self.num_envs)
        self._energy_sum = np.zeros(self.num_envs)
        self._power_sum = 0.0
        self._sat_count = 0
        self._sat_total = 0
        self._rate_sum = 0.0
        self._slots = 0
        self._losses: list[float] = []
        self._t0 = time.perf_counter()
        self._lr = None
        self._eps = None

    @property
    def last_metrics(self) -> dict[str, float] | None:
        return self.metrics[-1] if self.metrics else None

    @property
    def in_episode(self) -> bool:
        return self._episode is not None

    def _act(self, obs: np.ndarray, info: dict | None) -> np.ndarray:
        if self._needs_info:
            a = self.policy.act(obs, explore=self.explore, info=info)
        else:
            a = self.policy.act(obs, explore=self.explore)
        return np.asarray(a, dtype=np.int64)

    def on_record(self, record) -> np.ndarray | None:
        """Actions (B, nb) int64 for a record, or None for an episode's last record."""
        obs = np.asarray(record.observations, dtype=np.float32)
        if obs.shape != (self.num_envs, int(self.spec["observation_dim"])):
            raise ValueError(
                f"record.observations must have shape ({self.num_envs}, "
                f"{self.spec['observation_dim']}), got {obs.shape}"
            )
        step, episode = int(record.step), int(record.episode)
        terminated = np.asarray(record.terminated, dtype=bool)
        truncated = np.asarray(record.truncated, dtype=bool)
        info = record.info or {}
        if step == 0:
            self._reset_episode()
            self._episode = episode
            self._next_step = 1
            # the rate and exploration in force during this episode
            self._lr = self.policy.learning_rate if self.learn else None
            eps = self.policy.epsilon
            self._eps = eps if (self.explore or eps is None) else 0.0
            actions = self._act(obs, info)
            self._prev_obs, self._prev_actions = obs, actions
            return actions

        if episode != self._episode or step != self._next_step:
            raise ValueError(
                f"record (episode {episode}, step {step}) out of order: expected episode "
                f"{self._episode}, step {self._next_step}"
            )
        rewards = np.asarray(record.rewards, dtype=np.float64)
        if self.learn:
            # the reward at step k belongs to the action sent at step k-1
            self.policy.observe(self._prev_obs, self._prev_actions, rewards, obs, terminated)
            for _ in range(self._updates_now()):
                loss = self.policy.update()
                if loss is not None:
                    self._losses.append(float(loss))
        self._accumulate(rewards, info)
        self.env_steps += self.num_envs
        self._next_step = step + 1

        ended = terminated | truncated
        if ended.all():
            self._finish_episode()
            return None
        if ended.any():
            raise ValueError("rows ended at different steps; lockstep runs need equal ends")
        actions = self._act(obs, info)
        self._prev_obs, self._prev_actions = obs, actions
        return actions

    def _updates_now(self) -> int:
        """Gradient steps after this record's B transitions."""
        if self.updates_per_env_step is None:
            return self.updates_per_step
        r = self.updates_per_env_step
        before, after = self.env_steps, self.env_steps + self.num_envs
        return int(math.floor(r * after + 1e-9) - math.floor(r * before + 1e-9))

    def _accumulate(self, rewards: np.ndarray, info: dict) -> None:
        self._reward_sum += rewards
        self._slots += 1
        if "energy_j" in info:
            self._energy_sum += np.asarray(info["energy_j"], dtype=np.float64)
        if "propulsion_power_w" in info:
            self._power_sum += float(np.mean(info["propulsion_power_w"]))
        if "satisfied" in info:
            sat = np.asarray(info["satisfied"], dtype=bool)
            self._sat_count += int(sat.sum())
            self._sat_total += int(sat.size)
        if "sum_rate_bps" in info:
            self._rate_sum += float(np.mean(info["sum_rate_bps"]))

    def _finish_episode(self) -> None:
        n = max(self._slots, 1)
        row = {
            "episode": int(self._episode),
            "reward": float(np.mean(self._reward_sum)),
            "energy_j": float(np.mean(self._energy_sum)),
            "mean_power_w": self._power_sum / n,
            "satisfied_fraction": (
                self._sat_count / self._sat_total if self._sat_total else float("nan")
            ),
            "sum_rate_mbps": self._rate_sum / n / 1e6,
            "loss": float(np.mean(self._losses)) if self._losses else float("nan"),
            "lr": _nan_if_none(self._lr),
            "epsilon": _nan_if_none(self._eps),
            "env_steps": int(self.env_steps),
            "wall_s": time.perf_counter() - self._t0,
        }
        self.metrics.append(row)
        self.metrics_count += 1
        if self.metrics_kept is not None and len(self.metrics) > 2 * self.metrics_kept:
            del self.metrics[:-self.metrics_kept]  # amortised: trimmed in blocks
        if self.learn:
            self.episodes_done += 1
            self.policy.on_episode_end(self.episodes_done)
        self._reset_episode()

    # -- checkpoints ----------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Snapshot between episodes: policy state, counters and the metrics rows."""
        if self.in_episode:
            raise RuntimeError(
                f"AgentRun.state_dict() is only defined between episodes "
                f"(episode {self._episode} is at step {self._next_step - 1})"
            )
        return {
            "format": _FORMAT,
            "algo": self.algo,
            "options": dict(self.options),
            "seed": self.seed,
            "spec": dict(self.spec),
            "policy": self.policy.state_dict(),
            "episodes_done": self.episodes_done,
            "env_steps": self.env_steps,
            "metrics": [dict(r) for r in self._held()],
            "metrics_count": self.metrics_count,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("format") != _FORMAT:
            raise ValueError(f"state format must be {_FORMAT!r}, got {state.get('format')!r}")
        if state["algo"] != self.algo:
            raise ValueError(f"state is for algo {state['algo']!r}, this run is {self.algo!r}")
        for key in ("observation_dim", "action_nvec", "num_envs"):
            if list(np.atleast_1d(state["spec"][key])) != list(np.atleast_1d(self.spec[key])):
                raise ValueError(
                    f"state has {key}={state['spec'][key]!r}, this run has {self.spec[key]!r}"
                )
        self.policy.load_state_dict(state["policy"])
        self.episodes_done = int(state["episodes_done"])
        self.env_steps = int(state["env_steps"])
        self.metrics = [dict(r) for r in state["metrics"]]
        # checkpoints before metrics_count held every row
        self.metrics_count = int(state.get("metrics_count", len(self.metrics)))
        self.metrics = self._held()
        self._reset_episode()

    def _held(self) -> list[dict[str, float]]:
        if self.metrics_kept is None:
            return self.metrics
        return self.metrics[-self.metrics_kept:]


def metrics_summary(rows: list[dict[str, float]], last: int = 10) -> dict[str, float]:
    """Means of reward, energy and satisfaction over the last ``last`` rows."""
    tail = rows[-last:] if rows else []

    def mean(key):
        vals = [r[key] for r in tail if not math.isnan(r[key])]
        return float(np.mean(vals)) if vals else float("nan")

    return {
        "episodes": len(rows),
        "reward": mean("reward"),
        "energy_j": mean("energy_j"),
        "satisfied_fraction": mean("satisfied_fraction"),
        "sum_rate_mbps": mean("sum_rate_mbps"),
    }
