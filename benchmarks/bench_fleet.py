"""A sweep on 1 and on 2 local workers against the same runs in-process; printed as JSON.

The same ``--runs`` training runs (scenario ``--scenario``, algorithm ``--algo``,
``--episodes`` each, seeds 0..runs-1, batch ``--num-envs``) three ways, in one go,
each after an untimed warm-up run (per pair):

* ``in_process``: one after another in this process (``uavris_agent.train.train``,
  one torch thread), the baseline;
* ``workers_1`` / ``workers_2``: a router, the gateway and 1 or 2 ``uavris worker``
  processes (one sim/agent pair each, their own data dirs, shipping files to the
  gateway's store), all on 127.0.0.1 with free ports; one ``POST /sweeps``; the wall
  time runs from the POST until the sweep is completed *and* every run's files are in
  the gateway's store.

Reported per fleet: wall time and speed-up against in-process; the mean per-run
*dispatch* overhead (a run's wall time on its pair, from ``started_at`` to
``finished_at``, minus the same run's in-process time: handshake, lockstep messages,
Status, checkpoint and MCAP files), the mean *idle gap* of a pair between the end of one
run and the start of the next (queue -> dispatch), and the *shipping lag* (from the
sweep's completion until the store holds every file) with the bytes shipped.
Everything is torn down at the end (or on error).

Usage: python benchmarks/bench_fleet.py [--runs 4] [--episodes 10] [--algo ddqn]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import socket
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import httpx
from uavris_common.launcher import Child, wait_port
from uavris_common.settings import episodes_dir, run_dir

OPTIONS = {"ddqn": {"learning_starts": 64, "batch_size": 32}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ts(text: str | None) -> float:
    return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()


def in_process(args, tmp: Path) -> dict:
    import torch

    from uavris_agent.train import train

    torch.set_num_threads(1)
    # warm-up (imports, first allocations), untimed: the workers get one too
    train(args.scenario, args.algo, episodes=1, seed=10_000, num_envs=args.num_envs,
          options=OPTIONS.get(args.algo), out_dir=tmp / "warmup", progress=False)
    per_run = []
    t0 = time.perf_counter()
    for seed in range(args.runs):
        t = time.perf_counter()
        train(args.scenario, args.algo, episodes=args.episodes, seed=seed,
              num_envs=args.num_envs, options=OPTIONS.get(args.algo), out_dir=tmp / f"s{seed}",
              progress=False, checkpoint_every=args.checkpoint_every, log_episodes=True)
        per_run.append(time.perf_counter() - t)
    return {"wall_s": time.perf_counter() - t0, "per_run_s": per_run}


def fleet(args, workers: int, root: Path, inproc_per_run: list[float]) -> dict:
    router = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = {**os.environ, "UAVRIS_ZENOH_MODE": "client", "UAVRIS_ZENOH_CONNECT": router,
           "UAVRIS_ZENOH_LISTEN": "", "UAVRIS_LOG_LEVEL": "WARNING", "PYTHONUNBUFFERED": "1",
           "OMP_NUM_THREADS": "1"}
    cli = [sys.executable, "-m", "uavris_common.cli"]
    children: list[Child] = []
    try:
        children.append(Child("router", [*cli, "router", "--listen", router], env,
                              root / "router.log"))
        wait_port("127.0.0.1", int(router.rsplit(":", 1)[1]), children[0], 15)
        gw_dir = root / "gw"
        children.append(Child("api", [*cli, "api"], {**env, "UAVRIS_DATA_DIR": str(gw_dir),
                                                     "UAVRIS_API_PORT": str(port),
                                                     "UAVRIS_API_NICENESS": "0"},
                              root / "api.log"))
        for i in range(workers):
            children.append(Child(f"w{i}", [*cli, "worker", "--host", f"w{i}"],
                                  {**env, "UAVRIS_DATA_DIR": str(root / f"w{i}")},
                                  root / f"w{i}.log"))
        deadline = time.monotonic() + 120
        while True:
            try:
                if len(httpx.get(f"{url}/nodes", timeout=2).json()["nodes"]) == 2 * workers:
                    break
            except (httpx.HTTPError, KeyError):
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"workers not up:\n{children[-1].tail(20)}")
            time.sleep(0.3)
        body = {"scenario": args.scenario, "algorithms": [args.algo],
                "seeds": list(range(args.runs)), "episodes": args.episodes,
                "num_envs": args.num_envs, "checkpoint_every": args.checkpoint_every,
                "options": {args.algo: OPTIONS[args.algo]} if args.algo in OPTIONS else {}}
        # warm-up, untimed: one 1-episode run per pair
        warm = httpx.post(f"{url}/sweeps", timeout=30, json={
            **body, "episodes": 1, "seeds": [10_000 + i for i in range(workers)]}).json()
        while warm["status"] not in ("completed", "failed", "stopped"):
            time.sleep(0.1)
            warm = httpx.get(f"{url}/sweeps/{warm['id']}", timeout=10).json()
        t0 = time.time()
        sweep = httpx.post(f"{url}/sweeps", json=body, timeout=30).json()
        sid = sweep["id"]
        while sweep["status"] not in ("completed", "failed", "stopped"):
            time.sleep(0.1)
            sweep = httpx.get(f"{url}/sweeps/{sid}", timeout=10).json()
        t_done = time.time()
        if sweep["status"] != "completed":
            raise RuntimeError(f"sweep {sweep['status']}: {sweep['progress']}")
        run_ids = [r["run_id"] for r in sweep["runs"]]

        def stored() -> bool:
            for rid in run_ids:
                folder = episodes_dir(gw_dir, rid)
                if not folder.is_dir() or len(list(folder.glob("*.mcap"))) < args.episodes:
                    return False
                if not (run_dir(gw_dir, rid) / "checkpoint.pt").is_file():
                    return False
            return True
        while not stored():
            time.sleep(0.05)
        t_stored = time.time()
        runs = [httpx.get(f"{url}/runs/{rid}", timeout=10).json() for rid in run_ids]
        on_pair = [ts(r["finished_at"]) - ts(r["started_at"]) for r in runs]
        by_sim: dict[str, list[tuple[float, float]]] = {}
        for r in runs:
            by_sim.setdefault(r["sim_node"], []).append((ts(r["started_at"]),
                                                         ts(r["finished_at"])))
        gaps = []
        for spans in by_sim.values():
            spans.sort()
            gaps += [b[0] - a[1] for a, b in zip(spans, spans[1:])]
        shipped = sum(f.stat().st_size for rid in run_ids
                      for f in run_dir(gw_dir, rid).rglob("*") if f.is_file())
        return {
            "workers": workers, "wall_s": t_stored - t0, "sweep_wall_s": t_done - t0,
            "runs_per_pair": {k: len(v) for k, v in by_sim.items()},
            "dispatch_overhead_per_run_s": statistics.mean(
                a - b for a, b in zip(on_pair, inproc_per_run)),
            "run_on_pair_s": on_pair,
            "idle_gap_between_runs_s": statistics.mean(gaps) if gaps else None,
            "first_start_after_post_s": min(ts(r["started_at"]) for r in runs) - t0,
            "shipping_lag_s": t_stored - t_done, "shipped_bytes": shipped,
        }
    finally:
        for c in reversed(children):
            c.terminate()
        for c in reversed(children):
            c.wait(10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--scenario", default="small")
    ap.add_argument("--algo", default="ddqn")
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--checkpoint-every", type=int, default=2)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    try:
        base = in_process(args, tmp / "inproc")
        out = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
               "config": vars(args), "in_process": base}
        for n in (1, 2):
            r = fleet(args, n, tmp / f"fleet{n}", base["per_run_s"])
            r["speedup_vs_in_process"] = base["wall_s"] / r["wall_s"]
            out[f"workers_{n}"] = r
        print(json.dumps(out, indent=1))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
