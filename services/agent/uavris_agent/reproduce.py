"""``uavris reproduce FIGURE --budget quick|full|paper --seeds N --out DIR``.

(``ris-gain``, the map of where the RIS adds >= 3 dB, is a channel sweep of its own:
:mod:`.ris_gain`.)

Every point of a figure (what they are: :mod:`.figures`) is an independent run:
train (for learners) then evaluate greedily (:mod:`.figure_point`). Points run in
worker processes (``spawn``, one torch thread each); each finished point is written
atomically to ``DIR/points/FIGURE/<point_id>.json``, so an interrupted reproduction
resumes without redoing finished points. Then, per figure, the tables and their
statistics (:mod:`.figure_data`) and the plots (:mod:`.figure_plots`): ``FIGURE.csv``
(every point with its seed and config hash), ``FIGURE-episodes.csv``, ``FIGURE.json``
(means with 95 % intervals over seeds and the paired differences, recomputable from
the CSVs), ``FIGURE.png``, ``FIGURE-training.png`` and ``configs/FIGURE/<id>.json``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from .figure_data import (
    CURVE_WINDOWS,
    EPISODE_COLUMNS,
    aggregate,
    episode_rows,
    paired_vs_best_constant,
    read_csv,
    rows_for,
    training_flatness,
    window_curves,
    write_csv,
    write_table,
)
from .figure_plots import plot, plot_training
from .figure_point import run_point
from .figures import (
    BUDGET_SPECS,
    BUDGETS,
    EVAL_SEED,
    FIGURES,
    GRIDS,
    MAX_SEEDS,
    SELECTION_SEED,
    Point,
    points_for,
)

RIS_GAIN = "ris-gain"  # the RIS-gain map (uavris_agent.ris_gain), not a paper figure
ALL_FIGURES = FIGURES + (RIS_GAIN,)


def _run_point_safe(point: Point, out_dir: str) -> tuple[Point, dict | None, str | None]:
    try:
        return point, run_point(point, out_dir), None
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
    out.mkdir(parents=True, exist_ok=True)
    bar = _progress(len(points), len(points) - len(todo), points[0].figure if points else "", progress)
    failures = []
    if gateway is not None and todo:
        from .fleet_reproduce import train_on_fleet

        # the trainings land in OUT/trained, where run_point finds them
        train_on_fleet(gateway, [p for p in todo if p.trains], out, progress=progress)
    try:
        # with a gateway only the evaluations are left, here and one after another
        if gateway is not None or workers <= 1 or len(todo) <= 1:
            outcomes = (_run_point_safe(p, str(out)) for p in todo)
            for point, res, err in outcomes:
                _record(out, point, res, err, results, failures)
                bar.update(1)
        else:
            ctx = mp.get_context("spawn")
            with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = [pool.submit(_run_point_safe, p, str(out)) for p in todo]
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


def reproduce(figure: str, budget: str, seeds: int, out_dir: str | Path, workers: int | None = None,
              progress: bool = True, grid_limit: int | None = None,
              train_episodes: int | None = None, gateway: str | None = None,
              grid: str | None = None) -> dict[str, Any]:
    """Run (or resume) one figure and write FIGURE.csv (a row per point and seed),
    FIGURE-episodes.csv (a row per evaluation episode), FIGURE.json (means with 95 %
    intervals over seeds, the paired differences to the best constant, the training
    curves' flatness), FIGURE.png, FIGURE-training.png and the configs.

    ``grid_limit`` keeps only the first N points per seed and ``train_episodes``
    overrides the budget's training length: both exist for the test suite's
    reduced grids, and both are recorded in the JSON. ``grid``: the short or long x
    grid instead of the budget's.
    """
    out = Path(out_dir)
    points = points_for(figure, budget, seeds, grid=grid)
    if grid_limit is not None:
        kept: dict[int, int] = {}
        selected = []
        for p in points:
            if kept.get(p.seed, 0) < grid_limit:
                kept[p.seed] = kept.get(p.seed, 0) + 1
                selected.append(p)
        points = selected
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
    rows = read_csv(out / f"{figure}.csv")
    aggregates = aggregate(window_curves(rows) if figure == "convergence" else rows)
    ep_rows = episode_rows(figure, points, results)
    paired_rows: list[dict] = []
    if ep_rows:
        write_table(out / f"{figure}-episodes.csv", ep_rows, EPISODE_COLUMNS)
        paired_rows = paired_vs_best_constant(read_csv(out / f"{figure}-episodes.csv"), rows)
    versions = {r["physics_version"] for r in rows}
    flatness = training_flatness(points, results)
    from .freshness import stamp

    summary = {"figure": figure, "budget": budget, "seeds": seeds,
               "curve_windows": CURVE_WINDOWS if figure == "convergence" else None,
               "grid": grid or BUDGET_SPECS[budget].grid, "grid_limit": grid_limit,
               "train_episodes_override": train_episodes, "points": len(points),
               "eval_seed": EVAL_SEED, "selection_seed": SELECTION_SEED,
               "aggregates": aggregates, "vs_best_constant": paired_rows,
               "training_flatness": flatness,
               "best_constants": {p.series + ("" if p.x is None else f" x={p.x}"):
                                  results[p.point_id]["best_constant"] for p in points
                                  if "best_constant" in results[p.point_id]},
               **stamp()}
    # one version for the whole figure, or none where cached points mix them
    summary["physics_version"] = versions.pop() if len(versions) == 1 else None
    _atomic_json(out / f"{figure}.json", summary)
    plot(figure, aggregates, out / f"{figure}.png", budget)
    if flatness:
        plot_training(figure, points, results, out / f"{figure}-training.png")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="uavris reproduce", description="Regenerate Figs. 6-11 "
                                 "and the RIS-gain map.")
    ap.add_argument("figure", help=f"one of {', '.join(ALL_FIGURES)}, all")
    ap.add_argument("--budget", default="quick",
                    help="quick (minutes) | full (hours; the D-DQN at its first plateau) | "
                         "paper (days; the D-DQN at the paper's scale, long x grids). "
                         "For ris-gain: quick is the coarse grid, full and paper the fine")
    ap.add_argument("--seeds", type=int, default=2,
                    help="training seeds (0, 10000, 20000, ...: no shared environment "
                         "stream)")
    ap.add_argument("--grid", default=None, choices=GRIDS,
                    help="the short (3 values) or long (5) x grid instead of the budget's")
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
    if not 1 <= args.seeds <= MAX_SEEDS:
        print(f"uavris reproduce: --seeds must be 1 to {MAX_SEEDS}", file=sys.stderr)
        return 2
    for name in figures:
        if name == RIS_GAIN:  # a channel sweep, not train-and-evaluate points
            from . import ris_gain

            summary = ris_gain.reproduce("quick" if args.budget == "quick" else "full",
                                         args.seeds, args.out,
                                         progress=not args.no_progress)
            print(f"{name}: {summary['points']} grid points -> "
                  f"{Path(args.out) / name}.{{csv,json,png}}")
            continue
        try:
            summary = reproduce(name, args.budget, args.seeds, args.out, args.workers,
                                progress=not args.no_progress, gateway=args.gateway,
                                grid=args.grid)
        except RuntimeError as exc:
            print(f"uavris reproduce: {name}: {exc}", file=sys.stderr)
            return 1
        print(f"{name}: {summary['points']} points -> {Path(args.out) / name}.{{csv,json,png}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
