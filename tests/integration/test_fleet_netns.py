"""A fleet on three "hosts": network namespaces joined by veth links (docs/fleet.md).

``gw``: a Zenoh router and the gateway (uvicorn, 127.0.0.1 of that namespace); ``h2`` and
``h3``: a router meshed with the gateway's over the veth link, and one ``uavris worker``
(a sim/agent pair) with its own data dir. Sweeps go through the REST API; the workers
ship their files to the gateway's store.

1. a sweep of 6 small runs completes, on workers of both hosts; every final metric and
   every metrics row equals the in-process trainer's for that seed; every episode is
   served by the gateway, byte for byte the worker's file;
2. the same with faults: one worker (and its nodes) SIGKILLed mid-sweep and started
   again, then one host's link set down mid-run and up again: the lost runs are
   requeued and resumed elsewhere, the sweep completes with the same numbers, every
   episode is served, the gateway stays up, both hosts' nodes are listed again.

Skipped with the reason where namespaces cannot be made (not root); runs as root here.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
from pathlib import Path

import httpx
import pytest
from netns import Lab, can_make_namespaces
from twinlib import wait_for as twinlib_wait_for
from uavris_common.launcher import Child
from uavris_common.settings import episode_path, run_dir

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

WHY_NOT = can_make_namespaces()
if WHY_NOT is not None:
    pytestmark.append(pytest.mark.skip(reason=WHY_NOT))

ROUTER_PORT, API_PORT = 7447, 8000  # each namespace has its own ports
HOSTS = ("h2", "h3")


def wait_for(pred, timeout: float, what: str, poll: float = 0.2):
    # twinlib's poll, at a slower pace: these waits span whole training runs
    return twinlib_wait_for(pred, timeout, what, poll=poll)


class FleetLab:
    def __init__(self, root: Path):
        self.root = root
        self.lab = Lab(list(HOSTS))
        self.children: dict[str, Child] = {}
        self.base_env = {**os.environ, "UAVRIS_LOG_LEVEL": "INFO", "PYTHONUNBUFFERED": "1"}
        self.url = f"http://127.0.0.1:{API_PORT}"
        self._n = 0

    def spawn(self, name: str, ns: str, env: dict[str, str], *args: str) -> Child:
        self._n += 1
        child = Child(name, [*self.lab.exec_prefix(ns), sys.executable, "-m",
                             "uavris_common.cli", *args], {**self.base_env, **env},
                      self.root / "logs" / f"{name}-{self._n}.log")
        self.children[name] = child
        return child

    def data(self, host: str) -> Path:
        return self.root / host

    def start(self) -> None:
        self.lab.create()
        gw = self.lab.hub
        self.spawn("router-gw", gw, {}, "router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}")
        for host in HOSTS:
            self.spawn(f"router-{host}", self.lab.spokes[host], {}, "router", "--listen",
                       f"tcp/127.0.0.1:{ROUTER_PORT}", "--connect",
                       f"tcp/{self.lab.hub_ip(host)}:{ROUTER_PORT}")
        self.spawn("api", gw, {"UAVRIS_DATA_DIR": str(self.data("gw")),
                               "UAVRIS_ZENOH_MODE": "client",
                               "UAVRIS_ZENOH_CONNECT": f"tcp/127.0.0.1:{ROUTER_PORT}",
                               "UAVRIS_API_PORT": str(API_PORT),
                               "UAVRIS_REQUEUE_LOST": "3"}, "api")
        for host in HOSTS:
            self.start_worker(host)
        wait_for(lambda: self.hosts_listed() == set(HOSTS), 90, "both hosts' nodes in /nodes",
                 poll=0.5)

    def start_worker(self, host: str) -> None:
        self.spawn(f"worker-{host}", self.lab.spokes[host],
                   {"UAVRIS_DATA_DIR": str(self.data(host))}, "worker", "--connect",
                   f"tcp/127.0.0.1:{ROUTER_PORT}", "--host", host)

    def kill_worker(self, host: str) -> None:
        """SIGKILL the worker and its sim and agent nodes (no cleanup anywhere)."""
        child = self.children[f"worker-{host}"]
        pid = child.proc.pid
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        child.kill()
        for k in kids:
            try:
                os.kill(int(k), 9)
            except ProcessLookupError:
                pass

    def get(self, path: str) -> httpx.Response:
        api = self.children["api"]
        if not api.alive:
            raise AssertionError(f"gateway exited:\n{api.tail(40)}")
        return self.lab.http(httpx.get, self.url + path, timeout=10)

    def post(self, path: str, body) -> httpx.Response:
        return self.lab.http(httpx.post, self.url + path, json=body, timeout=30)

    def hosts_listed(self) -> set[str]:
        try:
            nodes = self.get("/nodes").json()["nodes"]
        except (httpx.HTTPError, KeyError):
            return set()
        hosts = {}
        for n in nodes:
            hosts.setdefault(n["host"], set()).add(n["kind"])
        return {h for h, kinds in hosts.items() if kinds == {"sim", "agent"}}

    def close(self) -> None:
        try:
            for child in self.children.values():
                child.kill()
                child.wait(5)
        finally:
            self.lab.close()

    def logs(self) -> str:
        return "\n".join(f"--- {n}\n{c.tail(30)}" for n, c in self.children.items())


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = FleetLab(tmp_path_factory.mktemp("fleet"))
    try:
        f.start()
        yield f
    except BaseException:
        print(f.logs())
        raise
    finally:
        f.close()


def in_process(algo: str, seed: int, episodes: int, tmp: Path) -> list[dict]:
    from uavris_agent.train import train

    res = train("small", algo, episodes=episodes, seed=seed, num_envs=2,
                out_dir=tmp / f"{algo}-{seed}", progress=False, checkpoint_every=2)
    return res.metrics


def same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def check_results(fleet: FleetLab, sweep_id: str, episodes: int, tmp: Path) -> dict:
    sweep = fleet.get(f"/sweeps/{sweep_id}").json()
    failed = {r["run_id"]: fleet.get(f"/runs/{r['run_id']}").json()["reason"]
              for r in sweep["runs"] if r["status"] != "completed"}
    assert sweep["status"] == "completed", (sweep["progress"], failed)
    rows = list(csv.DictReader(io.StringIO(fleet.get(f"/sweeps/{sweep_id}/results.csv").text)))
    assert len(rows) == sweep["progress"]["runs"]
    from uavris_agent.train import read_metrics

    for row in rows:
        want = in_process(row["algorithm"], int(row["seed"]), episodes, tmp)
        for key in ("reward", "energy_j", "satisfied_fraction", "sum_rate_mbps"):
            assert float(row[key]) == want[-1][key], (row["run_id"], key)
        # the metrics file shipped to the gateway: every row, every column but wall time
        got = read_metrics(run_dir(fleet.data("gw"), row["run_id"]) / "metrics.csv")
        assert len(got) == episodes
        for g, w in zip(got, want):
            assert all(same(float(g[k]), float(w[k])) for k in w if k != "wall_s"), g
        # every episode is served by the gateway
        eps = fleet.get(f"/runs/{row['run_id']}/episodes").json()
        assert eps["total"] == episodes, (row["run_id"], eps)
        for e in range(episodes):
            r = fleet.get(f"/runs/{row['run_id']}/episodes/{e}")
            assert r.status_code == 200 and r.content[:8] == b"\x89MCAP0\r\n"
            assert r.content == episode_path(fleet.data("gw"), row["run_id"], e).read_bytes()
    return sweep


def test_sweep_across_two_worker_hosts(fleet, tmp_path):
    body = {"scenario": "small", "algorithms": ["random", "static"], "seeds": [0, 1, 2],
            "episodes": 3, "num_envs": 2, "checkpoint_every": 2}
    r = fleet.post("/sweeps", body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    wait_for(lambda: fleet.get(f"/sweeps/{sid}").json()["status"] in
             ("completed", "failed", "stopped"), 240, "sweep end", poll=1)
    sweep = check_results(fleet, sid, 3, tmp_path)
    hosts = {r_["sim_node"].split("-")[1] for r_ in sweep["runs"]}
    assert hosts == set(HOSTS), sweep["runs"]
    # the worker's own file and the gateway's are the same bytes
    run = sweep["runs"][0]
    host = run["sim_node"].split("-")[1]
    assert episode_path(fleet.data(host), run["run_id"], 0).read_bytes() == \
        episode_path(fleet.data("gw"), run["run_id"], 0).read_bytes()


def running_on(fleet: FleetLab, sid: str, host: str) -> str | None:
    for r in fleet.get(f"/sweeps/{sid}").json()["runs"]:
        if r["status"] == "running" and r["sim_node"] and f"-{host}-" in r["sim_node"]:
            run = fleet.get(f"/runs/{r['run_id']}").json()
            if run["progress"]["episode"] >= 1:
                return r["run_id"]
    return None


def test_worker_killed_and_link_down_mid_sweep(fleet, tmp_path):
    episodes = 10
    body = {"scenario": "small", "algorithms": ["random"], "seeds": [0, 1, 2, 3, 4, 5],
            "episodes": episodes, "num_envs": 2, "checkpoint_every": 2}
    sid = fleet.post("/sweeps", body).json()["id"]
    # 1. SIGKILL the worker of h2 (its nodes too) while it carries a run, then start it
    # again: it rejoins
    killed = wait_for(lambda: running_on(fleet, sid, "h2"), 120, "a run on h2")
    fleet.kill_worker("h2")
    wait_for(lambda: "h2" not in fleet.hosts_listed(), 30, "h2 gone from /nodes")
    fleet.start_worker("h2")
    # 2. cut h3 off while it carries a run; restore the link later
    cut = wait_for(lambda: running_on(fleet, sid, "h3"), 120, "a run on h3")
    fleet.lab.set_link("h3", False)
    wait_for(lambda: "h3" not in fleet.hosts_listed(), 60, "h3 gone after its link went down")
    wait_for(lambda: "h2" in fleet.hosts_listed(), 90, "h2's restarted worker rejoined")
    fleet.lab.set_link("h3", True)
    wait_for(lambda: fleet.get(f"/sweeps/{sid}").json()["status"] in
             ("completed", "failed", "stopped"), 300, "sweep end", poll=1)
    check_results(fleet, sid, episodes, tmp_path)
    gw = fleet.children["api"]
    assert gw.alive
    for rid in (killed, cut):
        run = fleet.get(f"/runs/{rid}").json()
        assert run["status"] == "completed" and run["knobs"].get("resume") is True, run
        # the attempt that finished it was a resume (from its checkpoint, or from the
        # start when the lost host had not shipped the simulator's half of one)
        info = json.loads((run_dir(fleet.data("gw"), rid) / "sim.json").read_text())
        assert info["request"]["resume"] is True and info["resumed_at_episodes"], info
    wait_for(lambda: fleet.hosts_listed() == set(HOSTS), 90, "both hosts listed again")
