"""``uavris up`` and ``uavris run`` as a user runs them (real processes)."""

import os
import re
import signal
import socket
import subprocess
import sys
import threading

import httpx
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
    assert proc.returncode == 0, err  # a requested stop is a clean exit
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


# --- restart, parent death, crash recovery (issue #12) ----------------------------------


def free_port():
    return int(free_endpoint().rsplit(":", 1)[1])


class Up:
    """``uavris up --no-run`` as a user starts it, its stderr read line by line. Every
    instance is stopped, and its children killed, when the test ends (``_cleanup``)."""

    started: list = []

    def __init__(self, tmp_path, router, api_port=None, extra=()):
        env = env_for(tmp_path)
        self.data_dir = env["UAVRIS_DATA_DIR"]
        args = [*UAVRIS, "up", "--router", router, "--no-run", "--no-progress", *extra]
        if api_port is None:
            args.append("--no-api")
        else:
            env["UAVRIS_API_PORT"] = str(api_port)
        self.proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        self.lines = []
        # A thread reads stderr: a select() on the pipe misses lines already buffered.
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        Up.started.append(self)

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line)

    def read_until(self, needle, timeout=60):
        try:
            return wait_for(lambda: next((ln for ln in list(self.lines) if needle in ln), None),
                            timeout, f"{needle!r} from uavris up")
        except AssertionError as exc:
            raise AssertionError(f"{exc}; it said:\n{''.join(self.lines)}") from None

    def pids(self):
        return {name: int(pid) for name, pid in
                re.findall(r"(\w+) \(pid (\d+)\)", self.read_until("twin up:"))}

    def finish(self, timeout=60):
        try:
            self.proc.wait(timeout)
            self._reader.join(10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def _plain_bind_fails(port):
    """The old free-port check: a bind without SO_REUSEADDR."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


@pytest.fixture(autouse=True)
def _cleanup():
    yield
    for up in Up.started:
        if up.proc.poll() is None:
            up.proc.terminate()
            try:
                up.proc.wait(30)
            except subprocess.TimeoutExpired:
                up.proc.kill()
        for pid in (int(p) for p in re.findall(r"\(pid (\d+)", "".join(up.lines))):
            if not gone(pid) and _ours(pid, up.data_dir):
                os.kill(pid, signal.SIGKILL)
    Up.started.clear()


def _ours(pid, data_dir):
    """Whether ``pid`` is still a process of that twin (pids get reused)."""
    try:
        with open(f"/proc/{pid}/environ", "rb") as f:
            return f"UAVRIS_DATA_DIR={data_dir}".encode() in f.read().split(b"\0")
    except OSError:
        return False


def test_up_starts_again_at_once_while_its_router_port_is_in_time_wait(tmp_path):
    router, api_port = free_endpoint(), free_port()
    first = Up(tmp_path, router, api_port)
    pids = first.pids()
    first.read_until("twin running")
    # A router that dies holding its links leaves them in TIME-WAIT on its own port
    # for a minute (a stop in order does not: the clients close first).
    os.kill(pids["router"], signal.SIGKILL)
    first.read_until("router restarted")  # the twin stays up (restarted, not stopped)
    first.proc.send_signal(signal.SIGINT)  # Ctrl-C
    assert first.finish() == 0, "".join(first.lines)  # a clean stop is not a failure
    assert _plain_bind_fails(int(router.rsplit(":", 1)[1])), "no TIME-WAIT: test is moot"
    again = Up(tmp_path, router, api_port)
    try:
        again.read_until("twin running")
        assert not any("in use" in line for line in again.lines)
    finally:
        again.proc.send_signal(signal.SIGTERM)
        assert again.finish() == 0


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM, signal.SIGKILL])
def test_no_child_outlives_the_launcher(tmp_path, sig):
    up = Up(tmp_path, free_endpoint(), free_port())
    pids = up.pids()
    assert set(pids) == {"router", "sim", "agent", "api"}
    up.read_until("twin running")
    up.proc.send_signal(sig)
    code = up.finish()
    if sig != signal.SIGKILL:
        assert code == 0, "".join(up.lines)
    wait_for(lambda: all(gone(p) for p in pids.values()), 30,
             f"every child of the launcher gone after {sig.name}: {pids}")


def test_a_crashed_node_is_restarted_the_gateway_stays_up_and_the_run_resumes(tmp_path):
    api_port = free_port()
    url = f"http://127.0.0.1:{api_port}"
    router = free_endpoint()
    up = Up(tmp_path, router, api_port)
    try:
        pids = up.pids()
        up.read_until("twin running")
        run = httpx.post(f"{url}/runs", json={
            "scenario": "small", "algorithm": "ddqn", "episodes": 12, "num_envs": 2,
            "checkpoint_every": 2, "options": {"learning_starts": 16, "batch_size": 8}},
            timeout=30).json()
        rid = run["id"]
        wait_for(lambda: httpx.get(f"{url}/runs/{rid}").json()["progress"]["episode"] >= 2,
                 60, "two episodes of the run")
        os.kill(pids["sim"], signal.SIGKILL)
        line = up.read_until("restarting it in")
        assert line.startswith("uavris up: sim") and "SIGKILL" in line
        failed = wait_for(lambda: (r := httpx.get(f"{url}/runs/{rid}").json())["status"]
                          == "failed" and r, 15, "the run failed")
        assert "sim" in failed["reason"]
        restarted = up.read_until("sim restarted")
        new_pid = int(re.search(r"pid (\d+)", restarted).group(1))
        assert new_pid != pids["sim"] and not gone(new_pid)
        # the gateway never went away, and sees the new sim
        assert not gone(pids["api"])
        wait_for(lambda: {(n["kind"], n["node_id"]) for n in
                          httpx.get(f"{url}/health").json()["nodes"]} >=
                 {("sim", "sim-local"), ("agent", "agent-local")}, 60,
                 "both nodes back in /health")
        # resumed from the command line: the gateway's record follows (item 7)
        resume = subprocess.run([*UAVRIS, "run", "--resume", "--run-id", rid,
                                 "--no-progress"], env=env_for(tmp_path, router),
                                capture_output=True, text=True, timeout=120)
        assert resume.returncode == 0, resume.stderr
        done = wait_for(lambda: (r := httpx.get(f"{url}/runs/{rid}").json())["status"]
                        == "completed" and r, 30, "the resumed run completed in the gateway")
        assert done["progress"]["episode"] == 12 and done["reason"] is None
        rows = httpx.get(f"{url}/runs/{rid}/metrics").json()["rows"]
        assert [r["episode"] for r in rows] == list(range(12))
        assert len(httpx.get(f"{url}/runs/{rid}/episodes").json()["episodes"]) == 12
    finally:
        up.proc.send_signal(signal.SIGTERM)
        assert up.finish() == 0, "".join(up.lines)


def test_up_with_workers_starts_that_many_labelled_pairs(tmp_path):
    """``uavris up --workers 2``: two sim/agent pairs labelled host ``local``, pairs
    ``local-0`` and ``local-1``; SIGTERM stops every child."""
    from uavris_common.control import RunController, node_label
    from uavris_common.settings import Settings

    ep = free_endpoint()
    errfile = tmp_path / "up.err"
    with open(errfile, "w") as err_out:
        proc = subprocess.Popen(
            [*UAVRIS, "up", "--workers", "2", "--router", ep, "--scenario", "small",
             "--episodes", "2", "--num-envs", "2", "--no-api", "--no-progress", "--no-run"],
            env=env_for(tmp_path), stdout=subprocess.DEVNULL, stderr=err_out, text=True)
    bus = ctl = None
    try:
        from uavris_common.control import open_bus

        bus = open_bus(Settings(zenoh_mode="client", zenoh_connect=[ep]), retry_s=30)
        ctl = RunController(bus)
        wait_for(lambda: len(ctl.nodes()) == 4, 60, "four nodes", poll=0.2)
        replies = ctl.nodes()
        assert {(r.node_kind, r.node_id) for r in replies} == {
            (k, f"{k}-local-{i}") for k in ("sim", "agent") for i in (0, 1)}
        assert {node_label(r, "host") for r in replies} == {"local"}
        assert {node_label(r, "pair") for r in replies} == {"local-0", "local-1"}
        # the launcher has seen them too (it names its children then)
        wait_for(lambda: "twin running" in errfile.read_text(), 60, "uavris up ready")
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=40)
        err = errfile.read_text()
    finally:
        if ctl is not None:
            ctl.close()
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    pids = child_pids(err)
    assert len(pids) == 5 and all(gone(pid) for pid in pids)  # router + 4 nodes
