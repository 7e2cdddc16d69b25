"""Soak the whole twin for N minutes: memory of every process and disk use per episode.

Starts ``uavris up`` (router, sim node, agent node, gateway, each its own process, on
free ports of 127.0.0.1, a fresh data dir) with a run far longer than the soak, holds
one SSE client on ``/runs/{id}/events?telemetry_hz=5`` the whole time (as the
dashboard does), and every ``--sample-s`` seconds records, against the episodes done:

* the resident set (VmRSS) of every process of the twin;
* the data dir's size, and how much of it is episode files.

After ``--warmup`` of the time (replay buffers filling, caches, first compiles) the
growth per episode is the least-squares slope of each series against episodes done;
``kb_per_episode`` near 0 means flat. The disk projection for a run at the paper's
scale (``--project-episodes``, default 50,000) is the files the run's retention keeps
(``uavris_common.retention``) times the mean episode file, plus the slope of
everything else (metrics rows, the gateway's database) times the episodes.

Printed as one JSON object. Usage::

    python benchmarks/bench_soak.py [--minutes 5] [--scenario small] [--algo ddqn]
        [--set-run KEY=VALUE ...]   # e.g. log_every=10 keep_last=100 (the run's retention)

The twin is stopped (SIGINT, as Ctrl-C) at the end, or on error.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children(root_pid: int) -> dict[int, str]:
    """pid -> role (router/sim/agent/api/up) of the process tree under ``root_pid``."""
    parent: dict[int, int] = {}
    cmd: dict[int, list[str]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            parent[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            cmd[int(entry.name)] = (entry / "cmdline").read_bytes().decode(
                errors="replace").split("\0")
        except (OSError, ValueError, IndexError):
            continue
    tree, frontier = {root_pid}, [root_pid]
    while frontier:
        pid = frontier.pop()
        for child, ppid in parent.items():
            if ppid == pid and child not in tree:
                tree.add(child)
                frontier.append(child)
    roles = {}
    for pid in tree:
        args = cmd.get(pid, [])
        role = "up" if pid == root_pid else "other"
        for name in ("router", "sim", "agent", "api", "foxglove"):
            if name in args[1:4] or any(a.endswith(f"cli {name}") for a in args):
                role = name
        roles[pid] = role
    return roles


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def dir_bytes(root: Path) -> tuple[int, int, int]:
    """(all bytes, bytes of finished episode files, their count) under ``root``."""
    total = episodes = count = 0
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            try:
                size = os.stat(os.path.join(dirpath, name)).st_size
            except OSError:
                continue
            total += size
            if name.endswith(".mcap") and os.path.basename(dirpath) == "episodes":
                episodes += size
                count += 1
    return total, episodes, count


def slope(xs: list[float], ys: list[float]) -> float | None:
    """Least-squares slope of ys against xs (None with fewer than 3 points)."""
    if len(xs) < 3:
        return None
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0:
        return None
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx


def sse_client(url: str, stop: threading.Event, counts: dict) -> None:
    """Read the run's event stream until ``stop`` (reconnecting if it drops)."""
    while not stop.is_set():
        try:
            with httpx.stream("GET", url, timeout=httpx.Timeout(10.0, read=30.0)) as resp:
                for line in resp.iter_lines():
                    if line.startswith("event:"):
                        counts[line[6:].strip()] = counts.get(line[6:].strip(), 0) + 1
                    if stop.is_set():
                        return
        except httpx.HTTPError:
            time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--scenario", default="small")
    p.add_argument("--algo", default="ddqn")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--sample-s", type=float, default=5.0)
    p.add_argument("--warmup", type=float, default=0.3, help="fraction of the time left out")
    p.add_argument("--telemetry-hz", type=float, default=5.0)
    p.add_argument("--project-episodes", type=int, default=50_000)
    p.add_argument("--set-run", action="append", default=[], metavar="KEY=VALUE",
                   help="a RunCreate field of the soaked run, e.g. keep_last=100")
    p.add_argument("--keep-data", action="store_true", help="leave the data dir behind")
    args = p.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="uavris-soak-"))
    data_dir = tmp / "data"
    api_port, router = free_port(), f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "UAVRIS_DATA_DIR": str(data_dir), "UAVRIS_API_PORT": str(api_port),
           "UAVRIS_API_HOST": "127.0.0.1"}
    env.pop("UAVRIS_API_TOKEN", None)
    up = subprocess.Popen(
        [sys.executable, "-m", "uavris_common.cli", "up", "--no-run", "--no-progress",
         "--router", router], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{api_port}"
    stop = threading.Event()
    samples: list[dict] = []
    counts: dict[str, int] = {}
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if httpx.get(f"{base}/health", timeout=2).status_code == 200:
                    nodes = httpx.get(f"{base}/nodes", timeout=5).json()
                    kinds = {n.get("kind") for n in nodes.get("nodes", nodes)} \
                        if isinstance(nodes, (dict, list)) else set()
                    if {"sim", "agent"} <= kinds:
                        break
            except (httpx.HTTPError, ValueError):
                pass
            if up.poll() is not None or time.monotonic() > deadline:
                raise SystemExit("the twin did not come up (see its logs under "
                                 f"{data_dir / 'logs'})")
            time.sleep(1.0)
        body: dict = {"scenario": args.scenario, "algorithm": args.algo,
                      "episodes": 100_000, "num_envs": args.num_envs, "seed": 0}
        for item in args.set_run:
            key, _, value = item.partition("=")
            body[key] = json.loads(value)
        resp = httpx.post(f"{base}/runs", json=body, timeout=30)
        if resp.status_code >= 300:
            raise SystemExit(f"POST /runs: {resp.status_code} {resp.text}")
        run = resp.json()
        run_id = run["id"]
        knobs = run.get("knobs", {})
        retention = {k: knobs.get(k) for k in ("log_every", "keep_last", "keep_every")}
        threading.Thread(target=sse_client, daemon=True, args=(
            f"{base}/runs/{run_id}/events?telemetry_hz={args.telemetry_hz:g}", stop,
            counts)).start()
        t0 = time.monotonic()
        end = t0 + args.minutes * 60
        while time.monotonic() < end:
            time.sleep(args.sample_s)
            try:
                cur = httpx.get(f"{base}/runs/{run_id}", timeout=10).json()
            except (httpx.HTTPError, ValueError):
                continue
            if cur.get("status") in ("failed", "stopped", "completed"):
                raise SystemExit(f"the soaked run ended: {cur.get('status')} "
                                 f"{cur.get('reason')}")
            roles = _children(up.pid)
            rss: dict[str, int] = {}
            for pid, role in roles.items():
                kb = rss_kb(pid)
                if kb is not None:
                    rss[role] = rss.get(role, 0) + kb
            total, ep_bytes, ep_files = dir_bytes(data_dir)
            samples.append({"t_s": time.monotonic() - t0,
                            "episodes": int(cur["progress"]["episode"]),
                            "rss_kb": rss, "data_bytes": total,
                            "episode_bytes": ep_bytes, "episode_files": ep_files})
    finally:
        stop.set()
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(60)
            except subprocess.TimeoutExpired:
                up.kill()
        if not args.keep_data:
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)

    if not samples:
        raise SystemExit("no samples")
    warm = [s for s in samples if s["t_s"] >= args.warmup * args.minutes * 60] or samples
    xs = [float(s["episodes"]) for s in warm]
    per_process = {}
    for role in sorted({r for s in samples for r in s["rss_kb"]}):
        ys = [float(s["rss_kb"].get(role, 0)) for s in warm]
        k = slope(xs, ys)
        per_process[role] = {
            "rss_mb_first": round(samples[0]["rss_kb"].get(role, 0) / 1024, 1),
            "rss_mb_after_warmup": round(ys[0] / 1024, 1),
            "rss_mb_last": round(ys[-1] / 1024, 1),
            "kb_per_episode": None if k is None else round(k, 3),
        }
    last = samples[-1]
    other = [float(s["data_bytes"] - s["episode_bytes"]) for s in warm]
    other_per_ep = slope(xs, other) or 0.0
    mean_file = last["episode_bytes"] / last["episode_files"] if last["episode_files"] else 0.0
    try:
        from uavris_common.retention import EpisodeRetention
    except ImportError:  # code from before retention: every episode is kept
        policy = None
        kept = args.project_episodes
    else:  # the run's fields over the sim node's settings (the twin got this env)
        from uavris_common.settings import Settings
        node = Settings()
        defaults = {"log_every": node.episode_log_every, "keep_last": node.episode_keep_last,
                    "keep_every": node.episode_keep_every}
        policy = EpisodeRetention(**{k: defaults[k] if v is None else v
                                     for k, v in retention.items()})
        kept = policy.kept_count(args.project_episodes)
    projected = kept * mean_file + other_per_ep * args.project_episodes
    print(json.dumps({
        "benchmark": "soak", "scenario": args.scenario, "algo": args.algo,
        "num_envs": args.num_envs, "minutes": args.minutes, "warmup_fraction": args.warmup,
        "episodes": last["episodes"], "samples": len(samples), "sse_events": counts,
        "retention": retention if policy is None else {
            "log_every": policy.log_every, "keep_last": policy.keep_last,
            "keep_every": policy.keep_every},
        "per_process": per_process,
        "disk": {
            "data_mb": round(last["data_bytes"] / 2**20, 2),
            "episode_files": last["episode_files"],
            "mean_episode_file_kb": round(mean_file / 1024, 1),
            "kb_per_episode_all": round((slope(xs, [float(s["data_bytes"]) for s in warm])
                                         or 0.0) / 1024, 3),
            "kb_per_episode_besides_episode_files": round(other_per_ep / 1024, 3),
            f"projected_mb_at_{args.project_episodes}_episodes": round(projected / 2**20, 1),
            "files_kept_at_projection": kept,
        },
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
    }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
