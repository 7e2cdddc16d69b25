"""Runs the gateway did not start are shown (adopted), and a resume updates the record.

A second ``RunController`` on the same in-memory network plays ``uavris run``: it hands
runs to the fake nodes behind the gateway's back. The gateway must list each such run
with its progress, metrics and final state (item 5 of issue #12), and a resume of a
failed run must move the stored run on (item 7).
"""

from __future__ import annotations

import pytest
from uavris_common.bus import InMemoryBus
from uavris_common.config import load_scenario
from uavris_common.control import RunController, RunRequest
from uavris_common.settings import run_dir

from .conftest import Twin, client_for
from .fakes import wait_for

pytestmark = pytest.mark.timeout(60)

SMALL = load_scenario("small").model_dump(mode="json")


def request(run_id: str, episodes: int = 3, **kw) -> RunRequest:
    return RunRequest(run_id=run_id, scenario=SMALL, algorithm="ddqn", episodes=episodes,
                      seed=5, num_envs=2, options={"learning_starts": 16}, **kw)


@pytest.fixture
def outsider(twin):
    """``uavris run``: a controller of its own, on the twin's network."""
    bus = InMemoryBus(twin.network)
    ctl = RunController(bus, control_timeout_s=5)
    yield ctl
    ctl.close()
    bus.close()


def get(c, rid):
    r = c.get(f"/runs/{rid}")
    return r.json() if r.status_code == 200 else None


def test_a_run_started_elsewhere_is_listed_with_progress_and_metrics(twin, twin_client,
                                                                     outsider):
    c = twin_client
    a = outsider.start_run(request("cli-run-1"))
    run = wait_for(lambda: get(c, "cli-run-1"), what="the run adopted by the gateway")
    assert (run["status"], run["sim_node"], run["agent_node"]) == ("running", "sim-1", "agent-1")
    assert (run["algorithm"], run["episodes"], run["seed"], run["num_envs"]) == \
        ("ddqn", 3, 5, 2)
    assert run["options"] == {"learning_starts": 16} and run["scenario"] == "small"
    assert run["scenario_config"]["name"] == "small"
    assert run["knobs"]["checkpoint_every"] == 10
    assert [r["id"] for r in c.get("/runs").json()["runs"]] == ["cli-run-1"]
    assert c.get("/health").json()["runs"]["running"] == 1
    twin.sim.advance(3)
    twin.agent.advance(3)
    done = wait_for(lambda: (r := get(c, "cli-run-1"))["status"] == "completed" and r,
                    what="completion seen by the gateway")
    assert done["progress"] == {"episode": 3, "episodes": 3, "fraction": 1.0}
    rows = c.get("/runs/cli-run-1/metrics").json()["rows"]
    assert [r["episode"] for r in rows] == [0, 1, 2]
    assert rows[2]["metrics"]["reward"] == -3.0 and rows[2]["metrics"]["episode_reward"] == -1.5
    assert outsider.wait_run(a.run_id, 10).state == "completed"


def test_runs_the_nodes_carried_before_the_gateway_started_are_adopted(settings, twin,
                                                                       outsider):
    done = outsider.start_run(request("before-1", episodes=1))
    twin.sim.advance(1)
    twin.agent.advance(1)
    assert outsider.wait_run(done.run_id, 10).state == "completed"
    outsider.start_run(request("before-2", episodes=4))  # still running
    twin.sim.advance(2)
    twin.agent.advance(2)
    wait_for(lambda: outsider.latest("before-2").get("agent") and outsider.latest(
        "before-2")["agent"].metrics.get("episodes_done") == 2, what="two episodes")
    # metrics.csv of the agent holds the episodes the gateway never heard of (the
    # nodes' Status only says the latest one)
    folder = run_dir(settings.data_dir, "before-2")
    folder.mkdir(parents=True)
    (folder / "metrics.csv").write_text("episode,reward,energy_j,loss\n0,-7.5,1200.0,nan\n"
                                        "1,-9.0,1300.0,0.5\n")
    with client_for(settings, bus=twin.gateway_bus) as c:
        first = wait_for(lambda: (r := get(c, "before-1")) and r["status"] == "completed" and r,
                         what="the finished run adopted from the ping replies")
        assert first["progress"]["episode"] == 1
        running = wait_for(lambda: get(c, "before-2"), what="the running run adopted")
        assert running["status"] == "running"
        rows = wait_for(lambda: len(r := c.get("/runs/before-2/metrics").json()["rows"]) == 2
                        and r, what="metrics filled in from metrics.csv")
        assert rows[0]["episode"] == 0 and rows[0]["metrics"] == {"reward": -7.5,
                                                                 "energy_j": 1200.0}
        assert rows[1]["metrics"]["reward"] == -2.0  # what the agent's Status said
        twin.sim.advance(2)
        twin.agent.advance(2)
        wait_for(lambda: get(c, "before-2")["status"] == "completed", what="completion")
        eps = [r["episode"] for r in c.get("/runs/before-2/metrics").json()["rows"]]
        assert eps == [0, 1, 2, 3]


def test_a_resume_started_elsewhere_updates_the_record(settings):
    twin = Twin(settings.data_dir, agent={"fail_at": 2})
    bus = InMemoryBus(twin.network)
    outsider = RunController(bus, control_timeout_s=5)
    try:
        with client_for(settings, bus=twin.gateway_bus) as c:
            rid = c.post("/runs", json={"scenario": "small", "episodes": 4, "num_envs": 2,
                                        "seed": 5}).json()["id"]
            twin.sim.advance(2)
            twin.agent.advance(3)  # the agent fails in its third episode
            failed = wait_for(lambda: (r := get(c, rid))["status"] == "failed" and r,
                              what="the injected failure")
            assert failed["progress"]["episode"] == 2 and "injected" in failed["reason"]
            assert len(c.get(f"/runs/{rid}/metrics").json()["rows"]) == 2
            # (a real sim ends its side when the agent fails; the fake one is told to)
            outsider.stop_run(rid, "the agent failed")
            wait_for(lambda: not any(rid in r.active_runs for r in outsider.nodes()),
                     what="both nodes done with the first attempt")
            assert get(c, rid)["status"] == "failed"
            # `uavris run --resume`: the same run id, a new attempt, from another client
            twin.agent.fail_at = None
            stored = c.get(f"/runs/{rid}").json()
            again = outsider.start_run(request(rid, episodes=6, resume=True))
            resumed = wait_for(lambda: (r := get(c, rid))["status"] == "running" and r,
                               what="the stored run reopened by the resume")
            assert resumed["reason"] is None and resumed["finished_at"] is None
            assert resumed["progress"]["episodes"] == 6  # the resume's new total
            assert resumed["created_at"] == stored["created_at"]
            twin.sim.advance(6)
            twin.agent.advance(6)
            done = wait_for(lambda: (r := get(c, rid))["status"] == "completed" and r,
                            what="the resumed run completed in the gateway")
            assert done["progress"] == {"episode": 6, "episodes": 6, "fraction": 1.0}
            rows = c.get(f"/runs/{rid}/metrics").json()["rows"]
            assert [r["episode"] for r in rows] == list(range(6))
            assert outsider.wait_run(again.run_id, 10).state == "completed"
            # the first attempt's statuses are stale now: nothing moves the run back
            assert get(c, rid)["status"] == "completed"
    finally:
        outsider.close()
        bus.close()
        twin.close()
