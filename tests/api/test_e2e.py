"""End to end: a real uvicorn gateway process with a real router, sim and agent node.

Everything on 127.0.0.1 with free ports and multicast scouting off; every process is
killed in the fixture's ``finally``. Marked slow (``-m "not slow"`` skips it).
"""

from __future__ import annotations

import io
import json
import os
import socket
import sys
import time
from pathlib import Path

import httpx
import pytest
from mcap.reader import make_reader
from uavris_common.launcher import Child, wait_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(170)]

RUN = {"scenario": "e2e-small", "algorithm": "ddqn", "seed": 3, "num_envs": 2,
       "options": {"learning_starts": 16, "batch_size": 8}, "log_envs": 2}
EPISODE_SLOTS = 8


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout: float, what: str, poll: float = 0.05):
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


class Stack:
    """Router, sim, agent and gateway as OS processes sharing one data folder."""

    def __init__(self, root: Path):
        self.root = root
        router_port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{router_port}"
        self.api_port = free_port()
        self.url = f"http://127.0.0.1:{self.api_port}"
        self.env = {**os.environ, "UAVRIS_DATA_DIR": str(root / "data"),
                    "UAVRIS_ZENOH_MODE": "client", "UAVRIS_ZENOH_CONNECT": self.endpoint,
                    "UAVRIS_ZENOH_LISTEN": "", "UAVRIS_LOG_LEVEL": "INFO",
                    "UAVRIS_API_PORT": str(self.api_port), "PYTHONUNBUFFERED": "1"}
        self.children: dict[str, Child] = {}
        self._n = 0

    def spawn(self, name: str, *args: str) -> Child:
        self._n += 1
        child = Child(name, [sys.executable, "-m", "uavris_common.cli", *args], self.env,
                      self.root / "logs" / f"{name}-{self._n}.log")
        self.children[name] = child
        return child

    def start(self) -> None:
        router = self.spawn("router", "router", "--listen", self.endpoint)
        wait_port("127.0.0.1", int(self.endpoint.rsplit(":", 1)[1]), router, 15)
        self.spawn("sim", "sim", "--node-id", "sim-e2e")
        self.spawn("agent", "agent", "--node-id", "agent-e2e")
        self.start_api()
        wait_for(lambda: {n["node_id"] for n in self.health()["nodes"]} >=
                 {"sim-e2e", "agent-e2e"}, 60, "both nodes seen by the gateway", poll=0.2)

    def start_api(self) -> None:
        api = self.spawn("api", "api")

        def up():
            if not api.alive:
                raise AssertionError(f"api exited:\n{api.tail(30)}")
            try:
                return httpx.get(f"{self.url}/health", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False
        wait_for(up, 30, "gateway /health", poll=0.1)

    def health(self) -> dict:
        return httpx.get(f"{self.url}/health", timeout=5).json()

    def run(self, rid: str) -> dict:
        return httpx.get(f"{self.url}/runs/{rid}", timeout=5).json()

    def close(self) -> None:
        for child in self.children.values():
            child.kill()
            child.wait(5)

    def logs(self) -> str:
        return "\n".join(f"--- {n}\n{c.tail(25)}" for n, c in self.children.items())


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = Stack(tmp_path_factory.mktemp("e2e"))
    try:
        s.start()
        r = httpx.post(f"{s.url}/scenarios", timeout=10, json={
            "name": "e2e-small", "base": "small",
            "overrides": {"episode.length_slots": EPISODE_SLOTS}})
        assert r.status_code == 201, r.text
        yield s
    except BaseException:
        print(s.logs())
        raise
    finally:
        s.close()


def sse_events(url: str, timeout: float):
    """(event, data) pairs of an SSE stream until ``end`` (or the timeout)."""
    out = []
    deadline = time.monotonic() + timeout
    with httpx.stream("GET", url, timeout=httpx.Timeout(timeout, read=10)) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        name, data = None, []
        for line in r.iter_lines():
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                data.append(line[6:])
            elif line == "" and name is not None:
                out.append((name, json.loads("\n".join(data))))
                if name == "end":
                    return out
                name, data = None, []
            if time.monotonic() > deadline:
                break
    raise AssertionError(f"no end event within {timeout} s; got {[n for n, _ in out][-20:]}")


def test_run_follow_events_and_download_episode(stack):
    r = httpx.post(f"{stack.url}/runs", json={**RUN, "episodes": 3}, timeout=15)
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    assert r.json()["status"] in ("running", "queued")
    events = sse_events(f"{stack.url}/runs/{rid}/events", timeout=90)
    names = [n for n, _ in events]
    assert names[0] == "run" and names[-1] == "end", names[-10:]
    assert events[-1][1]["status"] == "completed", events[-1][1]
    assert "telemetry" in names and "status" in names
    tel = [d for n, d in events if n == "telemetry"]
    assert all(t["run_id"] == rid and len(t["uav_position_m"]) == 2 for t in tel)

    run = stack.run(rid)
    assert run["status"] == "completed" and run["progress"]["episode"] == 3
    assert (run["sim_node"], run["agent_node"]) == ("sim-e2e", "agent-e2e")
    rows = httpx.get(f"{stack.url}/runs/{rid}/metrics").json()["rows"]
    assert [row["episode"] for row in rows] == [0, 1, 2]
    assert all("reward" in row["metrics"] and "energy_j" in row["metrics"] for row in rows)

    eps = httpx.get(f"{stack.url}/runs/{rid}/episodes").json()["episodes"]
    assert [e["index"] for e in eps] == [0, 1, 2]
    assert all(e["steps"] == EPISODE_SLOTS and e["reward"] is not None for e in eps)
    d = httpx.get(f"{stack.url}/runs/{rid}/episodes/1", timeout=10)
    assert d.status_code == 200 and d.headers["content-type"] == "application/vnd.mcap"
    assert int(d.headers["content-length"]) == len(d.content) == eps[1]["bytes"]
    summary = make_reader(io.BytesIO(d.content)).get_summary()
    topics = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()}
    assert set(topics) == {"/state", "/action", "/telemetry", "/scene"}
    # One action per step; state, telemetry and scene also have the reset record.
    assert topics["/action"] == EPISODE_SLOTS
    assert topics["/state"] == topics["/telemetry"] == topics["/scene"] == EPISODE_SLOTS + 1
    s = httpx.get(f"{stack.url}/runs/{rid}/episodes/1/summary").json()
    assert s["message_counts"] == topics and s["steps"] == EPISODE_SLOTS
    assert s["metadata"]["episode"]["run_id"] == rid


def test_gateway_restart_mid_run(stack):
    rid = httpx.post(f"{stack.url}/runs", json={**RUN, "episodes": 400}, timeout=15).json()["id"]
    wait_for(lambda: stack.run(rid)["progress"]["episode"] >= 1, 60, "first episode")
    stack.children["api"].kill()  # SIGKILL: no shutdown code runs
    time.sleep(0.5)  # the run goes on without the gateway
    stack.start_api()
    run = stack.run(rid)
    assert run["status"] == "running"
    assert rid in [x["id"] for x in httpx.get(f"{stack.url}/runs?status=running").json()["runs"]]
    before = run["progress"]["episode"]
    # Progress resumes from the nodes' Status messages.
    wait_for(lambda: stack.run(rid)["progress"]["episode"] > before + 1, 60, "progress")
    r = httpx.post(f"{stack.url}/runs/{rid}/stop", timeout=30)
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    # The nodes are free again: the next test's run starts.
    wait_for(lambda: all(n["state"] != "running" or n["run_id"] != rid
                         for n in stack.health()["nodes"]), 15, "nodes released")


def test_node_death_fails_the_run_within_5_s(stack):
    rid = httpx.post(f"{stack.url}/runs", json={**RUN, "episodes": 400}, timeout=15).json()["id"]
    wait_for(lambda: stack.run(rid)["status"] == "running"
             and stack.run(rid)["progress"]["episode"] >= 1, 60, "run going")
    stack.children["sim"].kill()
    t0 = time.monotonic()
    run = wait_for(lambda: (r := stack.run(rid))["status"] == "failed" and r, 5.0,
                   "failed within 5 s", poll=0.05)
    assert time.monotonic() - t0 < 5.0
    assert "sim" in run["reason"], run["reason"]
