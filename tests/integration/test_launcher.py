"""``uavris up`` and ``uavris run`` as a user runs them (real processes)."""

import os
import re
import signal
import subprocess
import sys

import pytest

from uavris_common.episode_log import read_episode
from uavris_common.settings import episode_path, episodes_dir, list_episodes, runs_dir

from twinlib import free_endpoint, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]

UAVRIS = [sys.executable, "-m", "uavris_common.cli"]


def env_for(tmp_path, endpoint=None):
    env = {**os.environ, "UAVRIS_DATA_DIR": str(tmp_path / "data"), "PYTHONUNBUFFERED": "1"}
    if endpoint:
        env.update(UAVRIS_ZENOH_MODE="client", UAVRIS_ZENOH_CONNECT=endpoint,
                   UAVRIS_ZENOH_LISTEN="")
    return env


def child_pids(stderr_text):
    return [int(p) for p in re.findall(r"\(pid (\d+)\)", stderr_text)]


def gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie of an already-exited child counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] == "Z"
    except OSError:
        return True


def test_up_runs_the_default_flow_and_leaves_nothing_behind(tmp_path):
    ep = free_endpoint()
    proc = subprocess.run(
        [*UAVRIS, "up", "--router", ep, "--scenario", "small", "--episodes", "2",
         "--num-envs", "2", "--no-api", "--no-progress", "--exit-when-done"],
        env=env_for(tmp_path), capture_output=True, text=True, timeout=80)
    assert proc.returncode == 0, proc.stderr
    assert "completed" in proc.stdout
    (run,) = [p.name for p in runs_dir(tmp_path / "data").iterdir()]
    assert list_episodes(tmp_path / "data", run) == [0, 1]
    pids = child_pids(proc.stderr)
    assert len(pids) == 3  # router, sim, agent
    assert all(gone(pid) for pid in pids)


def test_up_sigterm_stops_children_cleanly_with_finished_episodes_intact(tmp_path):
    ep = free_endpoint()
    data = tmp_path / "data"
    proc = subprocess.Popen(
        [*UAVRIS, "up", "--router", ep, "--scenario", "small", "--episodes", "500",
         "--num-envs", "2", "--no-api", "--no-progress", "--exit-when-done"],
        env=env_for(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def two_episodes_done():
            runs = list(runs_dir(data).iterdir()) if runs_dir(data).is_dir() else []
            return runs and len(list_episodes(data, runs[0].name)) >= 2 and runs[0].name
        run = wait_for(two_episodes_done, 60, "two finished episodes")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    pids = child_pids(err)
    assert len(pids) == 3 and all(gone(pid) for pid in pids)
    finished = list_episodes(data, run)
    assert len(finished) >= 2
    for n in finished:
        assert read_episode(episode_path(data, run, n)).message_counts["/state"] == 21
    parts = list(episodes_dir(data, run).glob("*.part"))
    assert len(parts) <= 1  # at most the episode that was interrupted


def test_run_reports_success_and_failure_with_exit_codes(twin, tmp_path):
    env = env_for(tmp_path, twin.endpoint)
    common = ["--scenario", "small", "--episodes", "1", "--num-envs", "2", "--no-progress"]
    # no nodes yet: a clear message, non-zero
    proc = subprocess.run([*UAVRIS, "run", *common, "--algo", "random", "--wait-nodes", "1"],
                          env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 3 and "sim" in proc.stderr and "agent" in proc.stderr
    twin.start_node("sim", "s1")
    twin.start_node("agent", "a1")
    twin.wait_nodes("s1", "a1")
    proc = subprocess.run([*UAVRIS, "run", *common, "--algo", "ddqn", "--run-id", "cli-ok"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "run cli-ok completed" in proc.stdout
    proc = subprocess.run([*UAVRIS, "run", *common, "--algo", "alphazero"],
                          env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode != 0 and "unknown algorithm 'alphazero'" in proc.stderr
    proc = subprocess.run([*UAVRIS, "run", *common, "--algo", "ddqn", "--opt", "bogus=1",
                           "--run-id", "cli-bad"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "bogus" in proc.stderr  # checked before any node
    proc = subprocess.run([*UAVRIS, "run", "--algo", "ddqn", "--episodes", "1",
                           "--scenario", "no-such-scenario"],
                          env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode != 0 and "scenario" in proc.stderr
