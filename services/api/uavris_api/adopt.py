"""Runs the gateway did not start: what a node says of one, and the metrics on disk.

``record_of`` turns a node's ``describe_run`` reply into what the store needs to list
the run (``Store.adopt_run`` / ``reopen_run``); ``backfill_metrics`` adds the metrics
rows of episodes that finished while the gateway was not listening, from the agent's
``metrics.csv`` in the run folder (one row per episode, written as episodes end).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from uavris_common.config import ScenarioConfig
from uavris_common.control import RunRequest
from uavris_common.messages import ControlReply
from uavris_common.retention import RETENTION_KNOBS
from uavris_common.settings import METRICS_FILE, run_dir

from .store import Store

KNOBS = ("telemetry_every", "log_envs", "log_episodes", "checkpoint_every", *RETENTION_KNOBS,
         "shadow_twin")


@dataclass(frozen=True)
class NodeRun:
    """One attempt of a run as a node describes it."""

    request: RunRequest
    assignment_id: str
    sim_node: str | None
    agent_node: str | None
    state: str
    episode: int

    @property
    def episodes(self) -> int:
        return self.request.episodes

    def create_args(self) -> dict[str, Any]:
        req = self.request
        return dict(run_id=req.run_id, scenario_name=str(req.scenario.get("name") or "unnamed"),
                    scenario_config=req.scenario, algorithm=req.algorithm,
                    episodes=req.episodes, seed=req.seed, num_envs=req.num_envs,
                    options=req.options, knobs={k: getattr(req, k) for k in KNOBS},
                    assignment_id=self.assignment_id, sim_node=self.sim_node,
                    agent_node=self.agent_node, episode=self.episode)


def record_of(reply: ControlReply) -> NodeRun | None:
    """The run of an ``ok`` describe_run reply; None if it does not hold together (the
    gateway shows a run only with a config it can validate)."""
    p = reply.payload
    try:
        request = RunRequest.model_validate(p.get("request"))
        ScenarioConfig.model_validate(request.scenario)
    except ValidationError:
        return None
    assignment, peer, state = p.get("assignment_id"), p.get("peer"), p.get("state")
    episode = p.get("episode", 0)
    if request.run_id != reply.run_id or not isinstance(assignment, str) \
            or not isinstance(state, str) or not isinstance(peer, str) \
            or isinstance(episode, bool) or not isinstance(episode, int):
        return None
    sim, agent = (reply.node_id, peer) if reply.node_kind == "sim" else (peer, reply.node_id)
    return NodeRun(request, assignment, sim, agent, state, max(0, episode))


def read_metrics_csv(path: Path) -> dict[int, dict[str, float]]:
    """``episode -> {column: value}``, finite numbers only; {} when there is no file."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        return {}
    out: dict[int, dict[str, float]] = {}
    for row in rows:
        try:
            episode = int(row.get("episode", ""))
        except ValueError:
            continue  # a torn last line
        values = {}
        for key, text in row.items():
            if key in (None, "episode"):
                continue
            try:
                value = float(text)
            except (TypeError, ValueError):
                continue
            if math.isfinite(value):
                values[key] = value
        if episode >= 0 and values:
            out[episode] = values
    return out


def backfill_metrics(store: Store, data_dir: Path | str, run_id: str) -> int:
    """Add the rows of ``metrics.csv`` that the store lacks; returns how many."""
    rows = read_metrics_csv(run_dir(data_dir, run_id) / METRICS_FILE)
    return store.fill_episodes(run_id, rows) if rows else 0
