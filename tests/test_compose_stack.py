"""docker-compose.yml for real: build the three images, start the stack with podman, use it.

With no Docker engine and no image registry here, the stack runs under podman
(podman-compose) with docker-compose.offline.yml, which swaps only the router image, on a
local Debian base image that scripts/podman_setup.sh builds (docs/docker.md). Everything a
user touches goes through the published ports, from the host: the REST gateway on
127.0.0.1:8000 and the router on 127.0.0.1:7447 (a Zenoh client, multicast scouting off).

The tests run in order on one stack (module fixture) and the last one takes it down.
Without a usable podman the module is skipped, saying why; under CI (CI=true, where
.ci/run has set podman up) that is a failure instead, so a broken set-up cannot pass as a
skip. Marked slow; a cold build takes minutes (docs/docker.md has the numbers).
"""

from __future__ import annotations

import io
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from ipaddress import ip_address, ip_network
from pathlib import Path

import httpx
import pytest
from mcap.reader import make_reader

from uavris_common import topics
from uavris_common.messages import Telemetry, decode_json
from uavris_common.settings import Settings, episode_path, run_dir

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]

ROOT = Path(__file__).resolve().parent.parent
PROJECT = "uavris-twin-test"  # not the compose file's own name: a user's stack is left alone
FILES = ("docker-compose.yml", "docker-compose.offline.yml")
SERVICES = ("router", "sim", "agent", "api")
API = "http://127.0.0.1:8000"
ROUTER = "tcp/127.0.0.1:7447"
NETWORK = f"{PROJECT}_default"
VOLUME = f"{PROJECT}_uavris-data"
POD = f"pod_{PROJECT}"
PROJECT_LABEL = f"label=io.podman.compose.project={PROJECT}"

EPISODE_SLOTS = 8
NUM_ENVS = 2
RUN = {"scenario": "compose-small", "algorithm": "ddqn", "seed": 3, "num_envs": NUM_ENVS,
       "options": {"learning_starts": 16, "batch_size": 8}, "log_envs": NUM_ENVS}


# --- helpers ---------------------------------------------------------------------------


def wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.2, context=lambda: ""):
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}\n"
                                 f"{context()}")
        time.sleep(poll_s)


def podman(*args: str, check: bool = True, timeout_s: float = 120) -> str:
    proc = subprocess.run(["podman", *args], capture_output=True, text=True,
                          timeout=timeout_s)
    if check and proc.returncode != 0:
        raise AssertionError(f"podman {shlex.join(args)} failed ({proc.returncode}):\n"
                             f"{proc.stderr[-2000:]}")
    return proc.stdout


def compose_cmd(*args: str, podman_args: tuple[str, ...] = ()) -> list[str]:
    """podman-compose on both files. ``podman_args`` go to `podman build` (`=` form: they
    start with '-', which argparse would take for an option)."""
    exe = Path(sys.executable).with_name("podman-compose")
    cmd = [str(exe) if exe.exists() else "podman-compose", "-p", PROJECT]
    for name in FILES:
        cmd += ["-f", str(ROOT / name)]
    if podman_args:
        cmd.append("--podman-build-args=" + shlex.join(podman_args))
    return cmd + list(args)


def run_logged(cmd: list[str], log: Path, timeout_s: float) -> None:
    with open(log, "ab") as out:
        out.write(f"$ {shlex.join(cmd)}\n".encode())
        out.flush()
        proc = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                              timeout=timeout_s)
    if proc.returncode != 0:
        tail = "\n".join(log.read_text(errors="replace").splitlines()[-40:])
        raise AssertionError(f"{shlex.join(cmd[:6])} ... failed ({proc.returncode}):\n{tail}")


def containers() -> dict[str, dict]:
    """This project's containers by service: podman inspect output."""
    ids = podman("ps", "-aq", "--filter", PROJECT_LABEL).split()
    if not ids:
        return {}
    out = {}
    for info in json.loads(podman("inspect", *ids)):
        out[info["Config"]["Labels"]["com.docker.compose.service"]] = info
    return out


def healthcheck(name: str) -> bool:
    """Run a container's own healthcheck once. Podman runs healthchecks from systemd
    timers, and there is no systemd here: the test runs them, as the timers would."""
    return subprocess.run(["podman", "healthcheck", "run", name], capture_output=True,
                          timeout=30).returncode == 0


def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def cannot_run(reason: str):
    if os.environ.get("CI") == "true":
        pytest.fail(f"compose stack cannot run in CI: {reason}")
    pytest.skip(reason)


def base_image() -> str:
    """The local base image, if podman is ready (scripts/podman_setup.sh --check)."""
    if shutil.which("podman") is None:
        cannot_run("podman is not installed: scripts/podman_setup.sh (as root) sets it up; "
                   ".ci/run runs it")
    proc = subprocess.run([str(ROOT / "scripts" / "podman_setup.sh"), "--check"],
                          capture_output=True, text=True, timeout=300)
    if proc.returncode == 3:
        cannot_run(proc.stderr.strip().splitlines()[-1])
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()[-1]


def build_args(base: str) -> tuple[list[str], list[str]]:
    """(`--build-arg`s, `podman build` mounts) for this machine.

    torch: the agent image's default is PyTorch's CPU index. Where pip finds the pinned
    torch's CPU wheel in a local folder (pip's find-links, as on this machine, which
    reaches PyPI but not that index), the build takes it from there instead.
    Certificates: pip in the build trusts the host's bundle (a TLS proxy's CA, here)."""
    args = [f"BASE_IMAGE={base}"]
    mounts: list[str] = []
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    torch_pin = next(d for d in pyproject["project"]["optional-dependencies"]["agent"]
                     if d.startswith("torch=="))
    version = torch_pin.removeprefix("torch==")
    config = subprocess.run([sys.executable, "-m", "pip", "config", "list"],
                            capture_output=True, text=True).stdout
    links = os.environ.get("PIP_FIND_LINKS", "").split()
    links += [x for v in re.findall(r"find-links='([^']*)'", config) for x in v.split()]
    for folder in dict.fromkeys(links):
        if Path(folder).is_dir() and list(Path(folder).glob(f"torch-{version}+cpu-cp311-*.whl")):
            args += ["PIP_EXTRA_INDEX_URL=", f"PIP_FIND_LINKS={folder}"]
            mounts += ["-v", f"{folder}:{folder}:ro"]
            break
    bundle = Path("/etc/ssl/certs/ca-certificates.crt")
    if bundle.is_file():
        mounts += ["-v", f"{bundle}:{bundle}:ro"]
    return args, mounts


def bring_down(log: Path) -> None:
    subprocess.run(compose_cmd("down", "-v", "-t", "5"), stdout=open(log, "ab"),
                   stderr=subprocess.STDOUT, cwd=ROOT, timeout=180)


class Stack:
    def __init__(self, log: Path):
        self.log = log
        self.health_runs: dict[str, int] = {}

    def api(self, method: str, path: str, **kw) -> httpx.Response:
        return httpx.request(method, API + path, timeout=kw.pop("timeout", 15), **kw)

    def run(self, rid: str) -> dict:
        return self.api("GET", f"/runs/{rid}").json()

    def node_ids(self) -> set[str]:
        return {n["node_id"] for n in self.api("GET", "/health").json()["nodes"]}

    def logs(self) -> str:
        parts = []
        for service, info in containers().items():
            out = subprocess.run(["podman", "logs", "--tail", "25", info["Name"]],
                                 capture_output=True, text=True)
            parts.append(f"--- {service} ({info['State']['Status']})\n{out.stdout}{out.stderr}")
        return "\n".join(parts)

    def wait_healthy(self, services, timeout_s: float, up: subprocess.Popen | None = None):
        """Until every service's container runs and passes its own healthcheck."""
        pending = set(services)

        def step():
            found = containers()
            for service in sorted(pending):
                info = found.get(service)
                if info and info["State"]["Status"] == "running" and healthcheck(info["Name"]):
                    pending.discard(service)
            if up is not None and up.poll() not in (None, 0):
                raise AssertionError(f"podman-compose up failed ({up.returncode}); see {self.log}")
            return not pending and (up is None or up.poll() == 0)
        wait_for(step, timeout_s, f"healthy {sorted(pending)}", poll_s=1.0, context=self.logs)

    def wait_run_end(self, rid: str, timeout_s: float) -> dict:
        return wait_for(lambda: (r := self.run(rid))["status"] not in ("queued", "running")
                        and r, timeout_s, f"run {rid} to end", poll_s=0.5, context=self.logs)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    base = base_image()
    log = tmp_path_factory.mktemp("compose") / "compose.log"
    bring_down(log)  # what an interrupted earlier run may have left
    for port in (8000, 7447):
        assert not port_open(port), (f"127.0.0.1:{port} is in use (a twin or another stack "
                                     f"running?): the compose stack publishes it")
    args, mounts = build_args(base)
    t0 = time.monotonic()
    # One image at a time. Built in parallel (podman-compose's default), the three share
    # their first layers, made at the same moment; the next build after such a cold one
    # was seen to rebuild the api and agent dependency layers (minutes) instead of reusing.
    for service in ("sim", "agent", "api"):
        cmd = compose_cmd("build", *[x for a in args for x in ("--build-arg", a)], service,
                          podman_args=tuple(mounts))
        run_logged(cmd, log, timeout_s=1800)
    print(f"\ncompose build: {time.monotonic() - t0:.0f} s")
    s = Stack(log)
    try:
        t0 = time.monotonic()
        with open(log, "ab") as out:
            up = subprocess.Popen(compose_cmd("up", "-d"), stdout=out, stderr=subprocess.STDOUT,
                                  cwd=ROOT)
        try:
            s.wait_healthy(SERVICES, 300, up)
        finally:
            if up.poll() is None:
                up.kill()
        print(f"compose up to healthy: {time.monotonic() - t0:.0f} s")
        wait_for(lambda: s.node_ids() >= {"sim-1", "agent-1"}, 60, "both nodes at the gateway",
                 context=s.logs)
        r = s.api("POST", "/scenarios", json={
            "name": "compose-small", "base": "small",
            "overrides": {"episode.length_slots": EPISODE_SLOTS}})
        assert r.status_code == 201, r.text
        yield s
    except BaseException:
        print(s.logs())
        raise
    finally:
        bring_down(log)


# --- the stack -------------------------------------------------------------------------


def test_every_service_is_healthy_on_the_network_the_stack_made(stack):
    found = containers()
    assert set(found) == set(SERVICES)
    subnets = [ip_network(s["subnet"]) for s in
               json.loads(podman("network", "inspect", NETWORK))[0]["subnets"]]
    for service, info in found.items():
        assert info["State"]["Status"] == "running", service
        assert info["State"]["Health"]["Status"] == "healthy", service
        # the compose service names are what the peers dial (tcp/router:7447, tcp/sim:7448)
        nets = info["NetworkSettings"]["Networks"]
        assert list(nets) == [NETWORK], (service, list(nets))
        assert service in nets[NETWORK]["Aliases"]
        address = ip_address(nets[NETWORK]["IPAddress"])
        assert any(address in net for net in subnets), (service, address, subnets)
        # published ports are on the host's loopback only
        for bindings in (info["NetworkSettings"]["Ports"] or {}).values():
            assert all(b["HostIp"] == "127.0.0.1" for b in bindings or []), (service, bindings)
    assert found["router"]["Config"]["Cmd"][:2] == ["uavris", "router"]  # the override's
    assert found["api"]["Config"]["User"] == "uavris"


def test_run_over_rest_writes_mcap_to_the_volume_and_streams_telemetry_on_7447(stack):
    from uavris_common.bus import ZenohBus

    samples: list[Telemetry] = []
    lock = threading.Lock()

    def on_telemetry(key: str, payload: bytes) -> None:
        with lock:
            samples.append(decode_json(payload, Telemetry))

    # A Zenoh client on the router's published port, multicast scouting off (Settings).
    bus = ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[ROUTER], zenoh_listen=[]))
    try:
        bus.subscribe(topics.RUNS_ALL_TELEMETRY, on_telemetry)
        r = stack.api("POST", "/runs", json={**RUN, "episodes": 3})
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        run = stack.wait_run_end(rid, 240)
        assert run["status"] == "completed", run
        assert (run["sim_node"], run["agent_node"]) == ("sim-1", "agent-1")
        wait_for(lambda: any(t.run_id == rid for t in samples), 10, "telemetry on 7447")
    finally:
        bus.close()
    with lock:
        mine = [t for t in samples if t.run_id == rid]
    assert {t.episode for t in mine} <= {0, 1, 2}
    assert all(len(t.uav_position_m) == NUM_ENVS for t in mine)

    # The episodes are files in the shared volume, and the gateway serves those files.
    data = Path(podman("volume", "inspect", VOLUME, "--format", "{{.Mountpoint}}").strip())
    eps = stack.api("GET", f"/runs/{rid}/episodes").json()["episodes"]
    assert [e["index"] for e in eps] == [0, 1, 2]
    assert sorted(p.name for p in (run_dir(data, rid) / "episodes").iterdir()) == \
        [episode_path(data, rid, i).name for i in (0, 1, 2)]  # no .part left
    for e in eps:
        body = stack.api("GET", f"/runs/{rid}/episodes/{e['index']}").content
        assert body == episode_path(data, rid, e["index"]).read_bytes()
        assert len(body) == e["bytes"]
    summary = make_reader(io.BytesIO(body)).get_summary()
    counts = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()}
    assert set(counts) == {"/state", "/action", "/telemetry", "/scene"}
    assert counts["/action"] == EPISODE_SLOTS  # one action a step


def test_killed_sim_requeues_the_run_and_its_restart_resumes_it(stack):
    before = containers()
    api_started = before["api"]["State"]["StartedAt"]
    sim_restarts = before["sim"]["RestartCount"]
    rid = stack.api("POST", "/runs", json={**RUN, "episodes": 400}).json()["id"]
    wait_for(lambda: (r := stack.run(rid))["status"] == "running"
             and r["progress"]["episode"] >= 1, 120, "the run under way", context=stack.logs)
    # SIGKILL to the container's process from the host: a crash, no cleanup of any kind.
    # (`podman kill` would count as stopped by the user, and `restart: unless-stopped`
    # would leave the container down.)
    os.kill(before["sim"]["State"]["Pid"], signal.SIGKILL)

    # The gateway puts the run back in the queue (UAVRIS_REQUEUE_LOST=3 in the compose
    # file; docs/fleet.md), naming the lost sim, and stays up.
    run = wait_for(lambda: (r := stack.run(rid))["knobs"].get("resume") and r, 60,
                   "the run requeued", context=stack.logs)
    assert run["status"] in ("queued", "running"), run
    assert stack.api("GET", "/health").status_code == 200
    assert containers()["api"]["State"]["StartedAt"] == api_started  # the gateway stayed up

    # The compose file's restart policy brings the sim back; it resumes the run.
    wait_for(lambda: containers()["sim"]["RestartCount"] > sim_restarts, 60,
             "the sim container restarted", context=stack.logs)
    stack.wait_healthy(["sim"], 120)
    wait_for(lambda: "sim-1" in stack.node_ids(), 60, "the restarted sim at the gateway")
    run = wait_for(lambda: (r := stack.run(rid))["status"] == "running"
                   and r["sim_node"] == "sim-1" and r["progress"]["episode"] >= 1 and r,
                   120, "the run resumed by the restarted sim", context=stack.logs)
    assert run["reason"] is None or "sim" in run["reason"], run
    assert stack.api("POST", f"/runs/{rid}/stop").status_code == 200
    assert stack.wait_run_end(rid, 60)["status"] == "stopped"
    # and it takes the next run
    r = stack.api("POST", "/runs", json={**RUN, "episodes": 2})
    assert r.status_code == 201, r.text
    run = stack.wait_run_end(r.json()["id"], 240)
    assert run["status"] == "completed", run
    assert run["sim_node"] == "sim-1"


def test_compose_down_leaves_nothing_running(stack):
    pids = [info["State"]["Pid"] for info in containers().values()]
    assert all(pids)
    run_logged(compose_cmd("down", "-v", "-t", "20"), stack.log, timeout_s=180)
    assert podman("ps", "-aq", "--filter", PROJECT_LABEL).split() == []
    for kind, name in (("pod", POD), ("network", NETWORK), ("volume", VOLUME)):
        assert subprocess.run(["podman", kind, "exists", name]).returncode == 1, (kind, name)
    assert not [pid for pid in pids if pid_alive(pid)]
    assert not port_open(8000) and not port_open(7447)
