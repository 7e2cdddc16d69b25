"""SQLite store: CRUD, run transitions, merges, persistence and crash safety."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from uavris_api.store import Conflict, NotFound, RunUpdate, Store

pytestmark = pytest.mark.timeout(60)


def new_run(store: Store, run_id: str = "r1", episodes: int = 4):
    return store.create_run(run_id=run_id, scenario_name="small", scenario_config={"name": "s"},
                            algorithm="ddqn", episodes=episodes, seed=1, num_envs=2,
                            options={"lr": 0.001}, knobs={"log_envs": 1})


def test_scenarios_crud(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
    store.create_scenario("a", {"name": "a", "x": 1})
    with pytest.raises(Conflict):
        store.create_scenario("a", {"name": "a"})
    _, created = store.put_scenario("a", {"name": "a", "x": 2})
    assert not created and store.get_scenario("a").config == {"name": "a", "x": 2}
    _, created = store.put_scenario("b", {"name": "b"})
    assert created and [s.name for s in store.list_scenarios()] == ["a", "b"]
    store.delete_scenario("a")
    with pytest.raises(NotFound):
        store.delete_scenario("a")
    assert store.get_scenario("a") is None


def test_run_transitions_and_merges(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
    run = new_run(store)
    assert (run.status, run.episode, run.metrics, run.knobs) == ("queued", 0, {}, {"log_envs": 1})
    with pytest.raises(Conflict):
        new_run(store)
    run = store.update_run("r1", RunUpdate(status="running", episode=2, metrics={"a": 1.0}))
    assert (run.status, run.episode) == ("running", 2)
    # Progress only grows (two nodes report in any order); metrics merge key by key.
    run = store.update_run("r1", RunUpdate(episode=1, metrics={"b": 2.0}))
    assert run.episode == 2 and run.metrics == {"a": 1.0, "b": 2.0}
    run = store.update_run("r1", RunUpdate(status="stopped", reason="by test"))
    assert run.status == "stopped" and run.finished_at is not None and run.terminal
    # Terminal is final: nothing revives or edits it.
    assert store.update_run("r1", RunUpdate(status="running")) is None
    assert store.update_run("r1", RunUpdate(episode=3)) is None
    assert store.get_run("r1").episode == 2
    assert store.update_run("nope", RunUpdate(status="running")) is None
    with pytest.raises(ValueError, match="status must be one of"):
        store.update_run("r1", RunUpdate(status="exploded"))


def test_list_order_filters_and_episode_rows(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
    for i in range(5):
        new_run(store, f"r{i}")
    store.update_run("r3", RunUpdate(status="running"))
    assert [r.id for r in store.list_runs()] == ["r4", "r3", "r2", "r1", "r0"]
    assert [r.id for r in store.list_runs(limit=2, offset=1)] == ["r3", "r2"]
    assert [r.id for r in store.list_runs(status="running")] == ["r3"]
    assert [r.id for r in store.runs_with_status("queued")] == ["r0", "r1", "r2", "r4"]
    assert store.count_runs()["queued"] == 4
    assert store.record_episode("r0", 0, {"reward": -1.0})
    assert store.record_episode("r0", 0, {"energy_j": 5.0})  # another node's columns
    assert not store.record_episode("missing", 0, {"reward": 0.0})
    rows = store.episode_metrics("r0")
    assert [(r.episode, r.metrics) for r in rows] == [(0, {"reward": -1.0, "energy_j": 5.0})]


def test_persists_across_reopen(tmp_path):
    path = tmp_path / "db.sqlite3"
    store = Store(path)
    new_run(store)
    store.update_run("r1", RunUpdate(status="running", episode=1, sim_node="s", agent_node="a",
                                     assignment_id="x1", sim_state="running"))
    store.close()
    again = Store(path).get_run("r1")
    assert (again.status, again.episode, again.sim_node, again.assignment_id,
            again.sim_state) == ("running", 1, "s", "x1", "running")


def test_failed_transaction_leaves_nothing(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
    with pytest.raises(RuntimeError):
        with store._tx() as c:
            c.execute("INSERT INTO scenarios (name, config, created_at, updated_at) "
                      "VALUES ('half', '{}', 0, 0)")
            raise RuntimeError("crash in the middle")
    assert store.get_scenario("half") is None


_WRITER = """
import sys
from uavris_api.store import RunUpdate, Store
store = Store(sys.argv[1])
i = 0
print("ready", flush=True)
while True:
    rid = f"r{i}"
    with store._tx() as c:  # one transaction: a run and its first episode row
        c.execute("INSERT INTO runs (id, scenario_name, scenario_config, algorithm, episodes, "
                  "seed, num_envs, options, status, created_at, updated_at) VALUES "
                  "(?, 's', '{}', 'ddqn', 1, 0, 1, '{}', 'queued', 0, 0)", (rid,))
        c.execute("INSERT INTO episode_metrics (run_id, episode, metrics, recorded_at) "
                  "VALUES (?, 0, '{}', 0)", (rid,))
    i += 1
"""


def test_sigkill_mid_write_never_corrupts(tmp_path):
    path = tmp_path / "db.sqlite3"
    Store(path).close()
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(0.5)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    runs = conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
    rows = conn.execute("SELECT COUNT(*) FROM episode_metrics").fetchone()[0]
    conn.close()
    assert runs > 0 and runs == rows  # every committed transaction whole, no half of one
    store = Store(path)  # and the store opens it again
    assert store.get_run("r0") is not None


def test_repeated_update_writes_nothing(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
    new_run(store)
    first = store.update_run("r1", RunUpdate(status="running", metrics={"a": 1.0},
                                             sim_state="running"))
    again = store.update_run("r1", RunUpdate(status="running", metrics={"a": 1.0},
                                             sim_state="running", episode=0))
    assert again.updated_at == first.updated_at  # a heartbeat with nothing new
    changed = store.update_run("r1", RunUpdate(metrics={"a": 2.0}))
    assert changed.updated_at >= first.updated_at and changed.metrics == {"a": 2.0}
