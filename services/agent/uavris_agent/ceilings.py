"""Upper references for the results tables: what a controller could reach with more
knowledge than an agent has (issue #13). In-process only: they read the simulator.

Both fly like ``WeakestUserPolicy`` (one step toward the user with the least rate
margin every slot, never hovering: cruising is the cheap way to fly under Zeng's
model) and align the RIS in closed form (``ris.mode = aligned``). They differ in how
they set the transmit powers, which they may set to *any* split of the budget, not
only one step per user per slot as the agent's action allows:

* ``oracle`` (not causal): knows this slot's channels, fading and shadowing included,
  and takes the split with the best reward of this slot. It evaluates every split on
  copies of the worlds that draw the same random numbers as the real step (the streams
  are counter based), so what it picks is exactly what it gets.
* ``causal``: knows the positions, not this slot's draws. It takes the split with the
  best mean reward over ``samples`` independent draws of this slot's randomness.

Splits: every allocation of the ``access.power_levels`` steps of p~ = P_max / levels
that uses the whole budget (with noise in every SINR, scaling all powers up never
lowers one; C(levels + K - 1, K - 1) = 969 splits for 16 steps and K = 4).
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any, Literal

import numpy as np
from uavris_common.algorithms import CEILINGS
from uavris_common.config import ScenarioConfig, load_scenario
from uavris_sim.physics.rng import BatchRng, seed_to_key
from uavris_sim.runner import SimRun
from uavris_sim.world import step_world

from .baselines import _Stateless
from .greedy import WeakestUserPolicy
from .learner import AgentRun

__all__ = ["CEILINGS", "full_budget_splits", "CeilingPolicy", "evaluate_ceiling"]


def full_budget_splits(levels: int, num_users: int) -> np.ndarray:
    """All (A, K) int64 allocations of ``levels`` power steps to K users, sum == levels."""
    if levels < 1 or num_users < 1:
        raise ValueError(f"need levels >= 1 and num_users >= 1, got {levels}, {num_users}")
    # stars and bars: choose K - 1 bar positions among levels + K - 1 slots
    out = []
    for bars in itertools.combinations(range(levels + num_users - 1), num_users - 1):
        edges = (-1, *bars, levels + num_users - 1)
        out.append([edges[i + 1] - edges[i] - 1 for i in range(num_users)])
    return np.asarray(out, dtype=np.int64)


class CeilingPolicy(_Stateless):
    """Moves like ``WeakestUserPolicy``; sets ``sim.state.power_w`` to the best split.

    Args:
        kind: 'oracle' or 'causal'.
        sim_run: the SimRun being driven (the policy reads and edits its BatchedSim).
        spec: its spec dict.
        samples: Monte Carlo draws per split for 'causal'.
        seed: seeds the causal draws (independent of the simulator's streams).
    """

    needs_info = True

    def __init__(self, kind: Literal["oracle", "causal"], sim_run: SimRun, spec: dict,
                 samples: int = 4, seed: int = 0):
        if kind not in CEILINGS:
            raise ValueError(f"kind must be one of {', '.join(CEILINGS)}, got {kind!r}")
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        sim = sim_run.sim
        if sim.scenario.access.power_allocation != "agent":
            raise ValueError("the ceilings set the powers: access.power_allocation must be "
                             "'agent'")
        if sim.scenario.ris.mode != "aligned":
            raise ValueError("the ceilings align the RIS in closed form: ris.mode must be "
                             "'aligned'")
        self.kind = kind
        self.sim = sim
        self.samples = int(samples)
        self.mover = WeakestUserPolicy(list(spec["action_branch_names"]),
                                       list(spec["noop_action"]), list(spec["action_nvec"]))
        self.splits_w = (full_budget_splits(sim.scenario.access.power_levels,
                                            sim.params.num_users) * sim.params.power_step_w)
        self._draw = 0
        self._seed = int(seed)
        self.last_expected_reward: np.ndarray | None = None

    def _scores(self, state, rng: BatchRng, actions: np.ndarray) -> np.ndarray:
        """Reward (B, A) of every split, one step ahead on copies of the worlds."""
        b, a = state.batch_size, self.splits_w.shape[0]
        rows = np.repeat(np.arange(b), a)
        copies = replace(state.take(rows), power_w=np.tile(self.splits_w, (b, 1)))
        out = step_world(copies, actions[rows], self.sim.params, rng.take(rows))[1]
        return out.reward.reshape(b, a)

    def act(self, obs: np.ndarray, explore: bool = False, info: dict | None = None) -> np.ndarray:
        actions = self.mover.act(obs, info=info)  # move toward the weakest; powers no-op
        state, rng = self.sim.state, self.sim.rng
        if self.kind == "oracle":
            scores = self._scores(state, rng, actions)
        else:
            scores = np.zeros((state.batch_size, self.splits_w.shape[0]))
            for _ in range(self.samples):
                self._draw += 1
                # a fresh stream per draw, unrelated to the simulator's own keys
                keys = rng.keys ^ seed_to_key(self._seed * 1_000_003 + self._draw)[0]
                scores += self._scores(state, BatchRng(keys, rng.counters.copy()), actions)
            scores /= self.samples
        best = np.argmax(scores, axis=1)  # first maximum: deterministic ties
        self.last_expected_reward = scores[np.arange(scores.shape[0]), best]
        self.sim.state = replace(state, power_w=self.splits_w[best].copy())
        return actions


def evaluate_ceiling(kind: str, scenario: ScenarioConfig | str, episodes: int, seed: int,
                     num_envs: int = 16, overrides: dict[str, Any] | None = None,
                     samples: int = 4, on_episode=None) -> list[dict[str, float]]:
    """Metrics rows (``learner.METRIC_COLUMNS``) of ``episodes`` rounds of a ceiling."""
    from .train import drive  # the in-process lockstep loop

    sc = load_scenario(scenario, {"ris.mode": "aligned", **(overrides or {})})
    sim = SimRun(sc, num_envs, seed, episodes)
    agent = AgentRun(sim.spec(), "weakest", {}, seed, learn=False, explore=False)
    agent.policy = CeilingPolicy(kind, sim, sim.spec(), samples=samples, seed=seed)
    drive(sim, agent, sim.start(), on_episode)
    return list(agent.metrics)
