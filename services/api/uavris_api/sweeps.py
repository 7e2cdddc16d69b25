"""Sweeps: one request, one queued run per point (grid cell x algorithm x seed).

``plan`` expands and checks a request (every grid value, and every cell, must make a
valid scenario; the options must fit each algorithm: errors name the field, for a
422); ``summary`` derives a sweep's status and progress from its runs and, per cell
and algorithm, the mean and 95 % t-interval over seeds of each final metric (the last
episode's row; ``uavris_common.stats``, torch-free); ``results_csv`` is one row per run.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import secrets
from datetime import datetime, timezone
from typing import Any

from uavris_common.algorithms import OptionsInvalid, algo_scenario_overrides, check_options
from uavris_common.config import ScenarioConfig, ScenarioError, load_scenario
from uavris_common.control import new_run_id
from uavris_common.stats import mean_ci

from .fleet_store import FleetStore, SweepRecord
from .store import RunRecord, Store

MAX_RUNS = 1000  # points of one sweep
#: per-episode columns that are bookkeeping, not results
NOT_RESULTS = frozenset({"episode", "episodes_done", "env_steps_per_s", "steps_per_s",
                         "run_env_steps_per_s", "lr", "epsilon", "loss", "wall_s",
                         "env_steps"})


class PlanError(ValueError):
    """A sweep request that cannot be run: ``errors`` in FastAPI's 422 shape."""

    def __init__(self, errors: list[dict[str, Any]]):
        super().__init__("; ".join(e["msg"] for e in errors))
        self.errors = errors


def new_sweep_id() -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return f"sweep-{stamp}-{secrets.token_hex(3)}"


def cell_label(cell: dict[str, Any]) -> str:
    return ",".join(f"{k}={v}" for k, v in cell.items()) or "base"


def _err(loc: tuple, msg: str, kind: str = "value_error") -> dict[str, Any]:
    return {"loc": ("body", *loc), "msg": msg, "type": kind}


def cells_of(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*grid.values())]


def plan(base: ScenarioConfig, scenario_name: str, body: Any) -> list[tuple[dict, dict]]:
    """``(create_run kwargs, point)`` per run of the sweep ``body`` (a SweepCreate) on
    ``base``; PlanError naming the field otherwise."""
    errors: list[dict[str, Any]] = []
    for key, values in body.grid.items():
        for i, value in enumerate(values):
            try:
                load_scenario(base, {key: value})
            except ScenarioError as exc:
                errors.append(_err(("grid", key, i), f"grid.{key}[{i}] = {value!r}: {exc}"))
    for algo, opts in body.options.items():
        if algo not in body.algorithms:
            errors.append(_err(("options", algo), f"options.{algo}: not one of the sweep's "
                                                  f"algorithms {body.algorithms}"))
            continue
        try:
            check_options(algo, opts)
        except OptionsInvalid as exc:
            errors += [_err(("options", algo, *e["loc"]),
                            f"options.{algo}.{'.'.join(map(str, e['loc']))}: {e['msg']}",
                            e["type"]) for e in exc.errors]
    cells = cells_of(body.grid)
    total = len(cells) * len(body.algorithms) * len(body.seeds)
    if total > MAX_RUNS:
        errors.append(_err(("grid",), f"the sweep has {total} runs (cells x algorithms x "
                                      f"seeds); at most {MAX_RUNS}"))
    if errors:
        raise PlanError(errors)
    out = []
    for cell in cells:
        try:
            cell_cfg = load_scenario(base, dict(cell) or None)
        except ScenarioError as exc:
            raise PlanError([_err(("grid",), f"cell {cell_label(cell)}: {exc}")]) from None
        for algo in body.algorithms:
            auto = algo_scenario_overrides(algo, cell, base=cell_cfg)
            config = load_scenario(base, {**cell, **auto} or None)
            for seed in body.seeds:
                kw = dict(run_id=new_run_id(), scenario_name=scenario_name,
                          scenario_config=config.model_dump(mode="json"), algorithm=algo,
                          episodes=body.episodes, seed=seed, num_envs=body.num_envs,
                          options=dict(body.options.get(algo, {})), knobs=body.knobs())
                out.append((kw, {"cell": cell, "algorithm": algo, "seed": seed}))
    return out


def final_metrics(store: Store, run: RunRecord) -> dict[str, float]:
    """The last episode's row of a completed run (its final metrics); {} otherwise."""
    if run.status != "completed":
        return {}
    rows = store.episode_metrics(run.id, max(run.episodes - 1, 0))
    if not rows:
        return {}
    return {k: float(v) for k, v in rows[-1].metrics.items()
            if k not in NOT_RESULTS and math.isfinite(float(v))}


def sweep_status(sweep: SweepRecord, statuses: list[str]) -> str:
    terminal = all(s in ("completed", "failed", "stopped") for s in statuses)
    if sweep.stopped and terminal:
        return "stopped"
    if terminal:
        return "failed" if any(s != "completed" for s in statuses) else "completed"
    if all(s == "queued" for s in statuses):
        return "queued"
    return "running"


def summary(fleet: FleetStore, sweep: SweepRecord) -> dict[str, Any]:
    store = fleet.store
    points = fleet.sweep_runs(sweep.id)
    runs = {p.run_id: store.get_run(p.run_id) for p in points}
    statuses = [runs[p.run_id].status for p in points if runs[p.run_id] is not None]
    counts = {s: statuses.count(s) for s in ("queued", "running", "completed", "failed",
                                             "stopped")}
    episodes_done = sum(min(r.episode, r.episodes) for r in runs.values() if r is not None)
    episodes_total = sum(r.episodes for r in runs.values() if r is not None)
    groups: dict[tuple[str, str], dict[str, Any]] = {}
    for p in points:
        run = runs[p.run_id]
        g = groups.setdefault((cell_label(p.cell), p.algorithm), {
            "cell": p.cell, "label": cell_label(p.cell), "algorithm": p.algorithm,
            "runs": 0, "completed": 0, "values": {}})
        g["runs"] += 1
        final = final_metrics(store, run) if run is not None else {}
        if final:
            g["completed"] += 1
        for k, v in final.items():
            g["values"].setdefault(k, []).append(v)
    cells = []
    for g in groups.values():
        metrics = {}
        for k, vals in sorted(g.pop("values").items()):
            mean, half = mean_ci(vals)
            metrics[k] = {"mean": mean, "ci95": half, "n": len(vals)}
        cells.append({**g, "metrics": metrics})
    return {"id": sweep.id, "status": sweep_status(sweep, statuses),
            "created_at": sweep.created_at, "request": sweep.request,
            "progress": {"runs": len(points), **counts, "episodes_done": episodes_done,
                         "episodes_total": episodes_total},
            "runs": [{"run_id": p.run_id, "cell": p.cell, "algorithm": p.algorithm,
                      "seed": p.seed, "status": runs[p.run_id].status
                      if runs[p.run_id] is not None else "failed",
                      "sim_node": getattr(runs[p.run_id], "sim_node", None)}
                     for p in points],
            "cells": cells}


def results_csv(fleet: FleetStore, sweep: SweepRecord) -> str:
    """One row per run: cell, grid values, algorithm, seed, run id, status, final metrics
    (floats written as their shortest exact round trip)."""
    store = fleet.store
    points = fleet.sweep_runs(sweep.id)
    grid_keys = list(sweep.request.get("grid", {}))
    rows = []
    for p in points:
        run = store.get_run(p.run_id)
        rows.append((p, run, final_metrics(store, run) if run is not None else {}))
    columns = sorted({k for _, _, m in rows for k in m})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["cell", *grid_keys, "algorithm", "seed", "run_id", "status", *columns])
    for p, run, m in rows:
        w.writerow([cell_label(p.cell), *(p.cell.get(k) for k in grid_keys), p.algorithm,
                    p.seed, p.run_id, run.status if run is not None else "",
                    *(repr(m[c]) if c in m else "" for c in columns)])
    return buf.getvalue()
