"""``uavris reproduce FIGURE --budget quick|full|paper --seeds N --out DIR``.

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
import hashlib
import json
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .figures import (
    BEST_CONSTANT,
    BUDGET_SPECS,
    BUDGETS,
    EVAL_SEED,
    FIGURE_TITLES,
    FIGURES,
    GRIDS,
    MAX_SEEDS,
    SELECTION_SEED,
    Point,
    points_for,
)
from .stats import ci95_half_width  # re-exported for scripts/headline.py

RIS_GAIN = "ris-gain"  # the RIS-gain map (uavris_agent.ris_gain), not a paper figure
ALL_FIGURES = FIGURES + (RIS_GAIN,)
TRAIN_CHECKPOINT_EVERY = 100  # rounds between a point's training checkpoints

# -- one point (runs in a worker) ---------------------------------------------------------


def point_scenario(point: Point):
    """The environment a point plays: its scenario with what its algorithm needs (a
    'controlled' RIS aligned for the references; a control scenario's 'random' or 'none'
    RIS is kept). The best constant plays the paper's D-DQN's environment."""
    from uavris_common.config import load_scenario

    from .learner import algo_scenario_overrides

    algo = "ddqn" if point.algo == BEST_CONSTANT else point.algo
    overrides = dict(point.overrides)
    base = load_scenario(point.scenario, overrides or None)
    overrides.update(algo_scenario_overrides(algo, overrides, base=base))
    return load_scenario(point.scenario, overrides)


def train_id(point: Point, env) -> str:
    """Points of several figures that train the same algorithm in the same environment
    (by its hash, whatever overrides spelled it) with the same seed and length share
    one run."""
    key = {"algo": point.algo, "environment_hash": env.stable_hash(),
           "options": point.options, "seed": point.seed,
           "train_episodes": point.train_episodes, "num_envs": point.num_envs}
    blob = json.dumps(key, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def _train(point: Point, env, out_dir: Path) -> tuple[list[dict], Any]:
    """(train curve, policy state) of the point's training run, trained once per
    ``train_id`` into ``OUT/trained`` (a lock makes a second worker wait for the first);
    an interrupted run continues from its last checkpoint."""
    import fcntl

    import torch

    from .run_files import CHECKPOINT_NAME
    from .train import _checkpoint_scenario, load_checkpoint, train

    tid = train_id(point, env)
    store = out_dir / "trained"
    store.mkdir(parents=True, exist_ok=True)
    done = store / f"{tid}.pt"
    with open(store / f"{tid}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            run_dir = out_dir / "work" / tid
            every = max(1, min(point.train_episodes, TRAIN_CHECKPOINT_EVERY))
            if (run_dir / CHECKPOINT_NAME).is_file():
                res = train(None, episodes=point.train_episodes, out_dir=run_dir,
                            resume=True, progress=False, checkpoint_every=every,
                            device="cpu")
            else:
                # the trainer adds the algorithm's settings as point_scenario does
                res = train(point.scenario, point.algo, point.train_episodes, point.seed,
                            run_dir, num_envs=point.num_envs,
                            options=point.options or None,
                            overrides=dict(point.overrides) or None, force=True,
                            progress=False, checkpoint_every=every, device="cpu")
            curve = [{k: row[k] for k in CURVE_KEYS} for row in res.metrics]
            ckpt = load_checkpoint(run_dir / CHECKPOINT_NAME)
            trained_in = _checkpoint_scenario(ckpt).stable_hash()
            if trained_in != env.stable_hash():
                raise RuntimeError(f"{point.series}: trained in environment {trained_in}, "
                                   f"evaluated in {env.stable_hash()}")
            save_trained(out_dir, tid, curve, ckpt["agent"]["policy"], env)
            shutil.rmtree(run_dir, ignore_errors=True)
        saved = torch.load(done, map_location="cpu", weights_only=False)
    return saved["curve"], saved["policy"]


def save_trained(out_dir: Path, tid: str, curve: list[dict], policy_state: Any, env) -> Path:
    """Store one finished training (``OUT/trained/<train_id>.pt``, atomically)."""
    import torch

    done = Path(out_dir) / "trained" / f"{tid}.pt"
    done.parent.mkdir(parents=True, exist_ok=True)
    tmp = done.with_suffix(".pt.tmp")
    torch.save({"curve": curve, "policy": policy_state, "train_id": tid,
                "environment_hash": env.stable_hash()}, tmp)
    os.replace(tmp, done)
    return done


def _actor(point: Point, env, policy_state: Any, result: dict[str, Any]):
    """Who plays the point's evaluation: the best constant (searched here, on the
    selection seed), or the point's policy (with its trained weights)."""
    from .actors import ConstantActor, PolicyActor, spec_of
    from .learner import make_policy

    n = point.eval_num_envs
    if point.algo == BEST_CONSTANT:
        from .protocol import ProtocolSettings, search_constant

        settings = ProtocolSettings(eval_seed=EVAL_SEED, selection_seed=SELECTION_SEED,
                                    num_envs=n)
        best = search_constant(env, settings)
        result["best_constant"] = {k: best[k] for k in ("action", "action_names",
                                                          "described", "searched")}
        return ConstantActor(best["action"], n)
    policy = make_policy(point.algo, spec_of(env, n), point.options or None, point.seed)
    if policy_state is not None:
        policy.load_state_dict(policy_state)
    return PolicyActor(policy)


def run_point(point: Point, work_dir: str,
              trained: tuple[list[dict], Any] | None = None,
              eval_seed: int = EVAL_SEED) -> dict[str, Any]:
    """Train (unless ``trained`` = (train curve, policy state) came from elsewhere: the
    fleet, :mod:`.fleet_reproduce`) and evaluate one point greedily on the evaluation
    episodes every point shares (rows ``eval_seed + r``)."""
    import torch
    from uavris_sim.physics_version import PHYSICS_VERSION

    from .episodes import play

    torch.set_num_threads(1)
    env = point_scenario(point)
    result: dict[str, Any] = {"point": point.key() | {"seed": point.seed},
                              "point_id": point.point_id, "config_id": point.config_id,
                              "scenario_hash": env.stable_hash(),
                              "physics_version": PHYSICS_VERSION}
    policy_state = None
    if trained is not None:
        result["train_curve"], policy_state = trained
    elif point.trains:
        result["train_curve"], policy_state = _train(point, env, Path(work_dir).parent)
    if point.kind == "curve":
        return result
    actor = _actor(point, env, policy_state, result)
    length = int(env.episode.length_slots)
    n = point.eval_num_envs
    rate_sum = np.zeros((point.eval_episodes, n))  # per episode: sum over slots, Mbit/s
    slot_rates = np.zeros((point.eval_episodes, length))  # per slot: mean over rows

    def on_slot(r: int, t: int, info: dict[str, Any]) -> None:
        rate = np.asarray(info["sum_rate_bps"], dtype=np.float64) / 1e6
        rate_sum[r] += rate
        slot_rates[r, t] = rate.mean()

    res = play(env, actor, eval_seed, point.eval_episodes, n, on_slot=on_slot)[0]
    per_episode = {"returns": res.returns, "energy_j": res.energy_j,
                   "satisfied": res.satisfied, "sum_rate_mbps": (rate_sum / length).ravel()}
    result["eval_seed"] = eval_seed
    result["episodes"] = {k: [float(v) for v in arr] for k, arr in per_episode.items()}
    result["eval"] = {"energy_j": float(res.energy_j.mean()),
                      "satisfied_fraction": float(res.satisfied.mean()),
                      "sum_rate_mbps": float(per_episode["sum_rate_mbps"].mean()),
                      "reward": float(res.returns.mean())}
    if point.kind == "slots":
        result["slots"] = [float(v) for v in slot_rates.mean(axis=0)]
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
    if gateway is not None and todo:
        from .fleet_reproduce import train_on_fleet

        # the trainings land in OUT/trained, where run_point finds them
        train_on_fleet(gateway, [p for p in todo if p.trains], out, progress=progress)
    try:
        if gateway is not None:
            for p in todo:
                _record(out, *_run_point_safe(p, str(work)), results, failures)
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


def _write_table(path: Path, rows: list[dict], columns: tuple[str, ...]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if row.get(k) is None else row[k]) for k in columns})
    os.replace(tmp, path)


def write_csv(path: Path, rows: list[dict]) -> None:
    _write_table(path, rows, CSV_COLUMNS)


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


_POLICY_STYLE = {"D-DQN": "-", "PPO-batched": "--", "best constant": ":"}
_POLICY_MARKER = {"D-DQN": "o", "PPO-batched": "s", "best constant": "^", "static": "x",
                  "greedy": "d"}
_REF_COLOR = {"static": "0.45", "greedy": "black"}


def plot(figure: str, aggregates: list[dict], path: Path, budget: str) -> None:
    """Energy (top) next to the satisfied fraction (bottom); lines per series (colour:
    configuration, style: policy), or grouped bars for the figures without an x axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    title, xlabel, ylabel = FIGURE_TITLES[figure]
    if figure == "rate-over-time":
        metrics = [("sum_rate_mbps", ylabel)]
    elif figure == "convergence":  # the objective too: energy alone hides unserved users
        metrics = [("reward", "return per episode (exploring)"), ("energy_j", ylabel),
                   ("satisfied_fraction", "user-slots at R_min")]
    else:
        metrics = [("energy_j", ylabel), ("satisfied_fraction", "user-slots at R_min")]
    fig, axes = plt.subplots(len(metrics), 1, figsize=(8, 4.2 * len(metrics)), squeeze=False)
    series = list(dict.fromkeys(a["series"] for a in aggregates))
    groups = list(dict.fromkeys(a.get("group") or "" for a in aggregates))
    colors = {g: f"C{i}" for i, g in enumerate(g for g in groups if g)}
    for ax, (metric, label) in zip(axes[:, 0], metrics):
        if figure in ("ablation", "energy-models", "claims"):
            _bars(ax, aggregates, metric)
        else:
            xkey = "index" if figure in ("convergence", "rate-over-time") else "x"
            for s in series:
                pts = sorted((a for a in aggregates if a["series"] == s and metric in a),
                             key=lambda a: a[xkey])
                if not pts:
                    continue
                xs = np.array([a[xkey] for a in pts], dtype=np.float64)
                ys = np.array([a[metric]["mean"] for a in pts])
                if figure == "convergence" and len(ys) > 200:  # a moving average of rounds
                    w = max(1, len(ys) // 100)
                    ys = np.convolve(ys, np.ones(w) / w, mode="valid")
                    xs = xs[w - 1:]
                ci = np.array([np.nan if a[metric]["ci95"] is None else a[metric]["ci95"]
                               for a in pts])
                policy, group = pts[0].get("policy") or s, pts[0].get("group") or ""
                style = {"linestyle": _POLICY_STYLE.get(policy, "-"),
                         "color": colors.get(group, _REF_COLOR.get(policy))}
                ax.plot(xs, ys, marker=_POLICY_MARKER.get(policy, "o") if len(xs) < 20
                        else None, label=s, **style)
                if len(ci) == len(ys) and np.isfinite(ci).any():
                    ax.fill_between(xs, ys - np.nan_to_num(ci), ys + np.nan_to_num(ci),
                                    alpha=0.15, color=style["color"])
            ax.set_xlabel(xlabel)
            ax.legend(fontsize=7, ncol=2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{title} (budget: {budget})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _bars(ax, aggregates: list[dict], metric: str) -> None:
    """Configurations along the axis, one bar per policy, 95 % intervals over seeds (over
    episodes where one seed: see the JSON's paired differences)."""
    groups = list(dict.fromkeys(a.get("group") or a["series"] for a in aggregates))
    policies = list(dict.fromkeys(a.get("policy") or a["series"] for a in aggregates))
    width = 0.8 / max(len(policies), 1)
    tops: list[float] = []
    for j, pol in enumerate(policies):
        xs, ys, es = [], [], []
        for i, g in enumerate(groups):
            a = next((a for a in aggregates if (a.get("group") or a["series"]) == g
                      and (a.get("policy") or a["series"]) == pol and metric in a), None)
            if a is not None:
                xs.append(i + (j - (len(policies) - 1) / 2) * width)
                ys.append(a[metric]["mean"])
                es.append(a[metric]["ci95"] or 0.0)
        ax.bar(xs, ys, width, yerr=es, capsize=2, label=pol)
        tops += ys
    if metric == "energy_j" and tops:  # energies differ by a few %: not from zero
        ax.set_ylim(0.95 * min(tops), 1.02 * max(tops))
    ax.set_xticks(range(len(groups)), groups, rotation=25, ha="right", fontsize=7)
    ax.legend(fontsize=7)


def plot_training(figure: str, points: list[Point], results: dict[str, dict],
                  path: Path) -> None:
    """Every trained point's training return per round (with exploration): where the
    curves are flat is where the evaluated policies were taken."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for p in points:
        curve = results[p.point_id].get("train_curve")
        if not curve:
            continue
        ax = axes[0 if p.algo != "ppo-batched" else 1]
        r = np.array([c["reward"] for c in curve])
        w = max(1, len(r) // 20)
        ax.plot(np.arange(w - 1, len(r)), np.convolve(r, np.ones(w) / w, mode="valid"),
                lw=0.8, label=f"{p.series} x={p.x}" if p.x is not None else p.series)
    for ax, name in zip(axes, ("D-DQN", "PPO-batched")):
        ax.set_title(f"{FIGURE_TITLES[figure][0]}: {name} training")
        ax.set_xlabel("training round")
        ax.set_ylabel("return per episode (exploring)")
        ax.grid(alpha=0.3)
        if 0 < len(ax.lines) <= 12:
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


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
        _write_table(out / f"{figure}-episodes.csv", ep_rows, EPISODE_COLUMNS)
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
