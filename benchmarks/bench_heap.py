"""Where a soak's RSS slope comes from, in one process each, printed as JSON.

* ``sim``: a SimRun with an EpisodeLogger (keep_last 20) for ``--episodes`` episodes of
  ``small`` (B = 16): Python's traced heap (tracemalloc) and RSS at a few episodes.
  A flat traced heap means the simulator holds nothing per episode; RSS may still
  move while glibc's heap settles.
* ``store``: the gateway's SQLite store taking ``--rows`` record_episode + update_run
  calls: RSS every 3,000 rows (it rises while SQLite's page cache fills, then stops).

Usage: python benchmarks/bench_heap.py [--episodes 3000] [--rows 30000]
"""

from __future__ import annotations

import argparse
import gc
import json
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np


def rss_kb() -> int:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1])
    return 0


def sim(episodes: int) -> list[dict]:
    from uavris_common.retention import EpisodeRetention
    from uavris_sim.episode_sink import EpisodeLogger
    from uavris_sim.runner import SimRun

    folder = Path(tempfile.mkdtemp(prefix="uavris-heap-"))
    logger = EpisodeLogger(folder, "r", "small", seed=0, algorithm="x", num_envs=16,
                           episodes_total=episodes,
                           retention=EpisodeRetention(keep_last=20, keep_every=0))
    run = SimRun("small", 16, 0, episodes, episode_sink=logger)
    hold = np.ones((16, 7), np.int64)
    marks = {episodes // 10, episodes // 3, 2 * episodes // 3, episodes - 1}
    out, rec = [], run.start()
    tracemalloc.start()
    while rec is not None:
        if rec.episode_over:
            if rec.episode in marks:
                gc.collect()
                out.append({"episode": rec.episode, "rss_kb": rss_kb(),
                            "traced_kb": tracemalloc.get_traced_memory()[0] // 1024})
            rec = run.next_episode()
        else:
            rec = run.advance(hold)
    tracemalloc.stop()
    return out


def store(rows: int) -> list[dict]:
    from uavris_api.store import RunUpdate, Store

    st = Store.in_data_dir(Path(tempfile.mkdtemp(prefix="uavris-heap-")))
    st.create_run(run_id="r1", scenario_name="small", scenario_config={}, algorithm="ddqn",
                  episodes=100_000, seed=0, num_envs=16, options={})
    metrics = {k: 1.2345 for k in ("reward", "energy_j", "mean_power_w", "satisfied_fraction",
                                   "sum_rate_mbps", "loss", "lr", "epsilon", "env_steps",
                                   "wall_s", "episodes_done", "episode_reward",
                                   "env_steps_per_s", "steps_per_s", "run_env_steps_per_s")}
    out = []
    for e in range(rows):
        st.record_episode("r1", e, metrics)
        st.update_run("r1", RunUpdate(episode=e + 1, metrics=metrics))
        if e % 3000 == 0 or e == rows - 1:
            out.append({"rows": e + 1, "rss_kb": rss_kb()})
    st.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=3000)
    p.add_argument("--rows", type=int, default=30_000)
    args = p.parse_args(argv)
    # the store first: its growth is the page cache on a fresh process's heap
    st = store(args.rows)
    print(json.dumps({"benchmark": "heap", "store": st, "sim": sim(args.episodes)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
