"""The simulator side of a training or evaluation run, free of transport and agents.

A run is a sequence of episodes of ``BatchedSim`` in lockstep: every record the
simulator emits (``StepRecord``) is answered with one action batch, except the last
record of an episode, which is answered by ``next_episode()``. The in-process trainer
calls these methods directly; the Zenoh simulator node sends the same records as
messages. Nothing here knows about the agent, so both paths share this code.

Seeding: the first reset of a run (episode ``start_episode``, normally 0) seeds row
``i`` with ``seed + i``; every later episode continues each row's counter-based stream
(``BatchedSim.reset(None)``). So episode ``n`` of a run depends on the seed and on the
actions of episodes ``< n`` only, and a run resumed from ``state_dict()`` at an episode
boundary replays exactly what the uninterrupted run would have done.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from uavris_common.config import ScenarioConfig

from .env import BatchedSim

__all__ = ["StepRecord", "SimRun", "EpisodeSink", "INFO_KEYS"]

# The info entries a record carries (the rest of the world's info is diagnostics).
INFO_KEYS = (
    "rates_bps",  # (B, K) float64, bit/s
    "satisfied",  # (B, K) bool, rate >= R_min (eq. 21b)
    "rate_min_bps",  # (B,) float64, bit/s
    "uav_position_m",  # (B, 3) float64, m
    "user_positions_m",  # (B, K, 2) float64, m
    "energy_j",  # (B,) float64, propulsion energy of the slot, J (eq. 5)
    "propulsion_power_w",  # (B,) float64, W
    "tx_power_w",  # (B,) float64, radiated power over all beams, W
    "sum_rate_bps",  # (B,) float64, bit/s
)
NOMA_INFO_KEYS = ("decoding_order",)  # (B, L) int64, SIC (strong) user of each cluster

_FORMAT = "uavris-simrun"


@dataclass
class StepRecord:
    """What the simulator emits after a reset (``step == 0``) or after a step.

    ``observations`` (B, D) float32 in [0, 1]; ``rewards`` (B,) float64, the reward of
    the action taken at ``step - 1`` (zeros at step 0); ``terminated`` / ``truncated``
    (B,) bool; ``info``: the arrays listed in ``INFO_KEYS`` (and ``decoding_order`` for
    NOMA), batch first.
    """

    episode: int
    step: int
    observations: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_envs(self) -> int:
        return int(self.observations.shape[0])

    @property
    def episode_over(self) -> bool:
        """True when every row has ended (the run answers with ``next_episode()``)."""
        return bool(np.all(self.terminated | self.truncated))


class EpisodeSink(Protocol):
    """Optional observer of a run (an MCAP episode logger, for instance).

    ``on_step(record, actions)`` is called for every record the run emits, with the
    (B, nb) int64 actions that produced it (None for the reset record, step 0).
    ``on_episode_end(episode)`` follows the last record of an episode.
    Either method may be absent.
    """

    def on_step(self, record: StepRecord, actions: np.ndarray | None) -> None: ...

    def on_episode_end(self, episode: int) -> None: ...


def _compact_info(info: dict[str, Any], noma: bool) -> dict[str, np.ndarray]:
    keys = INFO_KEYS + (NOMA_INFO_KEYS if noma else ())
    return {k: np.array(info[k], copy=True) for k in keys if k in info}


class SimRun:
    """Episodes ``start_episode, ..., episodes - 1`` of ``num_envs`` worlds in lockstep.

    Args:
        scenario: a ScenarioConfig, a packaged scenario name or a scenario file.
        num_envs: batch size B (>= 1).
        seed: integer >= 0; row i of the first reset gets ``seed + i``.
        episodes: index one past the last episode to play (the total of the run,
            counted from episode 0, so a resumed run keeps the same value).
        start_episode: index of the first episode this object plays (0 for a fresh run;
            ``load_state_dict`` sets it from a checkpoint).
        episode_sink: optional ``EpisodeSink``.
        positions: a shadow run's source of where the UAV and the users are (a live
            twin): called before each reset and step, it returns (UAV (B, 2), users
            (B, K, 2) with NaN rows for users not seen, or None), and the slot is
            ``world.shadow``'s; None: the simulator's own mobility.

    Protocol: ``start()`` -> record; ``advance(actions)`` -> record, until
    ``record.episode_over``; then ``next_episode()`` -> the next step-0 record, or
    None when the run is done.
    """

    def __init__(
        self,
        scenario: ScenarioConfig | str,
        num_envs: int,
        seed: int,
        episodes: int,
        start_episode: int = 0,
        episode_sink: EpisodeSink | None = None,
        positions: Callable[[], tuple[np.ndarray, np.ndarray | None]] | None = None,
    ):
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        if int(episodes) != episodes or episodes < 1:
            raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
        if int(start_episode) != start_episode or not 0 <= start_episode < episodes:
            raise ValueError(
                f"start_episode must be an integer in [0, episodes - 1 = {episodes - 1}], "
                f"got {start_episode!r}"
            )
        self.sim = BatchedSim(scenario, int(num_envs))
        self.scenario = self.sim.scenario
        self.seed = int(seed)
        self.episodes = int(episodes)
        self.episode = int(start_episode)
        self.step = 0
        self.episode_sink = episode_sink
        self.positions = positions
        self._started = False  # a reset of the current episode has happened
        self._episode_over = False
        self._noma = self.sim.params.is_noma

    # -- description ------------------------------------------------------------
    @property
    def num_envs(self) -> int:
        return self.sim.num_envs

    @property
    def done(self) -> bool:
        """True once the last episode has ended."""
        return self._episode_over and self.episode + 1 >= self.episodes

    def spec(self) -> dict[str, Any]:
        """Everything an agent needs to size itself (matches ``messages.EnvSpec``)."""
        lay = self.sim.params.actions
        return {
            "scenario_name": self.scenario.name,
            "scenario_hash": self.scenario.stable_hash(),
            "num_envs": self.num_envs,
            "observation_dim": int(self.sim.observation_dim),
            "observation_low": 0.0,
            "observation_high": 1.0,
            "action_nvec": [int(n) for n in lay.nvec],
            "action_branch_names": list(lay.names),
            "noop_action": [int(a) for a in lay.noop],
            "episode_length": int(self.scenario.episode.length_slots),
            "reward_variant": self.scenario.reward.variant,
            "seed": self.seed,
        }

    # -- lockstep protocol ------------------------------------------------------
    def start(self) -> StepRecord:
        """Reset for the first episode of this object and return its step-0 record.

        Seeds the streams with ``seed`` unless ``load_state_dict`` restored them; after
        a restore at an episode boundary, use ``next_episode()`` instead.
        """
        if self._started:
            raise RuntimeError("start() was already called; use next_episode()")
        if self.sim.rng is not None:
            raise RuntimeError("state was loaded at an episode boundary; call next_episode()")
        obs, info = self.sim.reset(self.seed, observed=self._observed())
        return self._begin(obs, info)

    def advance(self, actions) -> StepRecord:
        """Step every row with ``actions`` (B, nb) int; the record of the next slot."""
        if not self._started:
            raise RuntimeError("call start() before advance()")
        if self._episode_over:
            raise RuntimeError(
                f"episode {self.episode} is over (step {self.step}); call next_episode()"
            )
        a = self.sim.params.actions.validate(actions, self.num_envs)
        obs, reward, terminated, truncated, info = self.sim.step(a, observed=self._observed())
        self.step += 1
        rec = StepRecord(
            self.episode,
            self.step,
            obs,
            np.asarray(reward, dtype=np.float64),
            np.asarray(terminated, dtype=bool),
            np.asarray(truncated, dtype=bool),
            _compact_info(info, self._noma),
        )
        if np.any(terminated | truncated) and not rec.episode_over:
            # BatchedSim ends all rows together (fixed-length episodes, no early end).
            raise RuntimeError("rows ended at different steps; lockstep runs need equal ends")
        self._emit(rec, a)
        if rec.episode_over:
            self._episode_over = True
            self._end_episode()
        return rec

    def next_episode(self) -> StepRecord | None:
        """Step-0 record of the next episode (streams continue), or None when done."""
        if not self._episode_over:
            raise RuntimeError(f"episode {self.episode} is still running (step {self.step})")
        if self.episode + 1 >= self.episodes:
            return None
        self.episode += 1
        obs, info = self.sim.reset(None, observed=self._observed())
        return self._begin(obs, info)

    def prepare(self) -> None:
        """Draw ahead what the next ``advance`` or ``next_episode`` needs whatever the
        actions are (``BatchedSim.prepare``): call it while the agent picks them. The
        records are the same with or without it."""
        if self._started and not self.done and self.positions is None:
            self.sim.prepare()  # (a shadow slot draws at its own time)

    def _observed(self):
        return None if self.positions is None else self.positions()

    def _begin(self, obs, info) -> StepRecord:
        self._started = True
        self._episode_over = False
        self.step = 0
        b = self.num_envs
        rec = StepRecord(
            self.episode,
            0,
            obs,
            np.zeros(b, dtype=np.float64),
            np.zeros(b, dtype=bool),
            np.zeros(b, dtype=bool),
            _compact_info(info, self._noma),
        )
        self._emit(rec, None)
        return rec

    def _emit(self, rec: StepRecord, actions) -> None:
        hook = getattr(self.episode_sink, "on_step", None)
        if hook is not None:
            hook(rec, actions)

    def _end_episode(self) -> None:
        hook = getattr(self.episode_sink, "on_episode_end", None)
        if hook is not None:
            hook(self.episode)

    # -- checkpoints ------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Snapshot at an episode boundary (after the last record of an episode):
        BatchedSim state (RNG counters, world) and the run counters. numpy arrays and
        Python values only."""
        if not self._episode_over:
            raise RuntimeError(
                "SimRun.state_dict() is only defined at an episode boundary "
                f"(episode {self.episode} is at step {self.step})"
            )
        return {
            "format": _FORMAT,
            "scenario_hash": self.scenario.stable_hash(),
            "num_envs": self.num_envs,
            "seed": self.seed,
            "episode": self.episode,
            "step": self.step,
            "sim": self.sim.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict()``; the next call is ``next_episode()``."""
        if state.get("format") != _FORMAT:
            raise ValueError(f"state format must be {_FORMAT!r}, got {state.get('format')!r}")
        for key, mine in (
            ("scenario_hash", self.scenario.stable_hash()),
            ("num_envs", self.num_envs),
            ("seed", self.seed),
        ):
            if state[key] != mine:
                raise ValueError(f"state has {key}={state[key]!r}, this run has {mine!r}")
        self.sim.load_state_dict(state["sim"])
        self.episode = int(state["episode"])
        self.step = int(state["step"])
        self._started = True
        self._episode_over = True
