"""What one open dashboard costs a training run; printed as JSON.

The same set-up and measure as ``bench_api.py`` (whose ``Stack`` and ``Progress`` it
uses): router, sim, agent and gateway as separate processes on 127.0.0.1, one D-DQN
run, env-steps/s of each phase from the simulator's own Status. One headless Chromium
(Debian's ``/usr/bin/chromium``, driven by Playwright) is started before the first phase
and stays up; phases of ``--phase-s`` seconds alternate **idle** (the browser shows
``about:blank``) and **dashboard** (the browser shows the run's live page: its SSE
stream, the map redrawn from the telemetry, the curves and episode list refetched as
episodes finish), idle, dashboard, ... idle. Each phase starts ``--settle-s`` seconds
after the page was opened (or left): opening it is a one-off cost, not what an open
dashboard costs. Each dashboard phase is
compared with the mean of the idle phases on either side of it, so the drift of a
shared machine cancels. The browser runs at ``--browser-niceness`` (default 0: a
person's browser on the machine that trains, the worst case).

Usage: python benchmarks/bench_dashboard.py [--scenario paper-default] [--phase-s 10]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_api import Progress, Stack, _cpu_s, _wait  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def _children() -> dict[int, list[int]]:
    """parent pid -> child pids, from /proc."""
    out: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            out.setdefault(ppid, []).append(int(entry.name))
    return out


def _tree(root_pid: int) -> list[int]:
    """A process and all its descendants (Chromium forks its renderers and helpers)."""
    kids, out, todo = _children(), [], [root_pid]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += kids.get(pid, [])
    return out


def _browser_pid(profile: Path) -> int:
    """Chromium's main process: the one with our profile and no ``--type=``."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if f"--user-data-dir={profile}" in cmd and not any(a.startswith("--type=") for a in cmd):
            return int(entry.name)
    raise RuntimeError(f"no Chromium process with profile {profile}")


def _renice_tree(root_pid: int, niceness: int) -> None:
    for pid in _tree(root_pid):
        try:
            os.setpriority(os.PRIO_PROCESS, pid, niceness)
        except OSError:
            pass


def _tree_cpu_s(root_pid: int) -> float:
    return sum(c for c in (_cpu_s(pid) for pid in _tree(root_pid)) if c == c)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-default")
    p.add_argument("--algorithm", default="ddqn")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--phase-s", type=float, default=10.0)
    p.add_argument("--warmup-episodes", type=int, default=3)
    p.add_argument("--dashboard-phases", type=int, default=3,
                   help="dashboard phases, each between two idle phases (default 3)")
    p.add_argument("--browser-niceness", type=int, default=0)
    p.add_argument("--settle-s", type=float, default=3.0,
                   help="seconds after opening the page before a phase is measured")
    args = p.parse_args(argv)
    from playwright.sync_api import sync_playwright

    root = Path(tempfile.mkdtemp(prefix="bench-dashboard-"))
    stack = Stack(root, pin=False)
    progress = None
    try:
        stack.start()
        api_pid = next(c.proc.pid for c in stack.children if c.name == "api")
        slots = httpx.get(f"{stack.url}/scenarios/{args.scenario}").json()[
            "config"]["episode"]["length_slots"]
        r = httpx.post(f"{stack.url}/runs", timeout=30, json={
            "scenario": args.scenario, "algorithm": args.algorithm, "episodes": 100_000,
            "num_envs": args.num_envs, "seed": 0})
        r.raise_for_status()
        run_id = r.json()["id"]
        progress = Progress(stack.endpoint, run_id, slots, args.num_envs)
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(root / "chromium-profile"), executable_path=CHROMIUM, headless=True,
                args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 1000})
            page = ctx.new_page()
            page.goto("about:blank")
            browser_pid = _browser_pid(root / "chromium-profile")
            _wait(lambda: httpx.get(f"{stack.url}/runs/{run_id}").json()["progress"][
                "episode"] >= args.warmup_episodes, 240, "warm-up episodes", poll=0.2)
            phases = []
            for name in ["idle", "dashboard"] * args.dashboard_phases + ["idle"]:
                if name == "dashboard":
                    page.goto(f"{stack.url}/#/runs/{run_id}")
                _renice_tree(browser_pid, args.browser_niceness)
                # Opening the page (a new renderer process, the first fetches) is a
                # one-off ~2 CPU-s here: left out, the phase measures an open page.
                page.wait_for_timeout(args.settle_s * 1000)
                f0 = int(page.get_attribute("#map", "data-frames") or 0) \
                    if name == "dashboard" else 0
                api0, br0, t0 = _cpu_s(api_pid), _tree_cpu_s(browser_pid), time.time()
                page.wait_for_timeout(args.phase_s * 1000)
                t1 = time.time()
                frames = None
                if name == "dashboard":
                    frames = int(page.get_attribute("#map", "data-frames") or 0) - f0
                    page.goto("about:blank")
                rate = progress.rate(t0, t1)
                phases.append({
                    "phase": name, "env_steps_per_s": round(rate, 1) if rate else None,
                    "gateway_cpu_s": round(_cpu_s(api_pid) - api0, 2),
                    "browser_cpu_s": round(_tree_cpu_s(browser_pid) - br0, 2),
                    **({"map_frames_drawn": frames} if frames is not None else {})})
            ctx.close()
        rates = [ph["env_steps_per_s"] for ph in phases]
        per_phase = [round(1 - rates[i] / statistics.mean((rates[i - 1], rates[i + 1])), 3)
                     for i in range(1, len(rates) - 1, 2)
                     if rates[i] and rates[i - 1] and rates[i + 1]]
        idle = [r for ph, r in zip(phases, rates) if ph["phase"] == "idle" and r]
        dash = [r for ph, r in zip(phases, rates) if ph["phase"] == "dashboard" and r]
        result = {
            "benchmark": "dashboard",
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                        "platform": platform.platform(),
                        "browser_niceness": args.browser_niceness,
                        "gateway_niceness": os.getpriority(os.PRIO_PROCESS, api_pid)},
            "run": {"scenario": args.scenario, "algorithm": args.algorithm,
                    "num_envs": args.num_envs, "episode_slots": slots,
                    "phase_s": args.phase_s},
            "phases": phases,
            "idle_env_steps_per_s": round(statistics.mean(idle), 1) if idle else None,
            "dashboard_env_steps_per_s": round(statistics.mean(dash), 1) if dash else None,
            "slowdown_fraction_per_dashboard_phase": per_phase,
            "slowdown_fraction_median": round(statistics.median(per_phase), 3)
            if per_phase else None,
        }
        httpx.post(f"{stack.url}/runs/{run_id}/stop", timeout=30)
        print(json.dumps(result, indent=2))
        return 0
    except BaseException:
        print(f"bench_dashboard: failed; logs in {root / 'logs'}", file=sys.stderr)
        root = None
        raise
    finally:
        if progress is not None:
            progress.close()
        stack.close()
        if root is not None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
