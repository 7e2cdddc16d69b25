"""Gateway latency under load, and what that load costs a training run; printed as JSON.

Starts a router, a sim node, an agent node and the gateway as separate processes on
127.0.0.1 (free ports, multicast scouting off), starts one D-DQN training run, warms it
up, then alternates phases of ``--phase-s`` seconds: idle, load, idle, ... idle
(``--load-phases`` load phases; with ``--burn`` each is followed by idle and a control
phase that runs a plain busy loop instead of the clients).
In a load phase ``--clients`` concurrent clients each loop over
``GET /runs/{id}`` and ``GET /runs/{id}/episodes`` (at most ``--max-requests`` in all);
p50/p99 latency and requests/s per endpoint are reported. The clients are raw
keep-alive HTTP/1.1 connections (asyncio streams) in a child process at niceness
``--client-niceness``, so the measuring process itself stays unloaded.

Training throughput of a phase: env-steps/s from the simulator's own Status messages
(subscribed to on Zenoh): ``(episode * slots + step) * num_envs`` against the node's
``wall_time_s``, first and last sample of the phase. ``slowdown_fraction`` compares the
load phases with the idle phases around them.

``--pin`` puts router, sim and agent on CPU 0 and gateway and load clients on CPU 1
(``sched_setaffinity``), to tell what the gateway does to the run apart from plain CPU
contention on a small machine. Torch runs one thread per process (``OMP_NUM_THREADS=1``,
like ``uavris train``). Everything is torn down at the end (or on error).

Usage: python benchmarks/bench_api.py [--scenario paper-default] [--phase-s 10] [--pin]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from uavris_common import topics
from uavris_common.bus import ZenohBus
from uavris_common.launcher import Child, wait_port
from uavris_common.messages import MessageError, Status, decode_json
from uavris_common.settings import Settings


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(pred, timeout: float, what: str, poll: float = 0.1):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(poll)
    raise RuntimeError(f"timed out after {timeout:g} s waiting for {what}")


class Stack:
    def __init__(self, root: Path, pin: bool):
        self.pin = pin and hasattr(os, "sched_setaffinity") and (os.cpu_count() or 1) >= 2
        router_port, api_port = _free_port(), _free_port()
        self.root = root
        self.endpoint = f"tcp/127.0.0.1:{router_port}"
        self.url = f"http://127.0.0.1:{api_port}"
        self.env = {**os.environ, "UAVRIS_DATA_DIR": str(root / "data"),
                    "UAVRIS_ZENOH_MODE": "client", "UAVRIS_ZENOH_CONNECT": self.endpoint,
                    "UAVRIS_ZENOH_LISTEN": "", "UAVRIS_LOG_LEVEL": "WARNING",
                    "UAVRIS_API_PORT": str(api_port), "PYTHONUNBUFFERED": "1",
                    "OMP_NUM_THREADS": "1"}
        self.children: list[Child] = []

    def spawn(self, name: str, *args: str) -> Child:
        child = Child(name, [sys.executable, "-m", "uavris_common.cli", *args], self.env,
                      self.root / "logs" / f"{name}.log")
        if self.pin:
            os.sched_setaffinity(child.proc.pid, {1} if name == "api" else {0})
        self.children.append(child)
        return child

    def start(self) -> None:
        router = self.spawn("router", "router", "--listen", self.endpoint)
        wait_port("127.0.0.1", int(self.endpoint.rsplit(":", 1)[1]), router, 15)
        self.spawn("sim", "sim", "--node-id", "sim-bench")
        self.spawn("agent", "agent", "--node-id", "agent-bench")
        api = self.spawn("api", "api")

        def ready():
            if not api.alive:
                raise RuntimeError(f"api exited:\n{api.tail(30)}")
            try:
                nodes = httpx.get(f"{self.url}/health", timeout=1).json()["nodes"]
            except (httpx.HTTPError, ValueError, KeyError):
                return False
            return {n["node_id"] for n in nodes} >= {"sim-bench", "agent-bench"}
        _wait(ready, 90, "gateway and nodes")

    def close(self) -> None:
        for child in reversed(self.children):
            child.kill()
            child.wait(5)


class Progress:
    """The sim's Status of one run, as (receive time, env steps done, node wall time).

    Samples are time-stamped in the subscription callback (a zenoh thread), so they are
    right even while the main thread is busy generating load.
    """

    def __init__(self, endpoint: str, run_id: str, slots: int, num_envs: int):
        self.bus = ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[endpoint]))
        self.slots, self.num_envs = slots, num_envs
        self.samples: list[tuple[float, int, float]] = []  # list.append is atomic
        self.sub = self.bus.subscribe(topics.status(run_id), self._on_status)

    def _on_status(self, _key: str, payload: bytes) -> None:
        try:
            msg = decode_json(payload, Status)
        except MessageError:
            return
        if msg.node_kind == "sim" and msg.state == "running":
            steps = (msg.episode * self.slots + msg.step) * self.num_envs
            self.samples.append((time.time(), steps, msg.wall_time_s))

    def rate(self, t0: float, t1: float) -> float | None:
        inside = [s for s in list(self.samples) if t0 <= s[0] <= t1]
        if len(inside) < 2 or inside[-1][2] <= inside[0][2]:
            return None
        return (inside[-1][1] - inside[0][1]) / (inside[-1][2] - inside[0][2])

    def close(self) -> None:
        self.sub.close()
        self.bus.close()


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


async def _get(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, path: str) -> int:
    """One keep-alive HTTP/1.1 GET; returns the status code (the body is read and dropped).

    A client this thin (~0.1-0.2 ms CPU per request, httpx takes ~5 ms) keeps the load
    generator from being the main consumer of a small machine's CPU."""
    writer.write(f"GET {path} HTTP/1.1\r\nHost: bench\r\n\r\n".encode())
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    status = int(lines[0].split(b" ", 2)[1])
    length = next((int(line.split(b":", 1)[1]) for line in lines[1:]
                   if line[:15].lower() == b"content-length:"), None)
    if length is None:
        raise ConnectionError(f"no Content-Length in the answer to {path}")
    await reader.readexactly(length)
    return status


async def _load(url: str, run_id: str, clients: int, duration_s: float,
                max_requests: int) -> dict:
    host, port = url.removeprefix("http://").rsplit(":", 1)
    paths = {"run": f"/runs/{run_id}", "episodes": f"/runs/{run_id}/episodes"}
    lat: dict[str, list[float]] = {k: [] for k in paths}
    errors = {"count": 0}
    budget = {"left": max_requests}
    deadline = time.perf_counter() + duration_s

    async def worker(i: int) -> None:
        n = i
        conn = None
        while time.perf_counter() < deadline and budget["left"] > 0:
            budget["left"] -= 1
            name = "run" if n % 2 == 0 else "episodes"
            n += 1
            t = time.perf_counter()
            try:
                if conn is None:
                    conn = await asyncio.open_connection(host, int(port))
                ok = await asyncio.wait_for(_get(*conn, paths[name]), 10.0) == 200
            except (OSError, asyncio.IncompleteReadError, asyncio.TimeoutError,
                    ConnectionError, ValueError):
                ok = False
                if conn is not None:
                    conn[1].close()
                conn = None
            if ok:
                lat[name].append(time.perf_counter() - t)
            else:
                errors["count"] += 1
        if conn is not None:
            conn[1].close()

    t0 = time.perf_counter()
    await asyncio.gather(*(worker(i) for i in range(clients)))
    elapsed = time.perf_counter() - t0
    out = {"clients": clients, "duration_s": round(elapsed, 2), "errors": errors["count"]}
    for name, values in lat.items():
        key = "GET /runs/{id}" if name == "run" else "GET /runs/{id}/episodes"
        out[key] = {"requests": len(values),
                    "requests_per_s": round(len(values) / elapsed, 1),
                    "p50_ms": round(1e3 * _pct(values, 0.50), 2),
                    "p99_ms": round(1e3 * _pct(values, 0.99), 2)}
    out["total_requests_per_s"] = round(sum(len(v) for v in lat.values()) / elapsed, 1)
    return out


def _burn(duration_s: float, niceness: int) -> None:
    """A busy loop in a child process for ``duration_s`` (the control phase)."""
    code = (f"import os, time; os.setpriority(os.PRIO_PROCESS, 0, {niceness})\n"
            f"end = time.perf_counter() + {duration_s}\n"
            "while time.perf_counter() < end: pass")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=duration_s + 30)


def _load_in_child(url: str, run_id: str, args) -> dict:
    """One load phase in a child process at the clients' niceness: the measuring process
    (its Zenoh subscriber time-stamps the run's progress) stays idle and unloaded."""
    cmd = [sys.executable, __file__, "--load-child", url, run_id, str(args.clients),
           str(args.phase_s), str(args.max_requests), str(args.client_niceness)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True,
                         timeout=args.phase_s + 60)
    return json.loads(out.stdout)


def _load_child(url: str, run_id: str, clients: str, duration_s: str, max_requests: str,
                niceness: str) -> int:
    os.setpriority(os.PRIO_PROCESS, 0, max(int(niceness), os.getpriority(os.PRIO_PROCESS, 0)))
    cpu0 = time.process_time()
    out = asyncio.run(_load(url, run_id, int(clients), float(duration_s), int(max_requests)))
    out["client_cpu_s"] = time.process_time() - cpu0
    print(json.dumps(out))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--load-child"]:
        return _load_child(*argv[1:])
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-default")
    p.add_argument("--algorithm", default="ddqn")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--phase-s", type=float, default=10.0)
    p.add_argument("--warmup-episodes", type=int, default=3)
    p.add_argument("--max-requests", type=int, default=200_000)
    p.add_argument("--load-phases", type=int, default=2,
                   help="load phases, each between two idle phases (default 2)")
    p.add_argument("--burn", action="store_true",
                   help="also run control phases: a busy loop on one core instead of the "
                   "clients, to tell the gateway's cost from the machine's")
    p.add_argument("--api-niceness", type=int, default=None,
                   help="UAVRIS_API_NICENESS of the gateway (default: its setting, 10)")
    p.add_argument("--client-niceness", type=int, default=19,
                   help="niceness of the load clients (default 19: they stand in for "
                   "dashboards on other machines, not for work of this one)")
    p.add_argument("--pin", action="store_true", help="training on CPU 0, gateway and "
                   "clients on CPU 1")
    args = p.parse_args(argv)

    root = Path(tempfile.mkdtemp(prefix="bench-api-"))
    stack = Stack(root, args.pin)
    if args.api_niceness is not None:
        stack.env["UAVRIS_API_NICENESS"] = str(args.api_niceness)
    progress = None
    try:
        stack.start()
        if stack.pin:
            os.sched_setaffinity(0, {1})  # the load clients
        api_pid = next(c.proc.pid for c in stack.children if c.name == "api")
        api_niceness = os.getpriority(os.PRIO_PROCESS, api_pid)
        slots = httpx.get(f"{stack.url}/scenarios/{args.scenario}").json()[
            "config"]["episode"]["length_slots"]
        r = httpx.post(f"{stack.url}/runs", timeout=30, json={
            "scenario": args.scenario, "algorithm": args.algorithm, "episodes": 100_000,
            "num_envs": args.num_envs, "seed": 0})
        r.raise_for_status()
        run_id = r.json()["id"]
        progress = Progress(stack.endpoint, run_id, slots, args.num_envs)
        # Warm-up: the replay buffer fills and learning starts before anything is timed.
        _wait(lambda: httpx.get(f"{stack.url}/runs/{run_id}").json()["progress"]["episode"]
              >= args.warmup_episodes, 180, "warm-up episodes", poll=0.2)

        phases = []
        loads = []
        kinds = ["load", "burn"] if args.burn else ["load"]
        for name in [x for _ in range(args.load_phases) for k in kinds
                     for x in ("idle", k)] + ["idle"]:
            t0 = time.time()
            if name == "load":
                cpu0 = _cpu_s(api_pid)
                ld = _load_in_child(stack.url, run_id, args)
                n = sum(ld[k]["requests"] for k in ("GET /runs/{id}", "GET /runs/{id}/episodes"))
                ld["gateway_cpu_ms_per_request"] = round(1e3 * (_cpu_s(api_pid) - cpu0)
                                                         / max(n, 1), 2)
                ld["client_cpu_ms_per_request"] = round(1e3 * ld.pop("client_cpu_s")
                                                        / max(n, 1), 2)
                loads.append(ld)
            elif name == "burn":
                _burn(args.phase_s, args.client_niceness)
            else:
                time.sleep(args.phase_s)
            rate = progress.rate(t0, time.time())
            phases.append({"phase": name, "env_steps_per_s": round(rate, 1) if rate else None})
        idle = [ph["env_steps_per_s"] for ph in phases
                if ph["phase"] == "idle" and ph["env_steps_per_s"]]
        loaded = [ph["env_steps_per_s"] for ph in phases
                  if ph["phase"] == "load" and ph["env_steps_per_s"]]
        base = statistics.mean(idle) if idle else None
        under = statistics.mean(loaded) if loaded else None
        # Each load phase against the mean of the idle phases on either side of it: the
        # background load of a shared machine drifts, and neighbours see the same drift.
        rates = [ph["env_steps_per_s"] for ph in phases]

        def per_kind(kind: str) -> list[float]:
            return [round(1 - rates[i] / statistics.mean((rates[i - 1], rates[i + 1])), 3)
                    for i in range(1, len(rates) - 1, 2)
                    if phases[i]["phase"] == kind and rates[i] and rates[i - 1]
                    and rates[i + 1]]
        per_phase = per_kind("load")
        per_burn = per_kind("burn")
        result = {
            "benchmark": "api",
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                        "platform": platform.platform(), "pinned": stack.pin,
                        "gateway_niceness": api_niceness,
                        "client_niceness": args.client_niceness},
            "run": {"scenario": args.scenario, "algorithm": args.algorithm,
                    "num_envs": args.num_envs, "episode_slots": slots},
            "load": _merge_loads(loads),
            "training": {"phases": phases,
                         "idle_env_steps_per_s": round(base, 1) if base else None,
                         "load_env_steps_per_s": round(under, 1) if under else None,
                         "slowdown_fraction": round(1 - under / base, 3)
                         if base and under else None,
                         "slowdown_fraction_per_load_phase": per_phase,
                         "slowdown_fraction_median": round(statistics.median(per_phase), 3)
                         if per_phase else None,
                         "target_slowdown_fraction": 0.10,
                         # The control: a plain busy loop (one process, the clients'
                         # niceness) instead of the HTTP load: what any work on the
                         # other core costs the run on this machine.
                         "burn_slowdown_fraction_per_phase": per_burn,
                         "burn_slowdown_fraction_median": round(statistics.median(per_burn), 3)
                         if per_burn else None},
        }
        httpx.post(f"{stack.url}/runs/{run_id}/stop", timeout=30)
        print(json.dumps(result, indent=2))
        return 0
    except BaseException:
        print(f"bench_api: failed; logs in {root / 'logs'}", file=sys.stderr)
        root = None  # keep the folder for a look
        raise
    finally:
        if progress is not None:
            progress.close()
        stack.close()
        if root is not None:
            shutil.rmtree(root, ignore_errors=True)


def _merge_loads(loads: list[dict]) -> dict:
    """One figure per endpoint over all load phases (latencies are kept per phase too)."""
    out = {"clients": loads[0]["clients"], "phases": loads}
    for key in ("GET /runs/{id}", "GET /runs/{id}/episodes"):
        out[key] = {"requests": sum(ld[key]["requests"] for ld in loads),
                    "requests_per_s": round(statistics.mean(ld[key]["requests_per_s"]
                                                            for ld in loads), 1),
                    "p50_ms": round(statistics.mean(ld[key]["p50_ms"] for ld in loads), 2),
                    "p99_ms": round(max(ld[key]["p99_ms"] for ld in loads), 2)}
    out["errors"] = sum(ld["errors"] for ld in loads)
    for key in ("gateway_cpu_ms_per_request", "client_cpu_ms_per_request"):
        out[key] = round(statistics.mean(ld[key] for ld in loads), 2)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
