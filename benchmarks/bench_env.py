"""Simulator throughput, printed as JSON.

Figures (all in one run, same machine state):
- single env: Gymnasium ``UavRisEnv.step`` steps/s;
- batched core at B = 1, 64, 1024: env-steps/s (B x batched steps per second);
- the ceiling: a bare numpy kernel of the per-step math only (cascade channel,
  ZF and rates on pre-drawn channels, no geometry, fading, radio map or
  bookkeeping; the simulator's own batch-innermost code) at B = 1024, and the same
  kernel at B = 1 (the share of a single env's step it takes); also the earlier
  ceiling (the checked batch-first functions), to compare with older figures;
- ratios: batched(1024) / ceiling, batched(1024) / single;
- numba only: B = 1024 on one thread (the default splits a large batch's rows over
  ``UAVRIS_KERNEL_THREADS`` threads, ``uavris_sim.kernels.parallel``).

Every figure is taken for each kernel backend of ``--kernels`` (default: numpy and
numba, in the same run, alternating per figure), and the numba / numpy ratios are
printed; the ceiling of each backend is its own rate kernel (for numba: the compiled
combined channel and rates). ``--startup`` also times, in fresh processes with an empty
numba cache, the first call's compilation and then a start from the warm cache.

Each figure is the median of ``--repeats`` timed blocks, after 0.3 s of warm-up. Usage:
    python benchmarks/bench_env.py [--scenario paper-default] [--repeats 5]
        [--kernels numpy,numba] [--startup]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
from uavris_sim import BatchedSim, kernels, make_env, world
from uavris_sim.physics import noma, oma, ris
from uavris_sim.physics.rng import BatchRng


def _median_rate(fn, units_per_call: int, min_time_s: float, repeats: int,
                 warmup_s: float = 0.3) -> float:
    # Warm up for a while, not one call: a cold process (heap and page tables still
    # growing, first-use tables being built) would otherwise slow the first figure.
    t0 = time.perf_counter()
    fn()
    while time.perf_counter() - t0 < warmup_s:
        fn()
    rates = []
    for _ in range(repeats):
        n = 0
        t0 = time.perf_counter()
        while True:
            fn()
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time_s:
                break
        rates.append(n * units_per_call / dt)
    return float(np.median(rates))


def bench_single(scenario: str, repeats: int) -> float:
    env = make_env(scenario)
    env.reset(seed=0)
    nvec = env.action_space.nvec
    rng = np.random.default_rng(0)
    actions = rng.integers(0, nvec, size=(256, len(nvec)))
    i = [0]

    def step():
        _, _, _, trunc, _ = env.step(actions[i[0] % 256])
        i[0] += 1
        if trunc:
            env.reset()

    return _median_rate(step, 1, 0.5, repeats)


def bench_batched(scenario: str, b: int, repeats: int) -> float:
    sim = BatchedSim(scenario, b)
    sim.reset(0)
    nvec = np.asarray(sim.action_nvec)
    actions = np.random.default_rng(0).integers(0, nvec, size=(b, len(nvec)))

    def step():
        _, _, _, trunc, _ = sim.step(actions)
        if trunc.all():
            sim.reset(None)

    return _median_rate(step, b, 0.5 if b < 1024 else 1.0, repeats)


def bench_kernel(scenario: str, b: int, repeats: int) -> float:
    """The ceiling: the simulator's own cascade + ZF + rates code (batch innermost, the
    decoding order chosen among all orders, as in a step) on channels drawn once."""
    sim = BatchedSim(scenario, b)
    sim.reset(0)
    p, st = sim.params, sim.state
    ch = world.draw_channels(st.uav_xy_m, st.user_xy_m, p, sim.rng)

    if kernels.is_compiled():
        from uavris_sim.kernels import compiled

        def kernel():
            compiled.rates_t(compiled.combined_t(ch.t, st.phase_index, p), st.power_w,
                             st.clusters, st.fixed_strong, p)
    else:
        def kernel():
            world.compute_rates(world.combined(ch, st.phase_index, p), st, p)

    return _median_rate(kernel, b, 1.0, repeats)


def bench_kernel_batch_first(sim: BatchedSim, b: int, repeats: int) -> float:
    """The earlier ceiling: the checked batch-first functions on random CN(0, 1)
    channels (slower than the simulator's own code; kept to compare with old figures)."""
    p = sim.params
    k, m, n = p.num_users, p.num_antennas, p.num_elements
    rng = BatchRng.from_seeds(np.arange(b))
    h_d = rng.complex_normal((b, k, m))
    h_r = rng.complex_normal((b, k, n))
    H = rng.complex_normal((b, n, m))
    theta = ris.phase_from_index(np.zeros((b, n), dtype=np.int64), 20)
    phi = ris.reflection_coefficients(theta, 1.0)
    power = np.full((b, k), p.max_tx_power_w / k)
    # strongest index with weakest: (0, K-1), (1, K-2), ... ([[0, 3], [1, 2]] for K = 4)
    clusters = np.tile(np.array([[i, k - 1 - i] for i in range(k // 2)]), (b, 1, 1))

    def kernel():
        Hh = ris.combined_channel(h_d, h_r, H, phi)
        if p.is_noma:
            noma.noma_rates_bps(Hh, power, clusters, 1e-12, p.bandwidth_hz, p.rate_min_bps)
        else:
            oma.oma_rates_bps(Hh, power, 1e-12, p.bandwidth_hz)

    return _median_rate(kernel, b, 1.0, repeats)


_WARM = ("import time; t0 = time.perf_counter(); from uavris_sim import kernels; "
         "kernels.warm(); print(time.perf_counter() - t0)")


def bench_startup(scenario: str) -> dict:
    """Seconds to import the simulator and step a scenario at B = 1 and 8 in a fresh
    process (kernels.warm): with numba and an empty cache (compiles), with numba again
    (loads numba's on-disk cache), and with numpy (the part that is not numba's: imports,
    the radio-map accelerators built on first use)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        times = []
        for backend in ("numba", "numba", "numpy"):
            code = _WARM.replace("kernels.warm()",
                                 f"kernels.warm(({scenario!r},), {backend!r})")
            times.append(float(subprocess.run([sys.executable, "-c", code], env=env,
                                              check=True, capture_output=True,
                                              text=True).stdout))
    return {"first_call_compile_s": times[0], "warm_cache_start_s": times[1],
            "numpy_start_s": times[2]}


def _figures(args, sim):
    """(name, function) of every figure, in the order they are taken."""
    figs = [("single_env_steps_per_s", lambda: bench_single(args.scenario, args.repeats))]
    for b in (1, 64, 1024):
        figs.append((f"batched_{b}", lambda b=b: bench_batched(args.scenario, b, args.repeats)))
    # numba only: the same B = 1024 on one thread (kernels.parallel splits the rows over
    # UAVRIS_KERNEL_THREADS threads by default)
    figs.append(("batched_1024_one_thread_env_steps_per_s", lambda: _one_thread(
        lambda: bench_batched(args.scenario, 1024, args.repeats))))
    figs.append(("bare_kernel_env_steps_per_s_b1024",
                 lambda: bench_kernel(args.scenario, 1024, args.repeats)))
    # The same kernel on one row: the share of a single env's step budget it takes.
    figs.append(("bare_kernel_env_steps_per_s_b1",
                 lambda: bench_kernel(args.scenario, 1, args.repeats)))
    if sim.params.has_ris:  # the earlier ceiling (numpy functions; numpy backend only)
        figs.append(("bare_kernel_batch_first_env_steps_per_s_b1024",
                     lambda: bench_kernel_batch_first(sim, 1024, args.repeats)))
    return figs


def _one_thread(fn):
    from uavris_sim.kernels import parallel

    parallel.set_threads(1)
    try:
        return fn()
    finally:
        parallel.set_threads(None)


def bench_backends(args, sim, backends) -> dict:
    """Every figure for every backend, the backends alternating figure by figure (the
    shared machine's speed drifts over minutes: neighbouring figures see the same)."""
    out = {b: {"single_env_steps_per_s": None, "batched_env_steps_per_s": {}} for b in backends}
    for name, fn in _figures(args, sim):
        for b in backends:
            if name.startswith("bare_kernel_batch_first") and b != "numpy":
                continue
            if name.startswith("batched_1024_one_thread") and b != "numba":
                continue
            with kernels.use(b):
                value = fn()
            if name.startswith("batched_") and not name.startswith("batched_1024_one"):
                out[b]["batched_env_steps_per_s"][name.split("_")[1]] = value
            else:
                out[b][name] = value
    for o in out.values():
        b1024 = o["batched_env_steps_per_s"]["1024"]
        o["ratio_batched1024_to_kernel"] = b1024 / o["bare_kernel_env_steps_per_s_b1024"]
        o["ratio_batched1024_to_single"] = b1024 / o["single_env_steps_per_s"]
        if "batched_1024_one_thread_env_steps_per_s" in o:
            o["ratio_batched1024_threads_to_one"] = (
                b1024 / o["batched_1024_one_thread_env_steps_per_s"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-default")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--kernels", default=",".join(kernels.BACKENDS[::-1])
                    if kernels.numba_available() else "numpy",
                    help="comma-separated kernel backends to time (numpy, numba)")
    ap.add_argument("--startup", action="store_true",
                    help="also time the numba compile and the warm-cache start")
    args = ap.parse_args(argv)
    backends = [b.strip() for b in args.kernels.split(",") if b.strip()]
    for b in backends:
        if b not in kernels.BACKENDS:
            ap.error(f"--kernels: unknown backend {b!r} (choose from numpy, numba)")
    sim = BatchedSim(args.scenario, 1024)
    for b in backends:  # compile (or load) before any timing
        with kernels.use(b):
            BatchedSim(args.scenario, 2).reset(0)
            if b == "numba":
                kernels.warm((args.scenario,))
    out = {
        "benchmark": "bench_env",
        "scenario": args.scenario,
        "scenario_hash": sim.scenario.stable_hash(),
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "numba": _numba_version(), "cpu_count": os.cpu_count(),
                    "kernel_threads": _kernel_threads()},
        "repeats": args.repeats,
        "backends": {},
    }
    out["backends"] = bench_backends(args, sim, backends)
    if {"numpy", "numba"} <= set(backends):
        nb, np_ = out["backends"]["numba"], out["backends"]["numpy"]
        single = nb["single_env_steps_per_s"] / np_["single_env_steps_per_s"]
        b1024 = (nb["batched_env_steps_per_s"]["1024"]
                 / np_["batched_env_steps_per_s"]["1024"])
        out["numba_over_numpy"] = {"single_env": single, "batched1024": b1024}
        out["targets"] = {
            "single_env_steps_per_s>=10000": nb["single_env_steps_per_s"] >= 10_000,
            "single_env_numba/numpy>=4": single >= 4.0,
            "batched1024>=300000": nb["batched_env_steps_per_s"]["1024"] >= 300_000,
            "batched1024_numba/numpy>=2": b1024 >= 2.0,
            "batched1024/kernel>=0.5": nb["ratio_batched1024_to_kernel"] >= 0.5,
        }
    if args.startup and kernels.numba_available():
        out["numba_startup"] = bench_startup(args.scenario)
    print(json.dumps(out, indent=2))
    return 0


def _kernel_threads():
    if not kernels.numba_available():
        return None
    from uavris_sim.kernels import parallel

    return parallel.configured_threads()


def _numba_version():
    try:
        import numba
    except ImportError:
        return None
    return numba.__version__


if __name__ == "__main__":
    raise SystemExit(main())
