"""Transport cost of the networked twin, printed as JSON (one run, same machine state).

Figures:
- raw Zenoh pub/sub ping-pong between two processes (64 B): peer to peer (the path
  States and Actions take: the twin's nodes are peers with a direct link, see
  ``launcher.peer_env``) and, for reference, client sessions through an embedded
  router: median and p99 round-trip time;
- the same peer-to-peer ping-pong when each side busy-works ``WORK_US`` per message
  before sending (the pong's work subtracted): the cost of waking processes whose CPUs
  went idle meanwhile;
- the lockstep loop over Zenoh: router + ``uavris sim`` + ``uavris agent`` as separate
  processes, the nodes as peers (as ``uavris up`` starts them), algorithm ``random``
  (no learning), no MCAP files, telemetry on, scenario ``small``: env-steps/s at
  B = 1, 64, 1024 (the sim's ``run_env_steps_per_s``: resets and end-of-episode acks
  included, handshake excluded);
- the same loop without Telemetry samples (``telemetry_every=0``);
- the same loop in-process (``SimRun`` + ``AgentRun`` joined by ``train.drive``): no
  telemetry and no checkpoints, so the like-for-like Zenoh figure is the one without
  telemetry (``*_no_telemetry`` ratios); the nodes' per-episode sim checkpoint is
  written off the critical path (``checkpoint_every`` = 10000 here);
- each figure is the best of ``--repeats`` interleaved repeats (default 3; ``--quick``:
  1, fewer episodes); the machine's speed drifts by tens of percent within minutes, so
  the ratios are also given as the median over repeats of the ratio within a repeat
  (in-process and Zenoh measured back to back): ``*_paired_median``;
- ratios: at B = 1 the transport overhead per step (1/zenoh - 1/in-process) over the
  raw peer-to-peer RTT (target <= 1.5), at B = 1024 zenoh / in-process
  (target >= 0.8).

For a change, ``bench_transport_ab.py`` compares two trees paired (both twins up,
runs alternated): between two runs of this script minutes apart the machine alone
drifts by tens of percent.

``--algo ppo-batched`` (issue #24) runs the lockstep loops with that learner instead of
``random`` (learning on both sides, in ddqn-tuned's environment of ``small``), and
``--sizes 1024`` keeps only the batch sizes given: the networked twin against
in-process with the batched learner.

Usage: python benchmarks/bench_transport.py [--quick] [--repeats N] [--algo A] [--sizes B,..]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROUNDTRIPS = 2000
WORK_US = 300.0  # per side and message in the "with work" ping-pong (a B = 1 step's scale)
PING_KEY, PONG_KEY = "bench/ping", "bench/pong"


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


# --- raw ping-pong ---------------------------------------------------------------------


def _session(mode: str, listen: list[str], connect: list[str]):
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(cfg)


def _busy(us: float) -> None:
    """Keep this CPU busy for ``us`` µs (stands for a node's work on a message)."""
    end = time.perf_counter() + us * 1e-6
    while time.perf_counter() < end:
        pass


def pong_main(mode: str, listen: str, connect: str, work_us: str = "0") -> None:
    """Child process: echo every ping back (from the callback: the rawest path), after
    ``work_us`` µs of busy work."""
    import zenoh

    work = float(work_us)
    s = _session(mode, [listen] if listen else [], [connect] if connect else [])
    pub = s.declare_publisher(PONG_KEY, congestion_control=zenoh.CongestionControl.BLOCK)

    def on_ping(sample) -> None:
        if work:
            _busy(work)
        pub.put(sample.payload)
    s.declare_subscriber(PING_KEY, on_ping)
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes stdin
    s.close()


def ping_pong(mode: str, via_router: bool, work_us: float = 0.0) -> dict[str, float]:
    """Median and p99 round trip in µs. With ``work_us`` > 0 each side busy-works that
    long per message (the pong before answering, the ping before the next ping), like
    the sim and agent nodes, and the pong's work is subtracted: what is left is the
    transport, including any cost of waking a process whose CPU went idle meanwhile."""
    import zenoh

    router = None
    ep = free_endpoint()
    if via_router:
        from uavris_common.bus import open_router

        router = open_router(ep)
        child_args, mine = (mode, "", ep), ([], [ep])
    else:
        child_args, mine = (mode, ep, ""), ([], [ep])
    child = subprocess.Popen([sys.executable, __file__, "--pong", *child_args, str(work_us)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        s = _session(mode if via_router else "peer", *mine)
        got: queue.Queue = queue.Queue()
        s.declare_subscriber(PONG_KEY, lambda sample: got.put(None))
        pub = s.declare_publisher(PING_KEY, congestion_control=zenoh.CongestionControl.BLOCK)
        payload = bytes(64)
        # Declarations propagate asynchronously: ping until the first pong comes back.
        deadline = time.monotonic() + 10
        while True:
            pub.put(payload)
            try:
                got.get(timeout=0.05)
                break
            except queue.Empty:
                if time.monotonic() > deadline:
                    raise RuntimeError("no pong") from None
        while not got.empty():
            got.get()
        rtts = []
        for i in range(ROUNDTRIPS + 200):
            t0 = time.perf_counter()
            pub.put(payload)
            got.get(timeout=5)
            if i >= 200:  # warm-up
                rtts.append(time.perf_counter() - t0 - work_us * 1e-6)
            if work_us:
                _busy(work_us)
        s.close()
    finally:
        child.stdin.close()
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            child.kill()
        if router is not None:
            router.close()
    us = np.asarray(rtts) * 1e6
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "roundtrips": ROUNDTRIPS, "work_us_per_side": work_us}


# --- lockstep loop ---------------------------------------------------------------------


ALGO = "random"  # --algo
AGENT_THREADS = 1  # --threads: torch's threads in the agent node and in-process alike


def _scenario():
    """``small`` with the settings ``ALGO`` runs with (as the gateway adds them)."""
    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import load_scenario

    base = load_scenario("small")
    return load_scenario("small", algo_scenario_overrides(ALGO, base=base) or None)


def _request(num_envs: int, episodes: int, run_id: str, telemetry: bool):
    from uavris_common.control import RunRequest

    return RunRequest(run_id=run_id, scenario=_scenario().model_dump(mode="json"),
                      algorithm=ALGO, episodes=episodes, seed=0, num_envs=num_envs,
                      log_episodes=False, telemetry_every=1 if telemetry else 0,
                      checkpoint_every=10_000)


def in_process(b: int, episodes: int) -> float:
    from uavris_agent.learner import AgentRun
    from uavris_agent.train import drive
    from uavris_sim.runner import SimRun

    sim = SimRun(_scenario(), b, 0, episodes)
    agent = AgentRun(sim.spec(), ALGO, {}, 0)
    t0 = time.perf_counter()
    drive(sim, agent, sim.start())
    return b * episodes * sim.spec()["episode_length"] / (time.perf_counter() - t0)


class Twin:
    """Router, ``uavris sim`` and ``uavris agent`` as separate processes.

    ``pythonpath``: where the processes import uavris from (default: as this process
    does; bench_transport_ab.py starts another tree's). ``peers``: the nodes are peers
    with a direct link, as ``uavris up`` starts them (``launcher.peer_env``), else
    clients of the router (the topology before it)."""

    def __init__(self, pythonpath: str | None = None, peers: bool = True,
                 label: str = "bench"):
        from uavris_common.bus import ZenohBus
        from uavris_common.control import RunController
        from uavris_common.launcher import Child, peer_env, wait_port
        from uavris_common.settings import Settings

        ep = free_endpoint()
        host, port = ep.split("/")[1].rsplit(":", 1)
        self.tmp = Path(tempfile.mkdtemp(prefix=f"uavris-{label}-"))
        env = {**os.environ, "UAVRIS_DATA_DIR": str(self.tmp), "UAVRIS_ZENOH_MODE": "client",
               "UAVRIS_ZENOH_CONNECT": ep, "UAVRIS_ZENOH_LISTEN": "",
               "UAVRIS_LOG_LEVEL": "WARNING"}
        if pythonpath is not None:
            env["PYTHONPATH"] = pythonpath
        py = [sys.executable, "-m", "uavris_common.cli"]
        self.children = [Child("router", [*py, "router", "--listen", ep], env,
                               self.tmp / "router.log")]
        wait_port(host, int(port), self.children[0], 15)
        for kind in ("sim", "agent"):
            extra = ["--threads", str(AGENT_THREADS)] if kind == "agent" else []
            self.children.append(Child(kind, [*py, kind, "--node-id", f"{label}-{kind}", *extra],
                                       peer_env(env) if peers else env,
                                       self.tmp / f"{kind}.log"))
        self.bus = ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[ep]))
        self.ctl = RunController(self.bus, telemetry=False)  # like the gateway: Status only
        self.ctl.wait_for_nodes(1, 1, 60)
        self.runs = 0

    def loop(self, b: int, episodes: int, telemetry: bool) -> float:
        self.runs += 1
        run_id = f"bench-{self.runs}"
        self.ctl.start_run(_request(b, episodes, run_id, telemetry))
        outcome = self.ctl.wait_run(run_id, 300)
        if outcome.state != "completed":
            raise RuntimeError(f"B={b}: {outcome.state}: {outcome.reason}")
        return float(outcome.statuses["sim"].metrics["run_env_steps_per_s"])

    def close(self):
        from uavris_common.launcher import stop_children

        self.ctl.close()
        self.bus.close()
        stop_children(self.children, 5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer episodes, one repeat")
    parser.add_argument("--repeats", type=int, default=3,
                        help="interleaved repeats of every figure (default 3)")
    parser.add_argument("--pong", nargs=4, help=argparse.SUPPRESS)
    parser.add_argument("--algo", default="random",
                        help="the agent's algorithm in the lockstep loops (default random)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads of the agent, in the node and in-process "
                             "(default 1, the node's default)")
    parser.add_argument("--sizes", default="1,64,1024",
                        help="batch sizes of the lockstep loops (default 1,64,1024)")
    args = parser.parse_args()
    global ALGO, AGENT_THREADS
    ALGO, AGENT_THREADS = args.algo, args.threads
    import torch

    torch.set_num_threads(args.threads)
    if args.pong:
        pong_main(*args.pong)
        return
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    scale, repeats = (0.3, 1) if args.quick else (1.0, args.repeats)
    configs = [(b, n) for b, n in [(1, max(5, int(100 * scale))), (64, max(5, int(40 * scale))),
                                   (1024, max(3, int(15 * scale)))]
               if str(b) in args.sizes.split(",")]
    t0 = time.perf_counter()
    rtt_router = ping_pong("client", via_router=True)
    rtt_peer = ping_pong("peer", via_router=False)
    rtt_work = ping_pong("peer", via_router=False, work_us=WORK_US)
    names = ["in_process", "zenoh", "zenoh_no_telemetry"]
    runs: dict[str, dict[int, list[float]]] = {n: {b: [] for b, _ in configs} for n in names}
    twin = Twin()
    try:
        # Interleaved and repeated: the machine is shared, its load drifts.
        for _ in range(repeats):
            for b, episodes in configs:
                for name in names:
                    if name == "in_process":
                        runs[name][b].append(in_process(b, episodes))
                    else:
                        runs[name][b].append(twin.loop(b, episodes, name == "zenoh"))
    finally:
        twin.close()
    best = {n: {b: max(v) for b, v in per_b.items()} for n, per_b in runs.items()}

    def paired(fn, b: int, name: str = "zenoh") -> float:
        return float(np.median([fn(z, i) for z, i in zip(runs[name][b], runs["in_process"][b])]))

    def overhead_us(z: float, i: float) -> float:
        return (1 / z - 1 / i) * 1e6

    # The nodes exchange States and Actions over a direct peer link (launcher.peer_env):
    # the raw RTT of that path is the peer-to-peer one.
    rtt_us = rtt_peer["median_us"]
    inproc, z, znt = best["in_process"], best["zenoh"], best["zenoh_no_telemetry"]
    all_ratios: dict[str, float] = {}
    if 1 in inproc:
        all_ratios.update({
            "b1_step_us_zenoh": 1e6 / z[1],
            "b1_step_us_in_process": 1e6 / inproc[1],
            "b1_transport_overhead_us": overhead_us(z[1], inproc[1]),
            "b1_overhead_over_rtt": overhead_us(z[1], inproc[1]) / rtt_us,
            "b1_overhead_over_rtt_target": 1.5,
            "b1_no_telemetry_overhead_us": overhead_us(znt[1], inproc[1]),
            "b1_no_telemetry_overhead_over_rtt": overhead_us(znt[1], inproc[1]) / rtt_us,
            "b1_overhead_over_rtt_paired_median":
                paired(lambda a, b_: overhead_us(a, b_) / rtt_us, 1),
            "b1_no_telemetry_overhead_over_rtt_paired_median":
                paired(lambda a, b_: overhead_us(a, b_) / rtt_us, 1, "zenoh_no_telemetry"),
        })
    if 64 in inproc:
        all_ratios["b64_zenoh_over_in_process"] = z[64] / inproc[64]
    if 1024 in inproc:
        all_ratios.update({
            "b1024_zenoh_over_in_process": z[1024] / inproc[1024],
            "b1024_no_telemetry_over_in_process": znt[1024] / inproc[1024],
            "b1024_target": 0.8,
            "b1024_zenoh_over_in_process_paired_median": paired(lambda a, b_: a / b_, 1024),
            "b1024_no_telemetry_over_in_process_paired_median":
                paired(lambda a, b_: a / b_, 1024, "zenoh_no_telemetry"),
        })
    from uavris_agent.freshness import stamp  # the physics the loops ran on

    result = {
        "benchmark": "transport", **stamp(),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "platform": platform.platform()},
        "scenario": "small",
        "algo": ALGO,
        "agent_torch_threads": AGENT_THREADS,
        "raw_pubsub_rtt_via_router": rtt_router,
        "raw_pubsub_rtt_peer_to_peer": rtt_peer,
        "lockstep_env_steps_per_s": {name: {str(b): round(v, 1) for b, v in rates.items()}
                                     for name, rates in best.items()},
        "episodes": {str(b): n for b, n in configs},
        "repeats": repeats,
        # the same round trip when each side works WORK_US per message (work not counted)
        "pubsub_rtt_with_work_peer_to_peer": rtt_work,
        "ratios": all_ratios,
        "lockstep_env_steps_per_s_all_repeats": {
            name: {str(b): [round(v, 1) for v in vals] for b, vals in per_b.items()}
            for name, per_b in runs.items()},
        "wall_s": time.perf_counter() - t0,
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
