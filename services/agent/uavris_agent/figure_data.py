"""A reproduced figure's numbers: its CSV tables (a row per point and seed, a row per
evaluation episode), the means with 95 % intervals over seeds, the paired differences
to the best constant and the training curves' flatness."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import numpy as np

from .figures import Point
from .stats import ci95_half_width


CSV_COLUMNS = ("figure", "series", "group", "policy", "x", "seed", "algo", "scenario",
               "config_id", "scenario_hash", "index", "energy_j", "satisfied_fraction",
               "sum_rate_mbps", "reward", "physics_version")
# one row per evaluation episode of every energy point: the paired differences are
# recomputable from it
EPISODE_COLUMNS = ("figure", "series", "x", "seed", "scenario_hash", "eval_seed", "episode",
                   "return", "energy_j", "satisfied", "sum_rate_mbps", "physics_version")
METRICS = ("energy_j", "satisfied_fraction", "sum_rate_mbps", "reward")


def rows_for(figure: str, points: list[Point], results: dict[str, dict]) -> list[dict]:
    rows = []
    for p in points:
        r = results[p.point_id]
        base = {"figure": figure, "series": p.series, "group": p.group, "policy": p.policy,
                "x": p.x, "seed": p.seed, "algo": p.algo, "scenario": p.scenario,
                "config_id": p.config_id, "scenario_hash": r["scenario_hash"],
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


def episode_rows(figure: str, points: list[Point], results: dict[str, dict]) -> list[dict]:
    rows = []
    for p in points:
        r = results[p.point_id]
        ep = r.get("episodes")
        if ep is None:
            continue
        for i, ret in enumerate(ep["returns"]):
            rows.append({"figure": figure, "series": p.series, "x": p.x, "seed": p.seed,
                         "scenario_hash": r["scenario_hash"], "eval_seed": r["eval_seed"],
                         "episode": i, "return": ret, "energy_j": ep["energy_j"][i],
                         "satisfied": ep["satisfied"][i],
                         "sum_rate_mbps": ep["sum_rate_mbps"][i],
                         "physics_version": r.get("physics_version")})
    return rows


def write_table(path: Path, rows: list[dict], columns: tuple[str, ...]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if row.get(k) is None else row[k]) for k in columns})
    os.replace(tmp, path)


def write_csv(path: Path, rows: list[dict]) -> None:
    write_table(path, rows, CSV_COLUMNS)


_INTS = ("seed", "index", "physics_version", "episode", "eval_seed")
_FLOATS = ("x", "energy_j", "satisfied_fraction", "sum_rate_mbps", "reward", "return",
           "satisfied")


def read_csv(path: Path) -> list[dict]:
    def conv(k, v):
        if v == "":
            return None
        if k in _INTS:
            return int(v)
        if k in _FLOATS:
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
        for key in ("group", "policy"):
            if key in members[0]:
                agg[key] = members[0][key]
        for metric in METRICS:
            vals = [m[metric] for m in members if m[metric] is not None]
            if vals:
                agg[metric] = {"mean": float(np.mean(vals)), "ci95": ci95_half_width(vals),
                               "n": len(vals)}
        out.append(agg)
    return out


CURVE_WINDOWS = 100  # a long training curve's JSON and plot: means over this many windows


def window_curves(rows: list[dict], windows: int = CURVE_WINDOWS) -> list[dict]:
    """Curve rows (one per training round) as means over consecutive blocks of rounds,
    per series and seed, at most ``windows`` blocks; a block's index is its last round."""
    by: dict[tuple, list[dict]] = {}
    for r in rows:
        by.setdefault((r["series"], r["x"], r["seed"]), []).append(r)
    out = []
    for members in by.values():
        members.sort(key=lambda r: r["index"])
        w = max(1, -(-len(members) // windows))
        for i in range(0, len(members), w):
            block = members[i:i + w]
            row = dict(block[-1])
            for metric in METRICS:
                vals = [b[metric] for b in block if b[metric] is not None]
                row[metric] = float(np.mean(vals)) if vals else None
            out.append(row)
    return out


def paired_vs_best_constant(episodes: list[dict], rows: list[dict]) -> list[dict]:
    """Per point (series, x, seed) of an environment that has a best constant: the mean
    paired difference (point - best constant) over the shared evaluation episodes, with
    its 95 % interval, of the return, the energy (J) and the satisfied fraction."""
    from .stats import mean_ci

    policy_of = {(r["series"], r["x"]): r.get("policy") for r in rows}
    by_point: dict[tuple, list[dict]] = {}
    for e in episodes:
        by_point.setdefault((e["series"], e["x"], e["seed"]), []).append(e)
    blind = {(k[1], eps[0]["scenario_hash"], eps[0]["eval_seed"]): (k, eps)
             for k, eps in by_point.items() if policy_of.get(k[:2]) == "best constant"}
    out = []
    for (series, x, seed), eps in by_point.items():
        ref = blind.get((x, eps[0]["scenario_hash"], eps[0]["eval_seed"]))
        if ref is None or ref[0][0] == series:
            continue
        ref_eps = {e["episode"]: e for e in ref[1]}
        if set(ref_eps) != {e["episode"] for e in eps}:
            raise ValueError(f"{series} x={x} seed={seed}: not the best constant's episodes")
        row: dict[str, Any] = {"series": series, "x": x, "seed": seed,
                               "best_constant": ref[0][0]}
        for key in ("return", "energy_j", "satisfied"):
            m, h = mean_ci(np.array([e[key] - ref_eps[e["episode"]][key] for e in eps]))
            row[key] = {"mean": m, "ci95": h,
                        "excludes_zero": bool(h is not None and abs(m) > h)}
        out.append(row)
    return out


def training_flatness(points: list[Point], results: dict[str, dict]) -> list[dict]:
    """Per trained point: the training return (with exploration) over the last fifth
    of its rounds against the fifth before; ``flat`` where the 95 % interval of that
    change holds 0 (a curve still moving says so)."""
    from .stats import welch_ci

    out = []
    for p in points:
        curve = results[p.point_id].get("train_curve")
        if not curve or len(curve) < 10:
            continue
        rewards = np.array([c["reward"] for c in curve], dtype=np.float64)
        fifth = len(rewards) // 5
        last, prev = rewards[-fifth:], rewards[-2 * fifth:-fifth]
        m, h = welch_ci(last, prev)
        out.append({"series": p.series, "x": p.x, "seed": p.seed, "rounds": len(rewards),
                    "first_fifth_return": float(rewards[:fifth].mean()),
                    "previous_fifth_return": float(prev.mean()),
                    "last_fifth_return": float(last.mean()),
                    "last_minus_previous": {"mean": m, "ci95": h},
                    "flat": bool(h is not None and abs(m) <= h)})
    return out
