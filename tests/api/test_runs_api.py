"""Run control through the gateway with protocol-faithful fake nodes on an InMemoryBus."""

from __future__ import annotations

import time

import pytest
from uavris_common.bus import InMemoryBus

from .conftest import Twin, client_for
from .fakes import wait_for

pytestmark = pytest.mark.timeout(60)

SMALL = {"scenario": "small", "episodes": 3, "num_envs": 2, "seed": 7}


def get(c, rid):
    return c.get(f"/runs/{rid}").json()


def test_run_lifecycle_progress_metrics(twin, twin_client):
    c = twin_client
    r = c.post("/runs", json={**SMALL, "options": {"lr": 0.001}, "log_envs": 1})
    assert r.status_code == 201, r.text
    run = r.json()
    rid = run["id"]
    assert r.headers["location"] == f"/runs/{rid}"
    assert (run["status"], run["sim_node"], run["agent_node"]) == ("running", "sim-1", "agent-1")
    assert run["progress"] == {"episode": 0, "episodes": 3, "fraction": 0.0}
    assert run["scenario_config"]["name"] == "small" and run["knobs"] == {"log_envs": 1}
    twin.sim.advance(1)
    twin.agent.advance(1)
    # Sim and agent report independently: wait for both.
    run = wait_for(lambda: (r := get(c, rid))["progress"]["episode"] == 1
                   and "reward" in r["metrics"] and "episode_reward" in r["metrics"] and r,
                   what="episode 1 from both nodes")
    assert run["metrics"]["reward"] == -1.0 and run["metrics"]["episode_reward"] == -0.5
    twin.sim.advance(2)
    twin.agent.advance(2)
    wait_for(lambda: get(c, rid)["status"] == "completed", what="completion")
    run = get(c, rid)
    assert run["progress"] == {"episode": 3, "episodes": 3, "fraction": 1.0}
    assert run["finished_at"] is not None and run["reason"] is None
    rows = c.get(f"/runs/{rid}/metrics").json()["rows"]
    assert [r["episode"] for r in rows] == [0, 1, 2]
    # Agent and sim columns of the same episode are merged into one row.
    assert rows[2]["metrics"]["reward"] == -3.0 and rows[2]["metrics"]["episode_reward"] == -1.5
    csv = c.get(f"/runs/{rid}/metrics", headers={"Accept": "text/csv"})
    assert csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.strip().splitlines()
    header = lines[0].split(",")
    assert header[0] == "episode" and "reward" in header and len(lines) == 4
    assert lines[3].split(",")[header.index("reward")] == "-3.0"


def test_queued_until_a_pair_is_idle(twin, twin_client):
    c = twin_client
    a = c.post("/runs", json=SMALL).json()
    b = c.post("/runs", json=SMALL).json()
    assert a["status"] == "running" and b["status"] == "queued"
    assert b["sim_node"] is None
    twin.sim.advance(3)
    twin.agent.advance(3)
    wait_for(lambda: get(c, a["id"])["status"] == "completed", what="first run")
    # The background dispatcher hands the queued run over once the pair is free.
    wait_for(lambda: get(c, b["id"])["status"] == "running", what="second run dispatched")
    listed = c.get("/runs").json()["runs"]
    assert [r["id"] for r in listed] == [b["id"], a["id"]]
    assert [r["id"] for r in c.get("/runs?status=completed").json()["runs"]] == [a["id"]]
    assert len(c.get("/runs?limit=1&offset=1").json()["runs"]) == 1


def test_without_zenoh_runs_queue_and_can_be_stopped(client):
    run = client.post("/runs", json=SMALL).json()
    assert run["status"] == "queued"
    assert client.get("/health").json()["run_control"] is False
    r = client.post(f"/runs/{run['id']}/stop")
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    assert r.json()["reason"] == "stopped by request"
    assert client.post(f"/runs/{run['id']}/stop").status_code == 409
    assert client.post("/runs/nope/stop").status_code == 404


def test_stop_running_run_frees_the_nodes(twin, twin_client):
    c = twin_client
    a = c.post("/runs", json=SMALL).json()
    b = c.post("/runs", json=SMALL).json()
    r = c.post(f"/runs/{a['id']}/stop")
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    # The nodes really stopped it, and the queued run goes next.
    wait_for(lambda: all(not n.active_runs() or n.active_runs()[0].run_id == b["id"]
                         for n in (twin.sim, twin.agent)), what="nodes stop run a")
    wait_for(lambda: get(c, b["id"])["status"] == "running", what="run b dispatched")
    assert get(c, a["id"])["status"] == "stopped"  # late node Status does not revive it


def test_refusal_fails_the_run_with_the_reason(settings):
    twin = Twin(settings.data_dir, sim={"refuse": "num_envs too large for this node"})
    try:
        with client_for(settings, bus=twin.gateway_bus) as c:
            run = c.post("/runs", json=SMALL).json()
            run = wait_for(lambda: (r := get(c, run["id"]))["status"] == "failed" and r,
                           what="failed")
            assert "num_envs too large for this node" in run["reason"]
    finally:
        twin.close()


def test_node_failure_is_reported(settings):
    twin = Twin(settings.data_dir, agent={"fail_at": 1})
    try:
        with client_for(settings, bus=twin.gateway_bus) as c:
            rid = c.post("/runs", json=SMALL).json()["id"]
            twin.sim.advance(1)
            twin.agent.advance(3)
            run = wait_for(lambda: (r := get(c, rid))["status"] == "failed" and r,
                           what="failed")
            assert "agent node agent-1" in run["reason"] and "injected failure" in run["reason"]
            assert run["progress"]["episode"] == 1
    finally:
        twin.close()


def test_node_death_fails_the_run_within_5_s(twin, twin_client):
    c = twin_client
    rid = c.post("/runs", json=SMALL).json()["id"]
    twin.kill(twin.sim)
    t0 = time.monotonic()
    run = wait_for(lambda: (r := get(c, rid))["status"] == "failed" and r, timeout=5.0,
                   what="failed after node death")
    assert time.monotonic() - t0 < 5.0
    assert "sim" in run["reason"] and "lost" in run["reason"]
    nodes = c.get("/health").json()["nodes"]
    assert [n["node_id"] for n in nodes] == ["agent-1"]


def test_gateway_restart_mid_run(settings, twin):
    with client_for(settings, bus=InMemoryBus(twin.network)) as c:
        rid = c.post("/runs", json=SMALL).json()["id"]
        twin.sim.advance(1)
        twin.agent.advance(1)
        wait_for(lambda: get(c, rid)["progress"]["episode"] == 1, what="episode 1")
    # Gateway down; the nodes go on with the run.
    twin.sim.advance(1)
    twin.agent.advance(1)
    with client_for(settings, bus=InMemoryBus(twin.network)) as c:
        run = get(c, rid)
        assert run["status"] == "running" and run["progress"]["episode"] >= 1
        # Progress resumes from the nodes' Status (their heartbeat, then new episodes).
        wait_for(lambda: get(c, rid)["progress"]["episode"] == 2, what="episode 2")
        twin.sim.advance(1)
        twin.agent.advance(1)
        wait_for(lambda: get(c, rid)["status"] == "completed", what="completion")


def test_node_lost_while_gateway_was_down(settings, twin):
    with client_for(settings, bus=InMemoryBus(twin.network)) as c:
        rid = c.post("/runs", json=SMALL).json()["id"]
    twin.kill(twin.agent)
    with client_for(settings, bus=InMemoryBus(twin.network)) as c:
        run = wait_for(lambda: (r := get(c, rid))["status"] == "failed" and r, timeout=5.0,
                       what="failed")
        assert "agent" in run["reason"]


@pytest.mark.parametrize("change", [
    {"episodes": True},  # bool for int
    {"episodes": "3"},
    {"episodes": 3.5},
    {"episodes": 0},
    {"seed": -1},
    {"num_envs": False},
    {"algorithm": "sarsa"},
    {"scenario": "../small"},
    {"options": []},
    {"log_envs": 0},
    {"colour": "red"},  # unknown field
])
def test_invalid_run_requests(client, change):
    r = client.post("/runs", json={**SMALL, **change})
    assert r.status_code == 422, (change, r.text)
    assert client.get("/runs").json()["runs"] == []


def test_unknown_scenario_and_runs(client):
    r = client.post("/runs", json={**SMALL, "scenario": "nope"})
    assert r.status_code == 404 and "nope" in r.json()["detail"]
    assert client.get("/runs/nope").status_code == 404
    assert client.get("/runs/nope/metrics").status_code == 404
    for q in ("limit=0", "limit=1.0", "offset=-1", "status=exploded"):
        assert client.get(f"/runs?{q}").status_code == 422, q


def test_runs_survive_restart(settings):
    with client_for(settings) as c:
        rid = c.post("/runs", json=SMALL).json()["id"]
    with client_for(settings) as c:
        run = get(c, rid)
        assert run["status"] == "queued" and run["seed"] == 7 and run["episodes"] == 3
