"""Paired A/B of the simulator's kernel backends (numpy reference vs numba), as JSON.

Both backends step paper-default in one process; short blocks of each alternate for
``--rounds`` rounds, timed in process CPU time (on a shared machine, the time this
process actually ran), and the figure is the median over rounds of the numba / numpy
ratio within a round (neighbouring blocks see the same machine). Sizes: 0 = the
Gymnasium ``UavRisEnv.step``, B > 0 = ``BatchedSim`` with B rows (env-steps/s).

Usage: python benchmarks/bench_kernels_ab.py [--sizes 0,16,1024] [--rounds 4]
    [--block-s 0.4] [--scenario paper-default]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from uavris_sim import BatchedSim, kernels, make_env

BACKENDS = ("numpy", "numba")


def _stepper(scenario: str, b: int):
    """A function that runs one timed block of steps and returns env-steps per CPU second."""
    if b == 0:
        env = make_env(scenario)
        env.reset(seed=0)
        nvec = env.action_space.nvec
        acts = np.random.default_rng(0).integers(0, nvec, size=(256, len(nvec)))

        def one():
            return env.step(acts[one.i % 256])[3], 1

        one.i = 0
        reset = env.reset
    else:
        sim = BatchedSim(scenario, b)
        sim.reset(0)
        nvec = np.asarray(sim.action_nvec)
        acts = np.random.default_rng(0).integers(0, nvec, size=(8, b, nvec.size))

        def one():
            return np.all(sim.step(acts[one.i % 8])[3]), b

        one.i = 0

        def reset():
            sim.reset(None)

    def block(seconds: float) -> float:
        n, t0 = 0, time.process_time()
        while time.process_time() - t0 < seconds:
            done, units = one()
            one.i += 1
            n += units
            if done:
                reset()
        return n / (time.process_time() - t0)

    return block


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-default")
    ap.add_argument("--sizes", default="0,16,1024",
                    help="comma-separated batch sizes (0 = the Gymnasium env)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--block-s", type=float, default=0.4)
    args = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in args.sizes.split(",")]
    except ValueError:
        ap.error(f"--sizes must be comma-separated integers, got {args.sizes!r}")
    if any(b < 0 for b in sizes):
        ap.error("--sizes must be >= 0")
    if not kernels.numba_available():
        ap.error("numba does not import: nothing to compare")
    blocks = {}
    for be in BACKENDS:
        with kernels.use(be):
            for b in sizes:
                blocks[be, b] = _stepper(args.scenario, b)
                blocks[be, b](0.2)  # compile / warm up
    rates = {b: {be: [] for be in BACKENDS} for b in sizes}
    for _ in range(args.rounds):
        for b in sizes:
            for be in BACKENDS:
                with kernels.use(be):
                    rates[b][be].append(blocks[be, b](args.block_s))
    out = {"benchmark": "kernels_ab", "scenario": args.scenario, "rounds": args.rounds,
           "block_s": args.block_s,
           "machine": {"python": platform.python_version(), "numpy": np.__version__},
           "sizes": {}}
    for b in sizes:
        x, y = np.array(rates[b]["numpy"]), np.array(rates[b]["numba"])
        out["sizes"][str(b)] = {
            "numpy_env_steps_per_cpu_s_best": float(x.max()),
            "numba_env_steps_per_cpu_s_best": float(y.max()),
            "ratio_numba_over_numpy_paired_median": float(np.median(y / x)),
            "ratios_per_round": (y / x).round(3).tolist(),
        }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
