"""Paired A/B of the lockstep loop over Zenoh: two twins alive at once, runs alternated.

The machine's speed drifts by tens of percent within minutes, so comparing two
``bench_transport`` runs taken minutes apart says little. Here both twins (router +
``uavris sim`` + ``uavris agent``, random actions, no telemetry, no MCAP, scenario
``small``) stay up, and every repeat runs A then B (B then A on odd repeats) at each
batch size, then the in-process loop of this tree. Printed as JSON: per batch size the
median over repeats of B/A (and of each over in-process), every figure of every repeat.

Side A is the tree given by ``--base PATH`` (a checkout, e.g. ``git worktree add
/tmp/base <rev>``; default: this tree, an A/A run that shows the noise), side B this
tree. Each side's nodes are started from its own ``services/`` with the topology its
own ``uavris up`` uses (peers with a direct link when its launcher has ``peer_env``,
else clients of the router).

``--spin-a`` / ``--spin-b`` run one ``SCHED_IDLE`` busy loop per CPU during that side's
loops, so idle CPUs never halt (the kernel's ``idle=poll``, for a run): the experiment
of docs/performance.md, "Idle CPUs and wake-up latency".

Usage: python benchmarks/bench_transport_ab.py [--base PATH] [--repeats N]
       [--sizes 1,64,1024] [--spin-a] [--spin-b]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
EPISODES = {1: 60, 64: 20, 1024: 8}  # per loop: a few seconds each here
PACKAGES = ("common", "sim", "agent", "api")
# lowest priority (the kernel runs it only when nothing else wants the CPU), never idle
SPINNER = ("import os\nos.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\n"
           "while True:\n    os.sched_yield()")


def tree_pythonpath(tree: Path) -> str:
    return os.pathsep.join(str(tree / "services" / p) for p in PACKAGES)


def tree_uses_peers(tree: Path) -> bool:
    """Whether the tree's launcher starts the nodes as peers (``peer_env`` exists)."""
    env = {**os.environ, "PYTHONPATH": tree_pythonpath(tree)}
    probe = subprocess.run([sys.executable, "-c", "from uavris_common.launcher import peer_env"],
                           env=env, capture_output=True, timeout=60)
    return probe.returncode == 0


class Side:
    """One twin started from ``tree`` (``bench_transport.Twin``) and whether CPU spinners
    run during its loops."""

    def __init__(self, name: str, tree: Path, spin: bool):
        from bench_transport import Twin

        self.name, self.tree, self.spin = name, tree, spin
        self.peers = tree_uses_peers(tree)
        self.twin = Twin(tree_pythonpath(tree), peers=self.peers, label=f"ab-{name}")

    def loop(self, b: int, episodes: int) -> float:
        return self.twin.loop(b, episodes, telemetry=False)

    def close(self) -> None:
        self.twin.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, default=HERE.parent,
                        help="source tree of side A (default: this tree)")
    parser.add_argument("--spin-a", action="store_true", help="CPU spinners during A's loops")
    parser.add_argument("--spin-b", action="store_true", help="CPU spinners during B's loops")
    parser.add_argument("--repeats", type=int, default=6, help="alternated repeats (default 6)")
    parser.add_argument("--sizes", default="1,64,1024", help="batch sizes (default 1,64,1024)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    try:
        sizes = [int(x) for x in args.sizes.split(",")]
        if not sizes or any(b < 1 for b in sizes):
            raise ValueError
    except ValueError:
        parser.error(f"--sizes must be positive integers separated by commas, got {args.sizes!r}")
    base = args.base.resolve()
    if not (base / "services" / "common" / "uavris_common").is_dir():
        parser.error(f"--base {base} is not a uavris-twin tree (no services/common/uavris_common)")

    from bench_transport import in_process

    @contextlib.contextmanager
    def maybe_spin(on: bool):
        """One SCHED_IDLE busy loop per CPU while the block runs (when ``on``)."""
        procs = [subprocess.Popen([sys.executable, "-c", SPINNER], stdin=subprocess.DEVNULL)
                 for _ in range(os.cpu_count() or 1)] if on else []
        try:
            time.sleep(0.2 if on else 0.0)  # let them start and lower their priority
            yield
        finally:
            for p in procs:
                p.kill()
                p.wait()

    episodes_of = {b: EPISODES.get(b, max(3, 60 // max(1, b // 16))) for b in sizes}
    t0 = time.perf_counter()
    sides = {}
    runs: dict[str, dict[int, list[float]]] = {k: {b: [] for b in sizes}
                                               for k in ("a", "b", "in_process")}
    try:
        sides["a"] = Side("a", base, args.spin_a)
        sides["b"] = Side("b", HERE.parent, args.spin_b)
        for rep in range(args.repeats):
            for b in sizes:
                episodes = episodes_of[b]
                for key in (("a", "b") if rep % 2 == 0 else ("b", "a")):
                    with maybe_spin(sides[key].spin):
                        runs[key][b].append(sides[key].loop(b, episodes))
                runs["in_process"][b].append(in_process(b, episodes))
            print(f"repeat {rep + 1}/{args.repeats}: " + ", ".join(
                f"B={b} a {runs['a'][b][-1]:.0f} b {runs['b'][b][-1]:.0f} in-process "
                f"{runs['in_process'][b][-1]:.0f}" for b in sizes), file=sys.stderr, flush=True)
    finally:
        for side in sides.values():
            side.close()

    def med(x) -> float:
        return float(np.median(x))
    summary = {}
    for b in sizes:
        a, bb, ip = (np.asarray(runs[k][b]) for k in ("a", "b", "in_process"))
        summary[str(b)] = {"b_over_a_median": med(bb / a), "b_over_a": (bb / a).round(3).tolist(),
                           "a_over_in_process_median": med(a / ip),
                           "b_over_in_process_median": med(bb / ip),
                           "env_steps_per_s_median": {"a": med(a), "b": med(bb),
                                                      "in_process": med(ip)}}
    print(json.dumps({
        "benchmark": "transport_ab",
        "a": {"tree": str(base), "spin": args.spin_a, "peers": sides["a"].peers},
        "b": {"tree": str(HERE.parent), "spin": args.spin_b, "peers": sides["b"].peers},
        "repeats": args.repeats, "episodes": {str(b): n for b, n in episodes_of.items()},
        "summary": summary,
        "env_steps_per_s_all_repeats": {k: {str(b): [round(v, 1) for v in vals]
                                            for b, vals in per.items()}
                                        for k, per in runs.items()},
        "wall_s": time.perf_counter() - t0,
    }, indent=2))


if __name__ == "__main__":
    main()
