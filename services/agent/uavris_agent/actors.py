"""The policies the comparison protocol plays (``episodes.Actor``), each in one
environment's own action space.

* ``ConstantActor``: one fixed action vector per block of rows, never looking at
  anything (state-blind by construction).
* ``PolicyActor``: any ``Policy`` (a learner's checkpoint, SB3's PPO, the heuristics),
  greedy; ``fixed`` pins some branches to given values (the heuristics are given the
  best constant power split, so they differ from the best constant only in how they
  move).
* ``PlannerActor``: the protocol's upper reference, a receding-horizon planner that
  reads the simulator. What it knows is said in its docstring; it is not a bound.
* ``load_learner``: a committed run directory (``checkpoint.pt`` or SB3's ``ppo.zip``
  with its ``config.json``) as (environment, actor).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
from uavris_common.config import ScenarioConfig

__all__ = [
    "PPO_CONFIG_KIND",
    "ConstantActor",
    "PlannerActor",
    "PolicyActor",
    "load_learner",
    "spec_of",
]

PPO_CONFIG_KIND = "sb3-ppo"  # config.json "algo" of an SB3 run directory


def spec_of(scenario: ScenarioConfig, num_envs: int) -> dict[str, Any]:
    """The spec dict ``make_policy`` sizes a policy from (as ``SimRun.spec``)."""
    from uavris_sim.world import WorldParams

    params = WorldParams.from_scenario(scenario)
    lay = params.actions
    return {"scenario_name": scenario.name, "scenario_hash": scenario.stable_hash(),
            "num_envs": int(num_envs), "observation_dim": int(params.observations.dim),
            "action_nvec": [int(n) for n in lay.nvec], "action_branch_names": list(lay.names),
            "noop_action": [int(a) for a in lay.noop],
            "episode_length": int(scenario.episode.length_slots)}


class ConstantActor:
    """Block c of ``num_envs`` rows always plays ``actions[c]``."""

    def __init__(self, actions, num_envs: int):
        self.actions = np.atleast_2d(np.asarray(actions, dtype=np.int64))
        self.num_envs = int(num_envs)

    def __call__(self, obs, info, sim, t) -> np.ndarray:
        return np.repeat(self.actions, self.num_envs, axis=0)


class PolicyActor:
    """A ``Policy`` played greedily; ``fixed``: {branch index: value} set after it acts."""

    def __init__(self, policy, fixed: dict[int, int] | None = None):
        self.policy = policy
        self.needs_info = bool(getattr(policy, "needs_info", False))
        self.fixed = dict(fixed or {})

    def __call__(self, obs, info, sim, t) -> np.ndarray:
        if self.needs_info:
            a = self.policy.act(obs, explore=False, info=info)
        else:
            a = self.policy.act(obs, explore=False)
        a = np.array(a, dtype=np.int64)
        for branch, value in self.fixed.items():
            a[:, branch] = value
        return a


def _sample_rng(rng, rows: np.ndarray, sample: np.ndarray, salt: int):
    """Streams for planning draws: unrelated to the simulator's own (the planner does
    not know the real draws), one per (row, sample), the same for every candidate."""
    from uavris_sim.physics.rng import BatchRng, seed_to_key

    keys = rng.keys[rows] ^ seed_to_key(salt * 1_000_003 + sample)
    return BatchRng(keys, rng.counters[rows].copy())


class PlannerActor:
    """Receding-horizon planning in the environment's own action space.

    What it knows: the simulator's whole current state (every position, the shadowing
    state, last slot's decoding order) and the true models (mobility, channels, NOMA,
    energy, reward). What it does not know: the random draws to come (fading,
    shadowing innovations, the users' turns); it plans on ``samples`` independent draws
    of them, as a model-based controller with perfect state information could. So it
    is causal and in the same action space as the learner, but it is not a bound: a
    longer horizon, more samples or move sequences could do better.

    Each slot: for every value of the move branch, the mean return over the next
    ``horizon`` slots (the episode's end caps it) of holding that move while the other
    branches keep ``base``; the best move is taken. Where the power is an absolute
    split (``split_*`` branches, which set the powers outright and do not change the
    next state), the split with the best expected reward of this slot is then chosen
    among all combinations.
    """

    def __init__(self, base, branch_names, nvec, horizon: int = 8, samples: int = 4,
                 seed: int = 0):
        if horizon < 1 or samples < 1:
            raise ValueError(f"horizon and samples must be >= 1, got {horizon}, {samples}")
        self.base = np.asarray(base, dtype=np.int64)
        self.nvec = np.asarray(nvec, dtype=np.int64)
        self.horizon = int(horizon)
        self.samples = int(samples)
        self.seed = int(seed)
        self.split_branches = [i for i, n in enumerate(branch_names) if n.startswith("split_")]
        self.split_grid = (np.array(list(itertools.product(
            *[range(int(self.nvec[i])) for i in self.split_branches])), dtype=np.int64)
            if self.split_branches else np.zeros((0, 0), dtype=np.int64))
        self._calls = 0

    def __call__(self, obs, info, sim, t) -> np.ndarray:
        from uavris_sim.world import step_world

        state, params = sim.state, sim.params
        b = state.batch_size
        self._calls += 1
        salt = self.seed * 7919 + self._calls
        length = int(params.scenario.episode.length_slots)
        horizon = max(1, min(self.horizon, length - t))
        m, s = int(self.nvec[0]), self.samples
        # (row, move, sample) copies of the worlds
        rows = np.repeat(np.arange(b), m * s)
        sample = np.tile(np.arange(s), b * m)
        acts = np.tile(self.base, (rows.size, 1))
        acts[:, 0] = np.tile(np.repeat(np.arange(m), s), b)
        world, rng = state.take(rows), _sample_rng(sim.rng, rows, sample, salt)
        value = np.zeros(rows.size)
        for _ in range(horizon):
            world, out = step_world(world, acts, params, rng)
            value += out.reward
        move = np.argmax(value.reshape(b, m, s).mean(axis=2), axis=1)  # first max: ties fixed
        actions = np.tile(self.base, (b, 1))
        actions[:, 0] = move
        if self.split_branches:
            g = self.split_grid.shape[0]
            rows = np.repeat(np.arange(b), g * s)
            sample = np.tile(np.arange(s), b * g)
            acts = np.tile(self.base, (rows.size, 1))
            acts[:, 0] = move[rows]
            acts[:, self.split_branches] = np.tile(np.repeat(self.split_grid, s, axis=0), (b, 1))
            _, out = step_world(state.take(rows), acts, params,
                                _sample_rng(sim.rng, rows, sample, salt))
            best = np.argmax(out.reward.reshape(b, g, s).mean(axis=2), axis=1)
            actions[:, self.split_branches] = self.split_grid[best]
        return actions


def load_learner(run_dir: str | Path, num_envs: int):
    """(environment ScenarioConfig, PolicyActor, algo) of a run directory: a uavris
    training checkpoint, or SB3's ``ppo.zip`` next to a ``config.json`` that names its
    scenario (``compare`` writes it; ``uavris eval`` reads both)."""
    from uavris_common.config import scenario_from_dict

    from .run_files import (CHECKPOINT_NAME, CONFIG_NAME, CheckpointError, checkpoint_scenario,
                            load_checkpoint)

    from .run_files import sb3_run_dir

    d = Path(run_dir)
    if sb3_run_dir(d) is not None:
        d = sb3_run_dir(d)
        cfg_path = d / CONFIG_NAME
        if not cfg_path.is_file():
            raise CheckpointError(f"{str(d)!r} holds ppo.zip but no {CONFIG_NAME} naming its "
                                  f"scenario")
        cfg = json.loads(cfg_path.read_text())
        sc = scenario_from_dict(cfg["scenario"])
        if sc.stable_hash() != cfg.get("scenario_hash"):
            raise CheckpointError(f"{cfg_path}: scenario_hash {cfg.get('scenario_hash')} is not "
                                  f"what this code gives its scenario ({sc.stable_hash()})")
        from stable_baselines3 import PPO

        from .sb3_adapter import SB3Policy

        model = PPO.load(d / "ppo.zip", device="cpu")
        return sc, PolicyActor(SB3Policy(model, spec_of(sc, num_envs)["action_nvec"])), "ppo"
    if not (d / CHECKPOINT_NAME).is_file() and not d.is_file():
        raise CheckpointError(f"{str(d)!r} holds neither {CHECKPOINT_NAME} nor ppo.zip")
    from .learner import make_policy

    ckpt = load_checkpoint(d)
    sc = checkpoint_scenario(ckpt)
    policy = make_policy(ckpt["algo"], spec_of(sc, num_envs), ckpt["options"], int(ckpt["seed"]))
    policy.load_state_dict(ckpt["agent"]["policy"])
    return sc, PolicyActor(policy), ckpt["algo"]
