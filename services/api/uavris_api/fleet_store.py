"""The fleet's tables in the gateway's SQLite store: run attempts and sweeps.

* ``run_attempts``: every attempt a run had (assignment id, nodes, how it ended). An
  attempt that was requeued is *superseded*: its late Status is ignored, its files are
  refused, and a node still carrying it (a host whose link was down) is told to stop.
* ``sweeps`` / ``sweep_runs``: a sweep's request and the run of each of its points
  (grid cell x algorithm x seed); a sweep's status is derived from its runs.

Same crash-safety rules as ``store.Store`` (one transaction per change); the tables
are created if missing, so an older data dir opens unchanged.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

from .store import RunRecord, Store, _dumps

_SCHEMA = """
CREATE TABLE IF NOT EXISTS run_attempts (
    run_id        TEXT NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    assignment_id TEXT NOT NULL,
    sim_node      TEXT,
    agent_node    TEXT,
    outcome       TEXT,
    started_at    REAL NOT NULL,
    ended_at      REAL,
    PRIMARY KEY (run_id, assignment_id)
);
CREATE TABLE IF NOT EXISTS sweeps (
    id         TEXT PRIMARY KEY,
    request    TEXT NOT NULL,
    stopped    INTEGER NOT NULL DEFAULT 0,
    created_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS sweep_runs (
    sweep_id  TEXT NOT NULL REFERENCES sweeps (id) ON DELETE CASCADE,
    run_id    TEXT NOT NULL UNIQUE REFERENCES runs (id),
    cell      TEXT NOT NULL,
    algorithm TEXT NOT NULL,
    seed      INTEGER NOT NULL,
    position  INTEGER NOT NULL,
    PRIMARY KEY (sweep_id, position)
);
"""


@dataclass(frozen=True)
class Attempt:
    run_id: str
    assignment_id: str
    sim_node: str | None
    agent_node: str | None
    outcome: str | None  # None while it is the current one
    started_at: float
    ended_at: float | None


@dataclass(frozen=True)
class SweepRow:
    sweep_id: str
    run_id: str
    cell: dict[str, Any]
    algorithm: str
    seed: int
    position: int


@dataclass(frozen=True)
class SweepRecord:
    id: str
    request: dict[str, Any]
    stopped: bool
    created_at: float


class FleetStore:
    """The fleet tables, on the connection (and lock) of a :class:`Store`."""

    def __init__(self, store: Store):
        self.store = store
        with store._tx() as c:
            for stmt in filter(str.strip, _SCHEMA.split(";")):
                c.execute(stmt)

    # -- attempts ----------------------------------------------------------------------

    def record_attempt(self, run_id: str, assignment_id: str, sim_node: str | None,
                       agent_node: str | None) -> None:
        with self.store._tx() as c:
            c.execute("INSERT INTO run_attempts (run_id, assignment_id, sim_node, agent_node, "
                      "started_at) VALUES (?, ?, ?, ?, ?) ON CONFLICT (run_id, assignment_id) "
                      "DO NOTHING", (run_id, assignment_id, sim_node, agent_node, time.time()))

    def attempts(self, run_id: str) -> list[Attempt]:
        rows = self.store._read("SELECT * FROM run_attempts WHERE run_id = ? ORDER BY "
                                "started_at", (run_id,))
        return [Attempt(r["run_id"], r["assignment_id"], r["sim_node"], r["agent_node"],
                        r["outcome"], r["started_at"], r["ended_at"]) for r in rows]

    def superseded(self, run_id: str, assignment_id: str) -> bool:
        rows = self.store._read("SELECT outcome FROM run_attempts WHERE run_id = ? AND "
                                "assignment_id = ?", (run_id, assignment_id))
        return bool(rows) and rows[0]["outcome"] == "requeued"

    def requeue(self, run_id: str, reason: str) -> RunRecord | None:
        """A running run whose node was lost goes back to the queue, to be resumed from
        its checkpoint (``knobs.resume``) by the next idle pair; its attempt is marked
        superseded. None if the run is not running any more."""
        now = time.time()
        with self.store._tx() as c:
            row = c.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
            if row is None or row["status"] != "running":
                return None
            if row["assignment_id"]:
                c.execute("INSERT INTO run_attempts (run_id, assignment_id, sim_node, "
                          "agent_node, started_at) VALUES (?, ?, ?, ?, ?) ON CONFLICT "
                          "(run_id, assignment_id) DO NOTHING",
                          (run_id, row["assignment_id"], row["sim_node"], row["agent_node"],
                           row["started_at"] or now))
                c.execute("UPDATE run_attempts SET outcome = 'requeued', ended_at = ? "
                          "WHERE run_id = ? AND assignment_id = ?",
                          (now, run_id, row["assignment_id"]))
            knobs = {**json.loads(row["knobs"]), "resume": True}
            c.execute("UPDATE runs SET status = 'queued', reason = ?, sim_node = NULL, "
                      "agent_node = NULL, assignment_id = NULL, sim_state = NULL, "
                      "agent_state = NULL, knobs = ?, updated_at = ? WHERE id = ?",
                      (f"requeued: {reason}", _dumps(knobs), now, run_id))
        return self.store.get_run(run_id)

    def lost_attempts(self, run_id: str) -> int:
        rows = self.store._read("SELECT COUNT(*) AS n FROM run_attempts WHERE run_id = ? "
                                "AND outcome = 'requeued'", (run_id,))
        return int(rows[0]["n"])

    # -- sweeps ------------------------------------------------------------------------

    def create_sweep(self, sweep_id: str, request: dict[str, Any],
                     runs: list[tuple[dict[str, Any], dict[str, Any]]]) -> SweepRecord:
        """One transaction: the sweep, its runs (``store.create_run`` arguments) and the
        point of each. ``runs``: ``(create_run kwargs, {"cell", "algorithm", "seed"})``."""
        now = time.time()
        with self.store._tx() as c:
            c.execute("INSERT INTO sweeps (id, request, created_at) VALUES (?, ?, ?)",
                      (sweep_id, _dumps(request), now))
            for pos, (kw, point) in enumerate(runs):
                c.execute(
                    "INSERT INTO runs (id, scenario_name, scenario_config, algorithm, "
                    "episodes, seed, num_envs, options, knobs, status, created_at, "
                    "updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'queued', ?, ?)",
                    (kw["run_id"], kw["scenario_name"], _dumps(kw["scenario_config"]),
                     kw["algorithm"], kw["episodes"], kw["seed"], kw["num_envs"],
                     _dumps(kw["options"]), _dumps(kw["knobs"]), now, now))
                c.execute("INSERT INTO sweep_runs (sweep_id, run_id, cell, algorithm, seed, "
                          "position) VALUES (?, ?, ?, ?, ?, ?)",
                          (sweep_id, kw["run_id"], _dumps(point["cell"]), point["algorithm"],
                           point["seed"], pos))
        return SweepRecord(sweep_id, request, False, now)

    def get_sweep(self, sweep_id: str) -> SweepRecord | None:
        rows = self.store._read("SELECT * FROM sweeps WHERE id = ?", (sweep_id,))
        if not rows:
            return None
        r = rows[0]
        return SweepRecord(r["id"], json.loads(r["request"]), bool(r["stopped"]),
                           r["created_at"])

    def list_sweeps(self, limit: int = 100) -> list[SweepRecord]:
        rows = self.store._read("SELECT * FROM sweeps ORDER BY created_at DESC LIMIT ?",
                                (limit,))
        return [SweepRecord(r["id"], json.loads(r["request"]), bool(r["stopped"]),
                            r["created_at"]) for r in rows]

    def sweep_runs(self, sweep_id: str) -> list[SweepRow]:
        rows = self.store._read("SELECT * FROM sweep_runs WHERE sweep_id = ? ORDER BY "
                                "position", (sweep_id,))
        return [SweepRow(r["sweep_id"], r["run_id"], json.loads(r["cell"]), r["algorithm"],
                         r["seed"], r["position"]) for r in rows]

    def mark_stopped(self, sweep_id: str) -> None:
        with self.store._tx() as c:
            c.execute("UPDATE sweeps SET stopped = 1 WHERE id = ?", (sweep_id,))
