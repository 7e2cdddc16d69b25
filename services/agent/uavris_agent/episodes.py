"""Play policies on fixed environment streams and keep every episode's numbers.

The comparison protocol (``protocol.py``) pairs policies over the *same* evaluation
episodes, so it needs each episode's return, not a round's mean over rows (which is
what ``train.evaluate`` keeps). ``play`` drives a ``BatchedSim`` directly with the
seeding rule of ``SimRun`` (the first reset gives row i the stream ``seed + i``, later
episodes continue each row's stream), so an episode here is the episode ``uavris eval``
plays with the same seed (tested).

``copies`` plays several policies side by side on the same streams in one batch:
block c of ``num_envs`` rows is copy c, and every block gets the seeds
``seed .. seed + num_envs - 1``. Rows of a batch do not interact, so a block's
episodes are those it would have on its own (tested); the constant-action search
scores hundreds of actions this way at batch speed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from uavris_common.config import ScenarioConfig

__all__ = [
    "Actor",
    "EpisodeNumbers",
    "check_disjoint_streams",
    "play",
    "replace_columns",
    "shared_streams",
    "shuffle_rows",
    "stream_rows",
]


class Actor(Protocol):
    """Actions (rows, branches) int64 for what a policy sees at slot ``t``.

    ``obs`` may be transformed (shuffled, ablated); ``info`` is the simulator's info of
    the last slot (heuristics read rates and positions from it); ``sim`` is the
    ``BatchedSim`` (only a planner that says it reads the simulator uses it)."""

    def __call__(self, obs: np.ndarray, info: dict[str, Any], sim, t: int) -> np.ndarray: ...


@dataclass(frozen=True)
class EpisodeNumbers:
    """One policy's evaluation: one entry per environment episode, round-major
    (episode ``r * num_envs + i`` is round r of row i)."""

    returns: np.ndarray  # (E,) sum of the slot rewards
    energy_j: np.ndarray  # (E,) propulsion energy, J
    satisfied: np.ndarray  # (E,) fraction of the episode's user-slots at R_min
    mean_observation: np.ndarray  # (D,) mean of what the simulator emitted (untransformed)
    first_branch_counts: np.ndarray  # (nvec[0],) how often each move value was chosen

    @property
    def episodes(self) -> int:
        return int(self.returns.size)


def stream_rows(seed: int, num_envs: int) -> range:
    """The row streams a run seeded with ``seed`` uses (``SimRun``: row i gets seed + i)."""
    return range(int(seed), int(seed) + int(num_envs))


def shared_streams(seeds: dict[str, int], num_envs: int) -> list[tuple[str, str, int]]:
    """(name a, name b, streams shared) for every pair of seeds whose runs overlap."""
    items = list(seeds.items())
    out = []
    for i, (name_a, a) in enumerate(items):
        for name_b, b in items[i + 1:]:
            n = len(set(stream_rows(a, num_envs)) & set(stream_rows(b, num_envs)))
            if n:
                out.append((name_a, name_b, n))
    return out


def check_disjoint_streams(seeds: dict[str, int], num_envs: int) -> None:
    """ValueError naming two seeds whose runs share environment streams.

    Training seeds that share streams are not independent replicates (seeds 0 and 1 at
    16 rows share 15 of their 16 streams), and a training or selection seed that shares
    streams with the evaluation seed trained on the evaluation episodes."""
    for name_a, name_b, n in shared_streams(seeds, num_envs)[:1]:
        raise ValueError(
            f"{name_a} ({seeds[name_a]}) and {name_b} ({seeds[name_b]}) share {n} of their "
            f"{num_envs} environment streams (row i of a run seeded s plays stream "
            f"s + i); space them at least {num_envs} apart, e.g. 0,1000,2000")


def shuffle_rows(seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """An observation transform: every row sees another row's observation (a cyclic
    shift by a random non-zero offset, drawn anew each slot from ``seed``)."""
    rng = np.random.default_rng(seed)

    def transform(obs: np.ndarray) -> np.ndarray:
        b = obs.shape[0]
        if b < 2:
            raise ValueError("shuffling observations needs at least 2 rows")
        return np.roll(obs, int(rng.integers(1, b)), axis=0)

    return transform


def replace_columns(columns: np.ndarray, values: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """An observation transform: ``columns`` set to constant ``values`` in every row."""
    cols = np.asarray(columns, dtype=np.int64)
    vals = np.asarray(values, dtype=np.float32)

    def transform(obs: np.ndarray) -> np.ndarray:
        out = obs.copy()
        out[:, cols] = vals
        return out

    return transform


def play(scenario: ScenarioConfig, actor: Actor, seed: int, rounds: int, num_envs: int,
         copies: int = 1, transform: Callable[[np.ndarray], np.ndarray] | None = None,
         on_round: Callable[[int], None] | None = None,
         on_slot: Callable[[int, int, dict[str, Any]], None] | None = None
         ) -> list[EpisodeNumbers]:
    """Play ``rounds`` episodes of ``num_envs`` rows (times ``copies`` blocks); one
    ``EpisodeNumbers`` per block. ``transform`` changes what the actor sees, never what
    the simulator does; ``on_slot(round, slot, info)`` sees every slot's info."""
    from uavris_sim import BatchedSim

    if rounds < 1 or num_envs < 1 or copies < 1:
        raise ValueError(f"rounds, num_envs and copies must be >= 1, got {rounds}, "
                         f"{num_envs}, {copies}")
    rows = num_envs * copies
    sim = BatchedSim(scenario, rows)
    length = int(scenario.episode.length_slots)
    returns = np.zeros((copies, rounds, num_envs))
    energy = np.zeros_like(returns)
    satisfied = np.zeros_like(returns)
    obs_sum = np.zeros((copies, sim.observation_dim))
    n_first = int(sim.params.actions.nvec[0])
    counts = np.zeros(copies * n_first, dtype=np.int64)
    block_offset = np.repeat(np.arange(copies) * n_first, num_envs)  # row -> its block's bins
    seeds = np.tile(int(seed) + np.arange(num_envs), copies)
    for r in range(rounds):
        obs, info = sim.reset(seeds if r == 0 else None)
        ret = np.zeros(rows)
        en = np.zeros(rows)
        sat = np.zeros(rows)
        for t in range(length):
            obs_sum += obs.reshape(copies, num_envs, -1).sum(axis=1)
            seen = obs if transform is None else transform(obs)
            actions = np.asarray(actor(seen, info, sim, t), dtype=np.int64)
            counts += np.bincount(block_offset + actions[:, 0], minlength=counts.size)
            obs, reward, _terminated, truncated, info = sim.step(actions)
            if on_slot is not None:
                on_slot(r, t, info)
            ret += reward
            en += np.asarray(info["energy_j"], dtype=np.float64)
            sat += np.asarray(info["satisfied"], dtype=bool).mean(axis=1)
        if not np.all(truncated):
            raise RuntimeError(f"episode did not end after its {length} slots")
        returns[:, r] = ret.reshape(copies, num_envs)
        energy[:, r] = en.reshape(copies, num_envs)
        satisfied[:, r] = (sat / length).reshape(copies, num_envs)
        if on_round is not None:
            on_round(r)
    n_obs = rounds * length * num_envs
    counts = counts.reshape(copies, n_first)
    return [EpisodeNumbers(returns[c].ravel(), energy[c].ravel(), satisfied[c].ravel(),
                           obs_sum[c] / n_obs, counts[c]) for c in range(copies)]
