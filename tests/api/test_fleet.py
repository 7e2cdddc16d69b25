"""The gateway and a fleet of fake sim/agent pairs on an InMemoryBus: dispatch to every
idle pair, GET /nodes, sweeps (422s, progress, per-cell intervals, CSV, stop), requeue
of a run whose node was lost, and the file store the workers ship to."""

from __future__ import annotations

import csv
import hashlib
import io
import math

import pytest
from uavris_common.bus import InMemoryBus, InMemoryNetwork
from uavris_common.control import RunController
from uavris_common.settings import Settings, episode_path, list_episodes, run_dir
from uavris_common.shipping import Shipper, fetch_run

from .conftest import client_for
from .fakes import FakeNode, wait_for

pytestmark = pytest.mark.timeout(60)

SWEEP = {"scenario": "small", "algorithms": ["random", "static"], "seeds": [0, 1],
         "episodes": 2, "grid": {"access.multiple_access": ["noma", "oma"]}, "options": {},
         "num_envs": 2}


class Fleet:
    """Pairs of fake nodes labelled like ``uavris worker``'s, on one network."""

    def __init__(self, data_dir, hosts: dict[str, int], **kw):
        self.network = InMemoryNetwork()
        self.nodes: dict[str, FakeNode] = {}
        self.buses: list[InMemoryBus] = []
        for host, pairs in hosts.items():
            for i in range(pairs):
                for kind in ("sim", "agent"):
                    bus = InMemoryBus(self.network)
                    self.buses.append(bus)
                    node = FakeNode(kind, bus, f"{kind}-{host}-{i}", data_dir,
                                    status_period_s=0.1, host=host, pair=f"{host}-{i}", **kw)
                    node.bus_ref = bus
                    node.start()
                    self.nodes[node.node_id] = node
        self.gateway_bus = InMemoryBus(self.network)

    def kill(self, node_id: str) -> None:
        node = self.nodes[node_id]
        node._stopped.set()
        node.bus_ref.close()

    def close(self) -> None:
        for bus in [*self.buses, self.gateway_bus]:
            bus.close()


@pytest.fixture
def fleet(settings):
    f = Fleet(settings.data_dir, {"h1": 1, "h2": 1})
    yield f
    f.close()


def test_pairs_stay_on_their_host():
    net = InMemoryNetwork(threaded=True)
    buses, nodes = [], []
    # the agent of h2 is busy-free but on another host: it must never take h1's sim
    for kind, host in (("sim", "h1"), ("agent", "h2"), ("agent", "h1")):
        bus = InMemoryBus(net)
        buses.append(bus)
        n = FakeNode(kind, bus, f"{kind}-{host}", None, host=host, pair=f"{host}-0")
        n.start()
        nodes.append(n)
    ctl = RunController(InMemoryBus(net), ping_timeout_s=0.5, control_timeout_s=1.0)
    try:
        ctl.wait_for_nodes(1, 2, 5)
        from uavris_common.config import load_scenario
        a = ctl.start_run({"run_id": "r1", "algorithm": "random", "episodes": 1,
                           "scenario": load_scenario("small").model_dump(mode="json")})
        assert (a.sim_node, a.agent_node) == ("sim-h1", "agent-h1")
    finally:
        ctl.close()
        for b in buses:
            b.close()


def test_sweep_runs_on_every_pair_and_reports_cells(settings, fleet):
    with client_for(settings, bus=fleet.gateway_bus) as c:
        nodes = wait_for(lambda: len((r := c.get("/nodes").json())["nodes"]) == 4 and r,
                         what="4 nodes")["nodes"]
        assert {(n["host"], n["kind"]) for n in nodes} == {
            ("h1", "sim"), ("h1", "agent"), ("h2", "sim"), ("h2", "agent")}
        assert all(n["capacity"] == 1 and n["last_seen"] for n in nodes)
        r = c.post("/sweeps", json=SWEEP)
        assert r.status_code == 201, r.text
        sweep = r.json()
        assert sweep["progress"]["runs"] == 8 and sweep["status"] in ("queued", "running")
        sid = sweep["id"]
        # both pairs take a run at once: every idle pair is used
        s = wait_for(lambda: (s := c.get(f"/sweeps/{sid}").json())["progress"]["running"]
                     == 2 and all(r["sim_node"] for r in s["runs"]
                                  if r["status"] == "running") and s,
                     what="two runs at once, both assigned")
        assert {r["sim_node"] for r in s["runs"] if r["status"] == "running"} == {
            "sim-h1-0", "sim-h2-0"}
        assert {n["run"] for n in c.get("/nodes").json()["nodes"]} == {
            r["run_id"] for r in s["runs"] if r["status"] == "running"}
        for n in fleet.nodes.values():
            n.auto = True
        done = wait_for(lambda: (s := c.get(f"/sweeps/{sid}").json())["status"] ==
                        "completed" and s, timeout=30, what="sweep completed")
        assert done["progress"]["completed"] == 8
        cells = {(c_["label"], c_["algorithm"]): c_ for c_ in done["cells"]}
        assert set(cells) == {(f"access.multiple_access={m}", a) for m in ("noma", "oma")
                              for a in ("random", "static")}
        # fake agents report reward -1 * episodes_done: two equal seeds, zero width
        reward = cells[("access.multiple_access=oma", "static")]["metrics"]["reward"]
        assert reward == {"mean": -2.0, "ci95": 0.0, "n": 2}
        text = c.get(f"/sweeps/{sid}/results.csv").text
        rows = list(csv.DictReader(io.StringIO(text)))
        assert len(rows) == 8
        assert {(r["access.multiple_access"], r["algorithm"], r["seed"]) for r in rows} == {
            (m, a, s) for m in ("noma", "oma") for a in ("random", "static") for s in "01"}
        assert all(r["status"] == "completed" and float(r["reward"]) == -2.0 for r in rows)
        # the runs carry the cell's scenario
        run = c.get(f"/runs/{rows[0]['run_id']}").json()
        assert run["scenario_config"]["access"]["multiple_access"] == \
            rows[0]["access.multiple_access"]


def test_ci_over_seeds_is_the_t_interval(settings, fleet):
    from uavris_api.sweeps import summary

    with client_for(settings, bus=fleet.gateway_bus) as c:
        for n in fleet.nodes.values():
            n.auto = True
        sid = c.post("/sweeps", json={**SWEEP, "grid": {}, "algorithms": ["random"],
                                      "seeds": [0, 1, 2]}).json()["id"]
        wait_for(lambda: c.get(f"/sweeps/{sid}").json()["status"] == "completed",
                 timeout=30, what="completed")
        gw = c.app.state.gateway
        # give the three runs known final rewards and check the interval by hand
        for p, value in zip(gw.fleet.sweep_runs(sid), (1.0, 2.0, 6.0)):
            gw.store.record_episode(p.run_id, 1, {"reward": value})
        s = summary(gw.fleet, gw.fleet.get_sweep(sid))
        m = s["cells"][0]["metrics"]["reward"]
        sd = math.sqrt(((1 - 3) ** 2 + (2 - 3) ** 2 + (6 - 3) ** 2) / 2)
        assert m["mean"] == pytest.approx(3.0)
        assert m["ci95"] == pytest.approx(4.303 * sd / math.sqrt(3))


@pytest.mark.parametrize("change, loc", [
    ({"grid": {"access.multiple_access": ["noma", "fdma"]}},
     ["body", "grid", "access.multiple_access", 1]),
    ({"grid": {"no.such.key": [1]}}, ["body", "grid", "no.such.key", 0]),
    ({"grid": {"access.multiple_access": []}}, ["body", "grid", "access.multiple_access"]),
    ({"algorithms": ["sarsa"]}, ["body", "algorithms", 0]),
    ({"seeds": [1, 1]}, ["body"]),
    ({"options": {"ddqn": {"lr": 0.1}}}, ["body", "options", "ddqn"]),
    ({"algorithms": ["ddqn"], "options": {"ddqn": {"lr": -1}}}, ["body", "options", "ddqn"]),
    ({"episodes": 0}, ["body", "episodes"]),
])
def test_bad_sweeps_get_422_naming_the_field(client, change, loc):
    r = client.post("/sweeps", json={**SWEEP, **change})
    assert r.status_code == 422, r.text
    locs = [e["loc"] for e in r.json()["detail"]]
    assert any(l_[:len(loc)] == loc for l_ in locs), locs


def test_unknown_sweep_is_404(client):
    assert client.get("/sweeps/nope").status_code == 404
    assert client.get("/sweeps/nope/results.csv").status_code == 404


def test_stop_a_sweep(settings):
    fleet = Fleet(settings.data_dir, {"h1": 1})  # permits: runs wait
    try:
        with client_for(settings, bus=fleet.gateway_bus) as c:
            sid = c.post("/sweeps", json=SWEEP).json()["id"]
            wait_for(lambda: c.get(f"/sweeps/{sid}").json()["progress"]["running"] == 1,
                     what="one running")
            s = c.post(f"/sweeps/{sid}/stop").json()
            assert s["progress"]["stopped"] == 8
            s = wait_for(lambda: (x := c.get(f"/sweeps/{sid}").json())["status"] ==
                         "stopped" and x, what="stopped")
    finally:
        fleet.close()


def test_lost_node_requeues_the_run_to_another_pair(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", requeue_lost=2)
    fleet = Fleet(settings.data_dir, {"h1": 1, "h2": 1})
    try:
        with client_for(settings, bus=fleet.gateway_bus) as c:
            rid = c.post("/runs", json={"scenario": "small", "episodes": 2,
                                        "algorithm": "random"}).json()["id"]
            run = wait_for(lambda: (r := c.get(f"/runs/{rid}").json())["sim_node"] and r,
                           what="dispatched")
            first_host = run["sim_node"].split("-")[1]
            other = "h2" if first_host == "h1" else "h1"
            fleet.kill(run["sim_node"])
            for n in fleet.nodes.values():
                n.advance(10)
            run = wait_for(lambda: (r := c.get(f"/runs/{rid}").json())["status"] ==
                           "completed" and r, timeout=20, what="completed elsewhere")
            assert run["sim_node"] == f"sim-{other}-0" and run["knobs"]["resume"] is True
            gw = c.app.state.gateway
            attempts = gw.fleet.attempts(rid)
            assert [a.outcome for a in attempts] == ["requeued", None]
    finally:
        fleet.close()


def test_without_requeue_a_lost_node_fails_the_run(settings):
    fleet = Fleet(settings.data_dir, {"h1": 1, "h2": 1})
    try:
        with client_for(settings, bus=fleet.gateway_bus) as c:
            rid = c.post("/runs", json={"scenario": "small", "episodes": 2,
                                        "algorithm": "random"}).json()["id"]
            run = wait_for(lambda: (r := c.get(f"/runs/{rid}").json())["sim_node"] and r,
                           what="dispatched")
            fleet.kill(run["agent_node"])
            run = wait_for(lambda: (r := c.get(f"/runs/{rid}").json())["status"] ==
                           "failed" and r, what="failed")
            assert "lost" in run["reason"]
    finally:
        fleet.close()


def test_shipping_is_checked_idempotent_and_refuses_other_attempts(settings, tmp_path):
    """A worker's files reach the gateway's data dir; a resumed run fetches them back."""
    fleet = Fleet(tmp_path / "worker", {"h1": 1})
    try:
        with client_for(settings, bus=fleet.gateway_bus) as c:
            rid = c.post("/runs", json={"scenario": "small", "episodes": 2,
                                        "algorithm": "random"}).json()["id"]
            attempt = wait_for(lambda: c.app.state.gateway.store.get_run(rid).assignment_id,
                               what="assigned")
            worker_dir = tmp_path / "worker"
            from .fakes import write_episode

            src = write_episode(worker_dir, rid, 0, 3)
            big = run_dir(worker_dir, rid) / "checkpoint.pt"
            big.write_bytes(bytes(range(256)) * 5000)  # > 2 chunks
            bus = InMemoryBus(fleet.network)
            shipper = Shipper(bus, worker_dir, "sim", "sim-h1-0")
            assert shipper.ship_run(rid, attempt) is True
            dest = episode_path(settings.data_dir, rid, 0)
            assert dest.read_bytes() == src.read_bytes()
            assert (run_dir(settings.data_dir, rid) / "checkpoint.pt").read_bytes() == \
                big.read_bytes()
            # the episode is served by the gateway
            eps = c.get(f"/runs/{rid}/episodes").json()
            assert eps["total"] == 1
            # again: nothing new is sent (acknowledged at once)
            recv = c.app.state.gateway.receiver
            before = recv.received_files
            fresh = Shipper(bus, worker_dir, "sim", "sim-h1-0")
            assert fresh.ship_run(rid, attempt) is True
            assert recv.received_files == before
            # another (unknown) attempt is refused, not stored
            (run_dir(worker_dir, rid) / "config.json").write_text("{}")
            assert Shipper(bus, worker_dir, "sim", "x").ship_run(rid, "a000000000000") is False
            assert not (run_dir(settings.data_dir, rid) / "config.json").exists()
            # a corrupted chunk is refused (hash checked)
            from uavris_common.shipping import frame, unframe
            from uavris_common import topics
            data = b"hello"
            reply = bus.query(topics.STORE_FILES, frame({
                "op": "put", "run_id": rid, "assignment_id": attempt, "path": "sim.json",
                "size": 5, "sha256": hashlib.sha256(b"HELLO").hexdigest(), "offset": 0},
                data), timeout_s=2)
            assert unframe(reply[0][1])[0]["ok"] is False
            assert not (run_dir(settings.data_dir, rid) / "sim.json").exists()
            # path traversal is refused
            reply = bus.query(topics.STORE_FILES, frame({
                "op": "get", "run_id": rid, "path": "../../gateway.sqlite3"}), timeout_s=2)
            assert unframe(reply[0][1])[0]["ok"] is False
            # a resumed run on another host fetches the checkpoint back
            other = tmp_path / "other"
            assert fetch_run(bus, rid, other) == ["checkpoint.pt", "episodes/000000.mcap"]
            assert (run_dir(other, rid) / "checkpoint.pt").read_bytes() == big.read_bytes()
            assert fetch_run(bus, rid, other) == []
            bus.close()
    finally:
        fleet.close()


def test_the_store_keeps_what_the_workers_retention_keeps(settings, tmp_path):
    """A worker prunes its episode files by the run's retention; the gateway's store,
    given the run's retention.json, prunes its copies the same way, and the shipper
    forgets the files that are gone."""
    from uavris_common.retention import EpisodeRetention, RetentionRecord, prune, write_record

    from .fakes import write_episode

    fleet = Fleet(tmp_path / "worker", {"h1": 1})
    try:
        with client_for(settings, bus=fleet.gateway_bus) as c:
            rid = c.post("/runs", json={"scenario": "small", "episodes": 9,
                                        "algorithm": "random"}).json()["id"]
            attempt = wait_for(lambda: c.app.state.gateway.store.get_run(rid).assignment_id,
                               what="assigned")
            worker_dir = tmp_path / "worker"
            policy = EpisodeRetention(log_every=1, keep_last=2, keep_every=4)
            write_record(run_dir(worker_dir, rid), RetentionRecord(policy, episodes_total=9))
            bus = InMemoryBus(fleet.network)
            shipper = Shipper(bus, worker_dir, "sim", "sim-h1-0")
            for e in range(7):  # the worker writes, prunes and ships episode by episode
                write_episode(worker_dir, rid, e, 2)
                prune(run_dir(worker_dir, rid) / "episodes", policy)
                assert shipper.ship_run(rid, attempt) is True
            assert list_episodes(worker_dir, rid) == [0, 4, 5, 6]
            assert list_episodes(settings.data_dir, rid) == [0, 4, 5, 6]
            shipped = {k[1] for k in shipper._acked if k[0] == rid}
            assert {p for p in shipped if p.startswith("episodes/")} == {
                f"episodes/{e:06d}.mcap" for e in (0, 4, 5, 6)}
            bus.close()
    finally:
        fleet.close()
