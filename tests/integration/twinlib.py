"""Helpers of the integration tests: real processes: router, sim and agent nodes on 127.0.0.1.

Every test gets its own free port and data folder; multicast scouting is off (the
settings always turn it off); every process is killed in the fixture's finally.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from pathlib import Path

from uavris_common.bus import ZenohBus
from uavris_common.config import load_scenario
from uavris_common.control import RunController, RunRequest
from uavris_common.launcher import Child, peer_env, wait_port
from uavris_common.settings import Settings

SMALL = load_scenario("small").model_dump(mode="json")
# Learning starts within the first episode so the tests cover real D-DQN updates.
DDQN_OPTIONS = {"learning_starts": 64, "batch_size": 32}


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def wait_for(pred, timeout: float, what: str, poll: float = 0.02):
    """Poll ``pred`` until true; AssertionError after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


class Twin:
    """A router and nodes as separate OS processes, plus a controller in this process."""

    def __init__(self, tmp_path: Path):
        self.endpoint = free_endpoint()
        self.data_dir = tmp_path / "data"
        self.logs = tmp_path / "logs"
        self.env = {**os.environ, "UAVRIS_DATA_DIR": str(self.data_dir),
                    "UAVRIS_ZENOH_MODE": "client", "UAVRIS_ZENOH_CONNECT": self.endpoint,
                    "UAVRIS_ZENOH_LISTEN": "", "UAVRIS_LOG_LEVEL": "INFO",
                    "PYTHONUNBUFFERED": "1"}
        self.children: dict[str, Child] = {}
        self.bus: ZenohBus | None = None
        self.ctl: RunController | None = None
        self._restarts = 0

    def spawn(self, name: str, *args: str, env: dict[str, str] | None = None) -> Child:
        self._restarts += 1
        child = Child(name, [sys.executable, "-m", "uavris_common.cli", *args],
                      self.env if env is None else env,
                      self.logs / f"{name}-{self._restarts}.log")
        self.children[name] = child
        return child

    def start_router(self) -> None:
        router = self.spawn("router", "router", "--listen", self.endpoint)
        host, port = self.endpoint.split("/")[1].rsplit(":", 1)
        wait_port(host, int(port), router, 15)
        self.bus = ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[self.endpoint]))
        self.ctl = RunController(self.bus)

    def start_node(self, kind: str, node_id: str, max_runs: int = 1) -> Child:
        """A node as ``uavris up`` starts it: a peer with its own loopback port."""
        return self.spawn(node_id, kind, "--node-id", node_id, "--max-runs", str(max_runs),
                          env=peer_env(self.env))

    def wait_nodes(self, *node_ids: str, timeout: float = 45) -> None:
        def ready():
            for name in node_ids:
                child = self.children[name]
                if not child.alive:
                    raise AssertionError(f"{name} exited:\n{child.tail(30)}")
            answering = {r.node_id for r in self.ctl.nodes()}
            return set(node_ids) <= answering
        wait_for(ready, timeout, f"nodes {node_ids}", poll=0.1)

    def kill(self, name: str) -> None:
        self.children[name].kill()

    def close(self) -> None:
        try:
            if self.ctl is not None:
                self.ctl.close()
            if self.bus is not None:
                self.bus.close()
        finally:
            for child in self.children.values():
                child.kill()
                child.wait(5)

    def logs_tail(self) -> str:
        return "\n".join(f"--- {name}\n{c.tail(20)}" for name, c in self.children.items())


def small_request(run_id: str, **kw) -> RunRequest:
    fields = dict(run_id=run_id, scenario=SMALL, algorithm="ddqn", episodes=4, seed=7,
                  num_envs=4, options=DDQN_OPTIONS, checkpoint_every=2, log_envs=4)
    fields.update(kw)
    return RunRequest(**fields)
