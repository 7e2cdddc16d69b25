"""Thin shells around the pure world: a batched core, a Gymnasium Env and VectorEnv.

``BatchedSim`` owns the state and the RNG of B worlds and steps them in one
numpy pass; the trainer and the simulator node use it directly (explicit
resets, no autoreset), so in-process and networked runs share one code path.
``UavRisEnv`` is the one-row case, ``UavRisVectorEnv`` the Gymnasium vector
API with same-step autoreset (all rows end together: episodes have a fixed
length and are never terminated early).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from uavris_common.config import ScenarioConfig, load_scenario

from .physics.rng import BatchRng
from .world import WorldParams, WorldState, prepare_step, reset_world, step_world
from .world.shadow import shadow_reset, shadow_step


def _squeeze_info(info: dict[str, Any], row: int = 0) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in info.items():
        if type(value) is np.ndarray:  # the common case first (per-step hot path)
            out[key] = value[row] if value.ndim else value
        elif isinstance(value, dict):
            out[key] = _squeeze_info(value, row)
        elif isinstance(value, np.ndarray) and value.ndim >= 1:
            out[key] = value[row]
        else:
            out[key] = value
    return out


class _Ahead(NamedTuple):
    """Work drawn ahead by :meth:`BatchedSim.prepare`."""

    kind: str  # "step" or "reset": the call it is for
    after: WorldState  # the state it was drawn from (it is for that state only)
    counters: np.ndarray  # the RNG counters before it (to rewind or to checkpoint)
    work: Any  # a world.StepPrep, or the (state, outcome) of reset_world


class BatchedSim:
    """B worlds stepped together. ``reset(seeds)`` then ``step(actions)``."""

    def __init__(self, scenario: ScenarioConfig | str, num_envs: int = 1, **overrides):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.scenario = load_scenario(scenario, overrides or None)
        self.params = WorldParams.from_scenario(self.scenario)
        self.num_envs = int(num_envs)
        self.rng: BatchRng | None = None
        self.state: WorldState | None = None
        self.episode = -1
        self._ahead: _Ahead | None = None  # see prepare()

    # -- spaces ---------------------------------------------------------
    @property
    def observation_dim(self) -> int:
        return self.params.observations.dim

    @property
    def action_nvec(self) -> tuple[int, ...]:
        return self.params.actions.nvec

    def single_observation_space(self) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(self.observation_dim,), dtype=np.float32)

    def single_action_space(self) -> spaces.MultiDiscrete:
        return spaces.MultiDiscrete(np.asarray(self.action_nvec, dtype=np.int64))

    # -- dynamics -------------------------------------------------------
    def reset(self, seeds=None, observed=None):
        """Start a new episode in every row. ``seeds``: int (row i gets seed+i), a
        sequence of B ints, or None to continue each row's stream. ``observed``: (UAV
        (B, 2), users (B, K, 2) with NaN rows, or None) where a live system says they
        are (``world.shadow``), instead of the drawn start."""
        if seeds is not None:
            if np.isscalar(seeds):
                seeds = int(seeds) + np.arange(self.num_envs)
            seeds = np.asarray(seeds, dtype=np.int64)
            if seeds.shape != (self.num_envs,):
                raise ValueError(f"seeds must have {self.num_envs} entries, got {seeds.shape}")
            self._ahead = None  # the new streams replace whatever was drawn ahead
            self.rng = BatchRng.from_seeds(seeds)
        elif self.rng is None:
            entropy = np.random.SeedSequence().generate_state(self.num_envs, dtype=np.uint32)
            self.rng = BatchRng.from_seeds(entropy.astype(np.int64))
        if observed is not None:
            self._drop_ahead()
            self.state, out = shadow_reset(self.params, self.rng, *observed)
            self.episode += 1
            return out.observation, out.info
        ahead = self._ahead_for("reset")
        self._ahead = None
        self.state, out = ahead if ahead is not None else reset_world(self.params, self.rng)
        self.episode += 1
        return out.observation, out.info

    def step(self, actions, observed=None):
        """One slot of every row; ``observed`` as for :meth:`reset` (a shadow slot:
        the UAV and users where they were seen at the slot's end)."""
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if observed is not None:
            self._drop_ahead()
            self.state, out = shadow_step(self.state, actions, self.params, self.rng,
                                          *observed)
            terminated = np.zeros(self.num_envs, dtype=bool)
            return out.observation, out.reward, terminated, out.truncated, out.info
        prep = self._ahead_for("step")
        # a bad action raises before anything changes (the prep stays for the retry)
        self.state, out = step_world(self.state, actions, self.params, self.rng, prep)
        self._ahead = None
        terminated = np.zeros(self.num_envs, dtype=bool)
        return out.observation, out.reward, terminated, out.truncated, out.info

    @property
    def episode_over(self) -> bool:
        """True when the current episode has reached its length (every row ends then)."""
        return self.state is not None and bool(
            self.state.slot[0] >= self.scenario.episode.length_slots)

    def prepare(self) -> None:
        """Do now the part of the next call that no action changes: the random numbers
        (and their polar form), the users' move and the RIS->user links of the next
        ``step``, or the whole next ``reset(None)`` once the episode is over. The next
        call then gives exactly the numbers it would have given without this (the
        streams are counter based).
        A networked simulator calls this while the agent picks the action; the
        in-process loop does not need to."""
        if self.state is None or self._ahead is not None:
            return
        counters = self.rng.counters.copy()
        if self.episode_over:
            self._ahead = _Ahead("reset", self.state, counters,
                                 reset_world(self.params, self.rng))
        else:
            self._ahead = _Ahead("step", self.state, counters,
                                 prepare_step(self.state, self.params, self.rng))

    def _ahead_for(self, kind: str):
        """The prepared work if it is for this call on this state; else undo its draws."""
        ahead = self._ahead
        if ahead is None:
            return None
        if ahead.kind == kind and ahead.after is self.state:
            return ahead.work
        self._drop_ahead()
        return None

    def _drop_ahead(self) -> None:
        """Forget the prepared work and rewind the streams to before it."""
        if self._ahead is not None:
            self.rng.counters[...] = self._ahead.counters
            self._ahead = None

    # -- checkpointing --------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "episode": self.episode,
            "rng": None if self.rng is None else self._rng_state(),
            "world": None if self.state is None else self.state.as_dict(),
        }

    def _rng_state(self) -> dict:
        state = self.rng.state()
        if self._ahead is not None:  # as if nothing had been drawn ahead
            state["counters"] = self._ahead.counters.copy()
        return state

    def load_state_dict(self, d: dict) -> None:
        self._ahead = None
        self.episode = int(d["episode"])
        self.rng = None if d["rng"] is None else BatchRng.from_state(d["rng"])
        world = d["world"]
        if world is not None:
            world = dict(world)
            # fields newer than the saved state: neutral values (checkpoints are taken at
            # episode boundaries, where the next reset replaces them all)
            b = len(world["slot"])
            world.setdefault("shadow_normal", np.zeros((b, 0)))
            world.setdefault("uav_velocity_mps", np.zeros((b, 2)))
            world.setdefault("last_rate_bps", np.zeros(np.shape(world["power_w"])))
            world.setdefault("last_strong_index",
                             np.zeros(np.shape(world["clusters"])[:2], dtype=np.int64))
        self.state = None if world is None else WorldState(**world)


class UavRisEnv(gym.Env):
    """One UAV-RIS world as a Gymnasium Env (the batched core with one row)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: ScenarioConfig | str = "paper-default", **overrides):
        self.sim = BatchedSim(scenario, 1, **overrides)
        self.observation_space = self.sim.single_observation_space()
        self.action_space = self.sim.single_action_space()
        self._action_shape = (self.sim.params.actions.num_branches,)

    @property
    def scenario(self) -> ScenarioConfig:
        return self.sim.scenario

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None and self.sim.rng is None:
            seed = int(self.np_random.integers(0, 2**62))
        obs, info = self.sim.reset(None if seed is None else [seed])
        return obs[0], _squeeze_info(info)

    def step(self, action):
        a = action if type(action) is np.ndarray else np.asarray(action)
        if a.shape != self._action_shape:
            raise ValueError(f"action must have shape {self._action_shape}, got {a.shape}")
        obs, reward, terminated, truncated, info = self.sim.step(a[None, :])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), _squeeze_info(info)


class UavRisVectorEnv(VectorEnv):
    """B worlds in one numpy pass, Gymnasium vector API, same-step autoreset.

    When the episodes end (all rows at once), the returned observations are
    the first of the next episode; the last ones are in ``info['final_obs']``
    and the last infos in ``info['final_info']``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, scenario: ScenarioConfig | str = "paper-default", num_envs: int = 1, **overrides):
        self.sim = BatchedSim(scenario, num_envs, **overrides)
        self.num_envs = self.sim.num_envs
        self.single_observation_space = self.sim.single_observation_space()
        self.single_action_space = self.sim.single_action_space()
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        obs, info = self.sim.reset(seed)
        return obs, info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.sim.step(actions)
        done = terminated | truncated
        if done.any():
            final_obs, final_info = obs, info
            obs, info = self.sim.reset(None)
            info = dict(info)
            info["final_obs"] = final_obs
            info["_final_obs"] = done
            info["final_info"] = final_info
        return obs, reward, terminated, truncated, info


def make_env(scenario: ScenarioConfig | str = "paper-default", **overrides) -> UavRisEnv:
    return UavRisEnv(scenario, **overrides)


def make_vector_env(
    scenario: ScenarioConfig | str = "paper-default", num_envs: int = 1, **overrides
) -> UavRisVectorEnv:
    return UavRisVectorEnv(scenario, num_envs, **overrides)
