"""Transport cost of the networked twin, printed as JSON (one run, same machine state).

Figures:
- raw Zenoh pub/sub ping-pong between two processes (64 B, client sessions through an
  embedded router on 127.0.0.1 = the twin's topology; and peer to peer): median and
  p99 round-trip time;
- the lockstep loop over Zenoh: router + ``uavris sim`` + ``uavris agent`` as separate
  processes, algorithm ``random`` (no learning), no MCAP files, telemetry on, scenario
  ``small``: env-steps/s at B = 1, 64, 1024 (the sim's ``run_env_steps_per_s``:
  resets and end-of-episode acks included, handshake excluded);
- the same loop in-process (``SimRun`` + ``AgentRun`` joined by ``train.drive``);
- ratios: at B = 1 the transport overhead per step (1/zenoh - 1/in-process) over the
  raw RTT through the router (target <= 1.5), at B = 1024 zenoh / in-process
  (target >= 0.8).

Usage: python benchmarks/bench_transport.py [--quick]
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


def pong_main(mode: str, listen: str, connect: str) -> None:
    """Child process: echo every ping back (from the callback: the rawest path)."""
    import zenoh

    s = _session(mode, [listen] if listen else [], [connect] if connect else [])
    pub = s.declare_publisher(PONG_KEY, congestion_control=zenoh.CongestionControl.BLOCK)
    s.declare_subscriber(PING_KEY, lambda sample: pub.put(sample.payload))
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes stdin
    s.close()


def ping_pong(mode: str, via_router: bool) -> dict[str, float]:
    import zenoh

    router = None
    ep = free_endpoint()
    if via_router:
        from uavris_common.bus import open_router

        router = open_router(ep)
        child_args, mine = (mode, "", ep), ([], [ep])
    else:
        child_args, mine = (mode, ep, ""), ([], [ep])
    child = subprocess.Popen([sys.executable, __file__, "--pong", *child_args],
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
                rtts.append(time.perf_counter() - t0)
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
            "roundtrips": ROUNDTRIPS}


# --- lockstep loop ---------------------------------------------------------------------


def _request(num_envs: int, episodes: int, run_id: str):
    from uavris_common.config import load_scenario
    from uavris_common.control import RunRequest

    return RunRequest(run_id=run_id, scenario=load_scenario("small").model_dump(mode="json"),
                      algorithm="random", episodes=episodes, seed=0, num_envs=num_envs,
                      log_episodes=False, telemetry_every=1, checkpoint_every=10_000)


def loop_over_zenoh(configs: list[tuple[int, int]]) -> dict[int, float]:
    from uavris_common.bus import ZenohBus
    from uavris_common.control import RunController
    from uavris_common.launcher import Child, stop_children, wait_port
    from uavris_common.settings import Settings

    ep = free_endpoint()
    host, port = ep.split("/")[1].rsplit(":", 1)
    tmp = Path(tempfile.mkdtemp(prefix="uavris-bench-"))
    env = {**os.environ, "UAVRIS_DATA_DIR": str(tmp), "UAVRIS_ZENOH_MODE": "client",
           "UAVRIS_ZENOH_CONNECT": ep, "UAVRIS_ZENOH_LISTEN": "", "UAVRIS_LOG_LEVEL": "WARNING"}
    py = [sys.executable, "-m", "uavris_common.cli"]
    children = [Child("router", [*py, "router", "--listen", ep], env, tmp / "router.log")]
    out: dict[int, float] = {}
    try:
        wait_port(host, int(port), children[0], 15)
        children.append(Child("sim", [*py, "sim", "--node-id", "bench-sim"], env,
                              tmp / "sim.log"))
        children.append(Child("agent", [*py, "agent", "--node-id", "bench-agent"], env,
                              tmp / "agent.log"))
        with ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[ep])) as bus, \
                RunController(bus) as ctl:
            ctl.wait_for_nodes(1, 1, 60)
            for b, episodes in configs:
                run_id = f"bench-b{b}"
                ctl.start_run(_request(b, episodes, run_id))
                outcome = ctl.wait_run(run_id, 300)
                if outcome.state != "completed":
                    raise RuntimeError(f"B={b}: {outcome.state}: {outcome.reason}")
                out[b] = float(outcome.statuses["sim"].metrics["run_env_steps_per_s"])
    finally:
        stop_children(children, 5)
    return out


def loop_in_process(configs: list[tuple[int, int]]) -> dict[int, float]:
    from uavris_agent.learner import AgentRun
    from uavris_agent.train import drive
    from uavris_sim.runner import SimRun

    out = {}
    for b, episodes in configs:
        sim = SimRun("small", b, 0, episodes)
        agent = AgentRun(sim.spec(), "random", {}, 0)
        t0 = time.perf_counter()
        drive(sim, agent, sim.start())
        dt = time.perf_counter() - t0
        out[b] = b * episodes * sim.spec()["episode_length"] / dt
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer episodes")
    parser.add_argument("--pong", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong:
        pong_main(*args.pong)
        return
    scale = 0.3 if args.quick else 1.0
    configs = [(1, max(5, int(250 * scale))), (64, max(5, int(100 * scale))),
               (1024, max(3, int(40 * scale)))]
    t0 = time.perf_counter()
    rtt_router = ping_pong("client", via_router=True)
    rtt_peer = ping_pong("peer", via_router=False)
    inproc = loop_in_process(configs)
    zenoh_sps = loop_over_zenoh(configs)
    overhead_us = (1 / zenoh_sps[1] - 1 / inproc[1]) * 1e6
    result = {
        "benchmark": "transport",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "platform": platform.platform()},
        "scenario": "small",
        "raw_pubsub_rtt_via_router": rtt_router,
        "raw_pubsub_rtt_peer_to_peer": rtt_peer,
        "lockstep_env_steps_per_s": {
            "zenoh": {str(b): round(v, 1) for b, v in zenoh_sps.items()},
            "in_process": {str(b): round(v, 1) for b, v in inproc.items()},
        },
        "episodes": {str(b): n for b, n in configs},
        "ratios": {
            "b1_step_us_zenoh": 1e6 / zenoh_sps[1],
            "b1_step_us_in_process": 1e6 / inproc[1],
            "b1_transport_overhead_us": overhead_us,
            "b1_overhead_over_rtt": overhead_us / rtt_router["median_us"],
            "b1_overhead_over_rtt_target": 1.5,
            "b64_zenoh_over_in_process": zenoh_sps[64] / inproc[64],
            "b1024_zenoh_over_in_process": zenoh_sps[1024] / inproc[1024],
            "b1024_target": 0.8,
        },
        "wall_s": time.perf_counter() - t0,
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
