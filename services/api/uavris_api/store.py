"""The gateway's persistent state: one SQLite file in the data directory.

Tables: ``scenarios`` (user-defined), ``runs`` (request, assignment, status, progress,
latest metrics) and ``episode_metrics`` (one row per finished episode). Nothing the
gateway needs after a restart lives only in memory.

Crash safety: WAL journal with ``synchronous=FULL`` and every write in one
``BEGIN IMMEDIATE ... COMMIT`` transaction, so a killed process leaves either the old or
the new state, never half of a change. One connection behind a lock: the gateway's
queries take microseconds, and one writer is what SQLite wants anyway.

The SQL is plain (no SQLite-only functions beyond ``ON CONFLICT``), so a PostgreSQL
store with the same methods can replace this one.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1
DB_NAME = "gateway.sqlite3"

RUN_STATUSES = ("queued", "running", "completed", "failed", "stopped")
TERMINAL = frozenset({"completed", "failed", "stopped"})
ACTIVE = frozenset({"queued", "running"})

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS scenarios (
    name       TEXT PRIMARY KEY,
    config     TEXT NOT NULL,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    seq             INTEGER PRIMARY KEY AUTOINCREMENT,
    id              TEXT NOT NULL UNIQUE,
    scenario_name   TEXT NOT NULL,
    scenario_config TEXT NOT NULL,
    algorithm       TEXT NOT NULL,
    episodes        INTEGER NOT NULL,
    seed            INTEGER NOT NULL,
    num_envs        INTEGER NOT NULL,
    options         TEXT NOT NULL,
    knobs           TEXT NOT NULL DEFAULT '{}',
    status          TEXT NOT NULL,
    episode         INTEGER NOT NULL DEFAULT 0,
    metrics         TEXT NOT NULL DEFAULT '{}',
    reason          TEXT,
    sim_node        TEXT,
    agent_node      TEXT,
    assignment_id   TEXT,
    sim_state       TEXT,
    agent_state     TEXT,
    created_at      REAL NOT NULL,
    started_at      REAL,
    finished_at     REAL,
    updated_at      REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS runs_status ON runs (status);
CREATE TABLE IF NOT EXISTS episode_metrics (
    run_id      TEXT NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    episode     INTEGER NOT NULL,
    metrics     TEXT NOT NULL,
    recorded_at REAL NOT NULL,
    PRIMARY KEY (run_id, episode)
);
"""

_RUN_COLUMNS = ("id", "scenario_name", "scenario_config", "algorithm", "episodes", "seed",
                "num_envs", "options", "knobs", "status", "episode", "metrics", "reason",
                "sim_node", "agent_node", "assignment_id", "sim_state", "agent_state",
                "created_at", "started_at", "finished_at", "updated_at")


class StoreError(Exception):
    """Base of the store's own errors."""


class NotFound(StoreError):
    pass


class Conflict(StoreError):
    pass


@dataclass(frozen=True)
class StoredScenario:
    name: str
    config: dict[str, Any]
    created_at: float
    updated_at: float


@dataclass(frozen=True)
class RunRecord:
    id: str
    scenario_name: str
    scenario_config: dict[str, Any]
    algorithm: str
    episodes: int
    seed: int
    num_envs: int
    options: dict[str, Any]
    knobs: dict[str, Any]  # node-side settings of the run (telemetry_every, log_envs, ...)
    status: str
    episode: int
    metrics: dict[str, float]
    reason: str | None
    sim_node: str | None
    agent_node: str | None
    assignment_id: str | None
    sim_state: str | None  # last state the sim node reported for this run
    agent_state: str | None
    created_at: float
    started_at: float | None
    finished_at: float | None
    updated_at: float

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL


@dataclass(frozen=True)
class EpisodeMetrics:
    run_id: str
    episode: int
    metrics: dict[str, float]
    recorded_at: float


@dataclass
class RunUpdate:
    """Fields to change on a run; ``None`` leaves a field as it is.

    ``episode`` only ever grows (progress from two nodes, in any order); ``metrics`` is
    merged key by key into the stored latest metrics.
    """

    status: str | None = None
    episode: int | None = None
    metrics: Mapping[str, float] | None = None
    reason: str | None = None
    sim_node: str | None = None
    agent_node: str | None = None
    assignment_id: str | None = None
    sim_state: str | None = None
    agent_state: str | None = None
    started_at: float | None = None


def _dumps(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


class Store:
    """SQLite store at ``{data_dir}/gateway.sqlite3`` (or ``path``); thread-safe."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # isolation_level=None: no implicit transactions, we open them ourselves.
        self._conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None,
                                     timeout=10.0)
        self._conn.row_factory = sqlite3.Row
        self._lock = threading.RLock()
        with self._lock:
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA synchronous=FULL")
            self._conn.execute("PRAGMA foreign_keys=ON")
            with self._tx() as c:
                for stmt in filter(str.strip, _SCHEMA.split(";")):
                    c.execute(stmt)
                row = c.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
                if row is None:
                    c.execute("INSERT INTO meta (key, value) VALUES ('schema_version', ?)",
                              (str(SCHEMA_VERSION),))
                elif int(row["value"]) != SCHEMA_VERSION:
                    raise StoreError(f"{self.path}: schema version {row['value']}, this gateway "
                                     f"knows {SCHEMA_VERSION}")

    @classmethod
    def in_data_dir(cls, data_dir: Path | str) -> Store:
        return cls(Path(data_dir) / DB_NAME)

    # -- plumbing ----------------------------------------------------------------------

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: all of it is committed, or none of it."""
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def _read(self, sql: str, args: tuple = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._conn.execute(sql, args).fetchall()

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    # -- scenarios ---------------------------------------------------------------------

    def list_scenarios(self) -> list[StoredScenario]:
        rows = self._read("SELECT * FROM scenarios ORDER BY name")
        return [self._scenario(r) for r in rows]

    def get_scenario(self, name: str) -> StoredScenario | None:
        rows = self._read("SELECT * FROM scenarios WHERE name = ?", (name,))
        return self._scenario(rows[0]) if rows else None

    def create_scenario(self, name: str, config: Mapping[str, Any]) -> StoredScenario:
        now = time.time()
        with self._tx() as c:
            if c.execute("SELECT 1 FROM scenarios WHERE name = ?", (name,)).fetchone():
                raise Conflict(f"scenario {name!r} already exists")
            c.execute("INSERT INTO scenarios (name, config, created_at, updated_at) "
                      "VALUES (?, ?, ?, ?)", (name, _dumps(dict(config)), now, now))
        return StoredScenario(name, dict(config), now, now)

    def put_scenario(self, name: str, config: Mapping[str, Any]) -> tuple[StoredScenario, bool]:
        """Create or replace; returns the scenario and whether it was created."""
        now = time.time()
        with self._tx() as c:
            row = c.execute("SELECT created_at FROM scenarios WHERE name = ?", (name,)).fetchone()
            if row is None:
                c.execute("INSERT INTO scenarios (name, config, created_at, updated_at) "
                          "VALUES (?, ?, ?, ?)", (name, _dumps(dict(config)), now, now))
                return StoredScenario(name, dict(config), now, now), True
            c.execute("UPDATE scenarios SET config = ?, updated_at = ? WHERE name = ?",
                      (_dumps(dict(config)), now, name))
            return StoredScenario(name, dict(config), row["created_at"], now), False

    def delete_scenario(self, name: str) -> None:
        with self._tx() as c:
            if c.execute("DELETE FROM scenarios WHERE name = ?", (name,)).rowcount == 0:
                raise NotFound(f"scenario {name!r} not found")

    @staticmethod
    def _scenario(row: sqlite3.Row) -> StoredScenario:
        return StoredScenario(row["name"], json.loads(row["config"]), row["created_at"],
                              row["updated_at"])

    # -- runs --------------------------------------------------------------------------

    def create_run(self, *, run_id: str, scenario_name: str, scenario_config: Mapping[str, Any],
                   algorithm: str, episodes: int, seed: int, num_envs: int,
                   options: Mapping[str, Any],
                   knobs: Mapping[str, Any] | None = None) -> RunRecord:
        now = time.time()
        with self._tx() as c:
            if c.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                raise Conflict(f"run {run_id!r} already exists")
            c.execute(
                "INSERT INTO runs (id, scenario_name, scenario_config, algorithm, episodes, seed, "
                "num_envs, options, knobs, status, created_at, updated_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'queued', ?, ?)",
                (run_id, scenario_name, _dumps(dict(scenario_config)), algorithm, episodes, seed,
                 num_envs, _dumps(dict(options)), _dumps(dict(knobs or {})), now, now))
        run = self.get_run(run_id)
        assert run is not None
        return run

    def adopt_run(self, *, run_id: str, scenario_name: str, scenario_config: Mapping[str, Any],
                  algorithm: str, episodes: int, seed: int, num_envs: int,
                  options: Mapping[str, Any], knobs: Mapping[str, Any], assignment_id: str,
                  sim_node: str | None, agent_node: str | None, episode: int = 0
                  ) -> RunRecord | None:
        """Record a run the nodes carry that the gateway did not start (``uavris run``,
        ``uavris up``'s own run, a gateway restart): ``running`` at once, in one
        transaction. None if a run with that id exists already."""
        now = time.time()
        with self._tx() as c:
            if c.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                return None
            c.execute(
                "INSERT INTO runs (id, scenario_name, scenario_config, algorithm, episodes, seed, "
                "num_envs, options, knobs, status, episode, sim_node, agent_node, "
                "assignment_id, created_at, started_at, updated_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'running', ?, ?, ?, ?, ?, ?, ?)",
                (run_id, scenario_name, _dumps(dict(scenario_config)), algorithm, episodes, seed,
                 num_envs, _dumps(dict(options)), _dumps(dict(knobs)), min(episode, episodes),
                 sim_node, agent_node, assignment_id, now, now, now))
        return self.get_run(run_id)

    def reopen_run(self, run_id: str, *, assignment_id: str, episodes: int,
                   sim_node: str | None, agent_node: str | None) -> RunRecord | None:
        """A new attempt of a run (a resume): ``running`` again with that assignment, the
        reason and finish time of the last attempt cleared, its episodes kept. Unlike
        :meth:`update_run` this also revives a finished run; None if there is none."""
        now = time.time()
        with self._tx() as c:
            row = c.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
            if row is None:
                return None
            c.execute("UPDATE runs SET status = 'running', reason = NULL, finished_at = NULL, "
                      "sim_state = NULL, agent_state = NULL, assignment_id = ?, episodes = ?, "
                      "sim_node = COALESCE(?, sim_node), agent_node = COALESCE(?, agent_node), "
                      "updated_at = ? WHERE id = ?",
                      (assignment_id, max(episodes, 1), sim_node, agent_node, now, run_id))
        return self.get_run(run_id)

    def get_run(self, run_id: str) -> RunRecord | None:
        rows = self._read("SELECT * FROM runs WHERE id = ?", (run_id,))
        return self._run(rows[0]) if rows else None

    def list_runs(self, *, status: str | None = None, limit: int = 100,
                  offset: int = 0) -> list[RunRecord]:
        """Newest first."""
        if status is None:
            rows = self._read("SELECT * FROM runs ORDER BY seq DESC LIMIT ? OFFSET ?",
                              (limit, offset))
        else:
            rows = self._read("SELECT * FROM runs WHERE status = ? ORDER BY seq DESC "
                              "LIMIT ? OFFSET ?", (status, limit, offset))
        return [self._run(r) for r in rows]

    def runs_with_status(self, *statuses: str) -> list[RunRecord]:
        """Oldest first (the order queued runs are dispatched in)."""
        marks = ",".join("?" * len(statuses))
        rows = self._read(f"SELECT * FROM runs WHERE status IN ({marks}) ORDER BY seq",
                          tuple(statuses))
        return [self._run(r) for r in rows]

    def update_run(self, run_id: str, update: RunUpdate, *,
                   only_from: frozenset[str] | set[str] = ACTIVE) -> RunRecord | None:
        """Apply ``update`` if the run's status is in ``only_from`` (default: not terminal).

        Returns the new record, or None when the run is missing or in another status
        (terminal runs never change: a late Status cannot revive a stopped run). When
        nothing would change, nothing is written and ``updated_at`` stays as it was.
        """
        if update.status is not None and update.status not in RUN_STATUSES:
            raise ValueError(f"status must be one of {RUN_STATUSES}, got {update.status!r}")
        now = time.time()
        with self._tx() as c:
            row = c.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
            if row is None or row["status"] not in only_from:
                return None
            sets: dict[str, Any] = {}
            if update.status is not None and update.status != row["status"]:
                sets["status"] = update.status
                if update.status in TERMINAL:
                    sets["finished_at"] = now
            if update.episode is not None and update.episode > row["episode"]:
                sets["episode"] = update.episode
            if update.metrics:
                old = json.loads(row["metrics"])
                merged = {**old, **dict(update.metrics)}
                if merged != old:
                    sets["metrics"] = _dumps(merged)
            for name in ("reason", "sim_node", "agent_node", "assignment_id", "sim_state",
                         "agent_state", "started_at"):
                value = getattr(update, name)
                if value is not None and value != row[name]:
                    sets[name] = value
            if not sets:
                # Nothing new (a repeated heartbeat Status): no write, no fsync, and
                # updated_at stays, which tells the caller nothing changed.
                return self._run(row)
            sets["updated_at"] = now
            assign = ", ".join(f"{k} = ?" for k in sets)
            c.execute(f"UPDATE runs SET {assign} WHERE id = ?", (*sets.values(), run_id))
            row = c.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return self._run(row)

    @staticmethod
    def _run(row: sqlite3.Row) -> RunRecord:
        data = {k: row[k] for k in _RUN_COLUMNS}
        for k in ("scenario_config", "options", "knobs", "metrics"):
            data[k] = json.loads(data[k])
        return RunRecord(**data)

    # -- per-episode metrics -----------------------------------------------------------

    def record_episode(self, run_id: str, episode: int, metrics: Mapping[str, float]) -> bool:
        """Merge ``metrics`` into the row of one finished episode (created if missing);
        False if there is no such run. Sim and agent each add their own columns."""
        now = time.time()
        with self._tx() as c:
            if not c.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                return False
            row = c.execute("SELECT metrics FROM episode_metrics WHERE run_id = ? AND "
                            "episode = ?", (run_id, episode)).fetchone()
            merged = {**(json.loads(row["metrics"]) if row else {}), **dict(metrics)}
            c.execute("INSERT INTO episode_metrics (run_id, episode, metrics, recorded_at) "
                      "VALUES (?, ?, ?, ?) ON CONFLICT (run_id, episode) DO UPDATE SET "
                      "metrics = excluded.metrics, recorded_at = excluded.recorded_at",
                      (run_id, episode, _dumps(merged), now))
        return True

    def fill_episodes(self, run_id: str, rows: Mapping[int, Mapping[str, float]]) -> int:
        """Add the rows of episodes that have none yet (rows already there are left as
        they are), in one transaction; returns how many were added."""
        now = time.time()
        with self._tx() as c:
            if not c.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone():
                return 0
            have = {r["episode"] for r in c.execute(
                "SELECT episode FROM episode_metrics WHERE run_id = ?", (run_id,))}
            new = [(run_id, e, _dumps(dict(m)), now) for e, m in sorted(rows.items())
                   if e not in have]
            c.executemany("INSERT INTO episode_metrics (run_id, episode, metrics, recorded_at) "
                          "VALUES (?, ?, ?, ?)", new)
        return len(new)

    def episode_metrics(self, run_id: str, first: int = 0,
                        last: int | None = None) -> list[EpisodeMetrics]:
        """Rows of episodes ``first..last`` (inclusive; all when ``last`` is None)."""
        rows = self._read("SELECT * FROM episode_metrics WHERE run_id = ? AND episode >= ? "
                          "AND episode <= ? ORDER BY episode",
                          (run_id, first, last if last is not None else 2**62))
        return [EpisodeMetrics(r["run_id"], r["episode"], json.loads(r["metrics"]),
                               r["recorded_at"]) for r in rows]

    def episode_metrics_stamp(self, run_id: str, first: int, last: int) -> tuple[int, float]:
        """(row count, latest write time) of episodes ``first..last``: changes whenever
        a row there is added or merged into, so a body built from them can be cached."""
        row = self._read("SELECT COUNT(*) AS n, MAX(recorded_at) AS t FROM episode_metrics "
                         "WHERE run_id = ? AND episode >= ? AND episode <= ?",
                         (run_id, first, last))[0]
        return row["n"], row["t"] or 0.0

    def count_runs(self) -> dict[str, int]:
        rows = self._read("SELECT status, COUNT(*) AS n FROM runs GROUP BY status")
        out = dict.fromkeys(RUN_STATUSES, 0)
        out.update({r["status"]: r["n"] for r in rows})
        return out
