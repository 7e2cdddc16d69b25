"""``uavris reproduce FIGURE --budget quick|full --seeds N --out DIR``.

(``ris-gain``, the map of where the RIS adds >= 3 dB, is a channel sweep of its own:
:mod:`.ris_gain`.)

Every point of a figure (see :mod:`.figures`) is an independent run: train
(for learners) then evaluate greedily on fresh seeds. Points run in worker
processes (``spawn``, one torch thread each); each finished point is written
atomically to ``DIR/points/FIGURE/<point_id>.json``, so an interrupted
reproduction resumes without redoing finished points. Then, per figure:
``FIGURE.csv`` (every point with its seed and config hash), ``FIGURE.json``
(means with 95 % confidence intervals over seeds, recomputable from the CSV),
``FIGURE.png`` and ``configs/FIGURE/<config_id>.json``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import json
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .figures import BUDGETS, FIGURE_TITLES, FIGURES, Point, points_for
from .stats import ci95_half_width  # re-exported for scripts/headline.py

RIS_GAIN = "ris-gain"  # the RIS-gain map (uavris_agent.ris_gain), not a paper figure
ALL_FIGURES = FIGURES + (RIS_GAIN,)
EVAL_SEED_OFFSET = 100_000  # evaluation episodes never reuse training seeds

# -- one point (runs in a worker) ---------------------------------------------------------


def _rollout(sim, agent) -> tuple[list[dict], list[float]]:
    """Drive a SimRun with an AgentRun; per-episode metrics and per-slot sum rates."""
    slots: list[float] = []
    rec = sim.start()
    while rec is not None:
        if rec.step > 0:
            slots.append(float(np.mean(rec.info["sum_rate_bps"])) / 1e6)
        actions = agent.on_record(rec)
        rec = sim.next_episode() if actions is None else sim.advance(actions)
    return agent.metrics, slots


def point_scenario(point: Point):
    """The point's scenario with what its algorithm needs (a 'controlled' RIS aligned for
    the references; a control scenario's 'random' or 'none' RIS is kept)."""
    from uavris_common.config import load_scenario

    from .learner import algo_scenario_overrides

    overrides = dict(point.overrides)
    base = load_scenario(point.scenario, overrides or None)
    overrides.update(algo_scenario_overrides(point.algo, overrides, base=base))
    return load_scenario(point.scenario, overrides)


def run_point(point: Point, work_dir: str,
              trained: tuple[list[dict], Any] | None = None) -> dict[str, Any]:
    """Train (unless ``trained`` = (train curve, policy state) came from elsewhere: the
    fleet, :mod:`.fleet_reproduce`) and evaluate one point."""
    import torch
    from uavris_sim.runner import SimRun

    from .learner import AgentRun
    from .train import load_checkpoint, train

    torch.set_num_threads(1)
    scenario = point_scenario(point)
    from uavris_sim.physics_version import PHYSICS_VERSION

    result: dict[str, Any] = {"point": point.key() | {"seed": point.seed},
                              "point_id": point.point_id, "config_id": point.config_id,
                              "scenario_hash": scenario.stable_hash(),
                              "physics_version": PHYSICS_VERSION}
    run_dir = Path(work_dir) / point.point_id
    policy_state = None
    if trained is not None:
        result["train_curve"], policy_state = trained
    elif point.train_episodes > 0:
        res = train(scenario, point.algo, point.train_episodes, point.seed, run_dir,
                    num_envs=point.num_envs, options=point.options or None, force=True,
                    progress=False, checkpoint_every=max(point.train_episodes, 1))
        result["train_curve"] = [{k: row[k] for k in CURVE_KEYS} for row in res.metrics]
        policy_state = load_checkpoint(run_dir / "checkpoint.pt")["agent"]["policy"]
    if point.kind == "curve":
        shutil.rmtree(run_dir, ignore_errors=True)
        return result
    sim = SimRun(scenario, point.num_envs, point.seed + EVAL_SEED_OFFSET, point.eval_episodes)
    agent = AgentRun(sim.spec(), point.algo, point.options or None, point.seed,
                     learn=False, explore=False)
    if policy_state is not None:
        agent.policy.load_state_dict(policy_state)
    metrics, slots = _rollout(sim, agent)
    result["eval"] = {
        key: float(np.mean([m[key] for m in metrics]))
        for key in ("energy_j", "satisfied_fraction", "sum_rate_mbps", "reward", "mean_power_w")
    }
    if point.kind == "slots":
        length = scenario.episode.length_slots
        result["slots"] = slots[:length]
    shutil.rmtree(run_dir, ignore_errors=True)
    return result


CURVE_KEYS = ("episode", "energy_j", "reward", "satisfied_fraction")


def _run_point_safe(point: Point, work_dir: str,
                    trained: tuple[list[dict], Any] | None = None
                    ) -> tuple[Point, dict | None, str | None]:
    try:
        return point, run_point(point, work_dir, trained), None
    except Exception as exc:  # reported per point; the others go on
        return point, None, f"{type(exc).__name__}: {exc}"


# -- orchestration ------------------------------------------------------------------------


def _atomic_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1, default=float)
    os.replace(tmp, path)


def _progress(total: int, initial: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="pt", disable=not enabled,
                file=sys.stderr, dynamic_ncols=True)


def run_points(points: list[Point], out: Path, workers: int, progress: bool,
               gateway: str | None = None) -> dict[str, dict]:
    """Run the points not finished yet; return {point_id: result} for all. With
    ``gateway`` the training runs go to that gateway's fleet (one sweep) and only the
    greedy evaluations run here."""
    results: dict[str, dict] = {}
    todo: list[Point] = []
    for p in points:
        path = out / "points" / p.figure / f"{p.point_id}.json"
        if path.is_file():
            try:
                results[p.point_id] = json.loads(path.read_text())
                continue
            except json.JSONDecodeError:
                pass  # a torn file is redone
        todo.append(p)
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    bar = _progress(len(points), len(points) - len(todo), points[0].figure if points else "", progress)
    failures = []
    trained: dict[str, tuple[list[dict], Any]] = {}
    if gateway is not None and todo:
        from .fleet_reproduce import train_on_fleet

        trained = train_on_fleet(gateway, [p for p in todo if p.train_episodes > 0],
                                 progress=progress)
    try:
        if gateway is not None:
            for p in todo:
                _record(out, *_run_point_safe(p, str(work), trained.get(p.point_id)),
                        results, failures)
                bar.update(1)
        elif workers <= 1 or len(todo) <= 1:
            outcomes = (_run_point_safe(p, str(work)) for p in todo)
            for point, res, err in outcomes:
                _record(out, point, res, err, results, failures)
                bar.update(1)
        else:
            ctx = mp.get_context("spawn")
            with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = [pool.submit(_run_point_safe, p, str(work)) for p in todo]
                for fut in cf.as_completed(futures):
                    point, res, err = fut.result()
                    _record(out, point, res, err, results, failures)
                    bar.update(1)
    finally:
        bar.close()
    if failures:
        msg = "; ".join(f"{p.series} x={p.x} seed={p.seed}: {e}" for p, e in failures[:5])
        raise RuntimeError(f"{len(failures)} point(s) failed: {msg}")
    return results


def _record(out, point, res, err, results, failures) -> None:
    if err is not None:
        failures.append((point, err))
        return
    _atomic_json(out / "points" / point.figure / f"{point.point_id}.json", res)
    results[point.point_id] = res


# -- tables, aggregates and plots ----------------------------------------------------------

CSV_COLUMNS = ("figure", "series", "x", "seed", "algo", "scenario", "config_id",
               "scenario_hash", "index", "energy_j", "satisfied_fraction", "sum_rate_mbps",
               "reward", "physics_version")


def rows_for(figure: str, points: list[Point], results: dict[str, dict]) -> list[dict]:
    rows = []
    for p in points:
        r = results[p.point_id]
        base = {"figure": figure, "series": p.series, "x": p.x, "seed": p.seed, "algo": p.algo,
                "scenario": p.scenario, "config_id": p.config_id,
                "scenario_hash": r["scenario_hash"],
                # a point cached by an older sitting keeps the version it was made with
                "physics_version": r.get("physics_version")}
        if p.kind == "curve":
            for c in r["train_curve"]:
                rows.append(base | {"index": int(c["episode"]), "energy_j": c["energy_j"],
                                    "satisfied_fraction": c["satisfied_fraction"],
                                    "sum_rate_mbps": None, "reward": c["reward"]})
        elif p.kind == "slots":
            for t, rate in enumerate(r["slots"]):
                rows.append(base | {"index": t + 1, "energy_j": None, "satisfied_fraction": None,
                                    "sum_rate_mbps": rate, "reward": None})
        else:
            e = r["eval"]
            rows.append(base | {"index": None, "energy_j": e["energy_j"],
                                "satisfied_fraction": e["satisfied_fraction"],
                                "sum_rate_mbps": e["sum_rate_mbps"], "reward": e["reward"]})
    return rows


def write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if row.get(k) is None else row[k]) for k in CSV_COLUMNS})
    os.replace(tmp, path)


def read_csv(path: Path) -> list[dict]:
    def conv(k, v):
        if v == "":
            return None
        if k in ("seed", "index", "physics_version"):
            return int(v)
        if k in ("x", "energy_j", "satisfied_fraction", "sum_rate_mbps", "reward"):
            return float(v)
        return v

    with path.open() as f:
        return [{k: conv(k, v) for k, v in row.items()} for row in csv.DictReader(f)]


def aggregate(rows: list[dict]) -> list[dict]:
    """Mean and 95 % CI over seeds for every (series, x, index) and metric."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["series"], row["x"], row["index"]), []).append(row)
    out = []
    for (series, x, index), members in groups.items():
        agg: dict[str, Any] = {"series": series, "x": x, "index": index,
                               "seeds": sorted(m["seed"] for m in members)}
        for metric in ("energy_j", "satisfied_fraction", "sum_rate_mbps", "reward"):
            vals = [m[metric] for m in members if m[metric] is not None]
            if vals:
                agg[metric] = {"mean": float(np.mean(vals)), "ci95": ci95_half_width(vals),
                               "n": len(vals)}
        out.append(agg)
    return out


def plot(figure: str, aggregates: list[dict], path: Path, budget: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    title, xlabel, ylabel = FIGURE_TITLES[figure]
    metric = "sum_rate_mbps" if figure == "rate-over-time" else "energy_j"
    fig, ax = plt.subplots(figsize=(7, 4.5))
    series = list(dict.fromkeys(a["series"] for a in aggregates))
    if figure in ("ablation", "energy-models"):
        means = [next(a for a in aggregates if a["series"] == s)[metric] for s in series]
        ax.bar(range(len(series)), [m["mean"] for m in means],
               yerr=[m["ci95"] or 0.0 for m in means], capsize=4)
        ax.set_xticks(range(len(series)), series, rotation=20, ha="right", fontsize=8)
    else:
        xkey = "index" if figure in ("convergence", "rate-over-time") else "x"
        for s in series:
            pts = sorted((a for a in aggregates if a["series"] == s and metric in a),
                         key=lambda a: a[xkey])
            xs = [a[xkey] for a in pts]
            ys = np.array([a[metric]["mean"] for a in pts])
            ci = np.array([np.nan if a[metric]["ci95"] is None else a[metric]["ci95"]
                           for a in pts])
            ax.plot(xs, ys, marker="o" if len(xs) < 20 else None, label=s)
            if np.isfinite(ci).any():
                ax.fill_between(xs, ys - np.nan_to_num(ci), ys + np.nan_to_num(ci), alpha=0.2)
        ax.legend(fontsize=8)
    ax.set_title(f"{title} (budget: {budget})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def reproduce(figure: str, budget: str, seeds: int, out_dir: str | Path, workers: int | None = None,
              progress: bool = True, grid_limit: int | None = None,
              train_episodes: int | None = None, gateway: str | None = None) -> dict[str, Any]:
    """Run (or resume) one figure and write its CSV, JSON, PNG and configs.

    ``grid_limit`` keeps only the first N points per seed and ``train_episodes``
    overrides the budget's training length: both exist for the test suite's
    reduced grids, and both are recorded in the JSON.
    """
    out = Path(out_dir)
    points = points_for(figure, budget, seeds)
    if grid_limit is not None:
        per_seed = len(points) // seeds
        points = [p for i, p in enumerate(points) if i % per_seed < grid_limit]
    if train_episodes is not None:
        from dataclasses import replace

        points = [replace(p, train_episodes=train_episodes if p.train_episodes else 0)
                  for p in points]
    workers = workers or os.cpu_count() or 1
    results = run_points(points, out, workers, progress, gateway)
    for p in points:
        _atomic_json(out / "configs" / figure / f"{p.config_id}.json", p.key())
    rows = rows_for(figure, points, results)
    write_csv(out / f"{figure}.csv", rows)
    aggregates = aggregate(read_csv(out / f"{figure}.csv"))
    versions = {r["physics_version"] for r in rows}
    summary = {"figure": figure, "budget": budget, "seeds": seeds, "grid_limit": grid_limit,
               "train_episodes_override": train_episodes, "points": len(points),
               # one version for the whole figure, or none where cached points mix them
               "physics_version": versions.pop() if len(versions) == 1 else None,
               "aggregates": aggregates}
    _atomic_json(out / f"{figure}.json", summary)
    plot(figure, aggregates, out / f"{figure}.png", budget)
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="uavris reproduce", description="Regenerate Figs. 6-11 "
                                 "and the RIS-gain map.")
    ap.add_argument("figure", help=f"one of {', '.join(ALL_FIGURES)}, all")
    ap.add_argument("--budget", default="quick",
                    help="quick | full (for ris-gain: the coarse or the fine grid)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--gateway", default=None, metavar="URL",
                    help="train on that gateway's fleet (one sweep), evaluate here; the "
                         "numbers are the in-process ones")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    figures = list(ALL_FIGURES) if args.figure == "all" else [args.figure]
    for name in figures:
        if name not in ALL_FIGURES:
            print(f"uavris reproduce: unknown figure {name!r}; allowed: "
                  f"{', '.join(ALL_FIGURES)}, all", file=sys.stderr)
            return 2
    if args.budget not in BUDGETS:
        print(f"uavris reproduce: unknown budget {args.budget!r}; allowed: {', '.join(BUDGETS)}",
              file=sys.stderr)
        return 2
    if args.seeds < 1:
        print("uavris reproduce: --seeds must be >= 1", file=sys.stderr)
        return 2
    for name in figures:
        if name == RIS_GAIN:  # a channel sweep, not train-and-evaluate points
            from . import ris_gain

            summary = ris_gain.reproduce(args.budget, args.seeds, args.out,
                                         progress=not args.no_progress)
            print(f"{name}: {summary['points']} grid points -> "
                  f"{Path(args.out) / name}.{{csv,json,png}}")
            continue
        try:
            summary = reproduce(name, args.budget, args.seeds, args.out, args.workers,
                                progress=not args.no_progress, gateway=args.gateway)
        except RuntimeError as exc:
            print(f"uavris reproduce: {name}: {exc}", file=sys.stderr)
            return 1
        print(f"{name}: {summary['points']} points -> {Path(args.out) / name}.{{csv,json,png}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
