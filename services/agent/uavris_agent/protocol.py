"""The comparison protocol (issue #22): when a controller is better, and whether it
uses the state.

For every environment a learner was trained in (its own action space: a checkpoint's
scenario with the algorithm's settings), the protocol

1. searches the **best constant action** (never looks at anything) over the action
   grid, on a *selection* seed that is neither a training nor the evaluation seed:
   every action when the grid has at most ``max_grid`` of them, else coordinate
   ascent from the no-op; the ``finalists`` best are scored again on more rounds;
2. plays, on the *evaluation* seed and the same episodes for every policy: the best
   constant, the heuristics ``weakest`` and ``greedy`` in the same action space (their
   move, the best constant's other branches: the power split), the receding-horizon
   planner (``actors.PlannerActor``: the upper reference, which says what it knows),
   and every learner;
3. per learner: the **paired** difference to the best constant over the evaluation
   episodes with its 95 % interval (each seed of a learner on its own row, never
   pooled with evaluation rounds), and the **state ablation**: the same checkpoint fed
   another row's observation (shuffled), and each observation group (UAV position,
   user positions, powers, phases, feedback) replaced by its mean over the unablated
   evaluation; "uses the state" is yes only where the shuffle drop's interval lies
   above zero.

Numbers are per environment episode (``episodes.play``); intervals are Student-t 95 %
over the paired per-episode differences (``stats.mean_ci``).
"""

from __future__ import annotations

import itertools
import json
import os
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from uavris_common.config import ScenarioConfig

from .actors import ConstantActor, PlannerActor, PolicyActor, load_learner, spec_of
from .episodes import EpisodeNumbers, play, replace_columns, shuffle_rows
from .freshness import stamp
from .run_files import package_versions
from .stats import mean_ci

__all__ = [
    "BLIND",
    "PLANNER",
    "ProtocolSettings",
    "judge",
    "judge_actors",
    "observation_groups",
    "paired",
    "protocol_markdown",
    "search_constant",
]

BLIND = "best constant"
PLANNER = "planner"
HEURISTICS = ("weakest", "greedy")
_CHUNK_ROWS = 2048  # rows per batch of the constant search (memory, not numbers)


@dataclass(frozen=True)
class ProtocolSettings:
    eval_seed: int = 12345
    eval_rounds: int = 4
    selection_seed: int = 20000
    selection_rounds: int = 2
    num_envs: int = 16
    max_grid: int = 1024
    finalists: int = 8
    planner_horizon: int = 8
    planner_samples: int = 8
    shuffle_seed: int = 0

    def check(self) -> None:
        from .episodes import check_disjoint_streams

        for name in ("eval_rounds", "selection_rounds", "num_envs", "max_grid", "finalists",
                     "planner_horizon", "planner_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_envs < 2:
            raise ValueError("num_envs must be >= 2: the shuffle ablation feeds a row "
                             "another row's observation")
        check_disjoint_streams({"selection seed": self.selection_seed,
                                "evaluation seed": self.eval_seed}, self.num_envs)


def paired(a: np.ndarray, b: np.ndarray) -> tuple[float, float | None]:
    """Mean of a - b over the same episodes and its 95 % half-width."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired numbers need the same episodes, got {a.shape} and {b.shape}")
    return mean_ci(a - b)


def observation_groups(scenario: ScenarioConfig) -> dict[str, np.ndarray]:
    """Observation columns by group: uav_xy, user_xy, power, phase, feedback (the
    per-user feedback parts together); empty groups left out."""
    from uavris_sim.layout import ObservationLayout

    lay = ObservationLayout.for_scenario(scenario)
    groups: dict[str, list[int]] = {}
    for name, sl in lay.slices().items():
        key = "feedback" if name in lay.feedback_parts else name
        groups.setdefault(key, []).extend(range(sl.start, sl.stop))
    return {k: np.asarray(v, dtype=np.int64) for k, v in groups.items() if v}


def describe(action, names) -> str:
    return ", ".join(f"{n}={int(a)}" for n, a in zip(names, action))


# -- 1. the best constant action ----------------------------------------------------------


def _score_constants(env, actions: np.ndarray, seed: int, rounds: int, num_envs: int,
                     tick: Callable[[int], None]) -> np.ndarray:
    per_chunk = max(1, _CHUNK_ROWS // num_envs)
    out = []
    for i in range(0, len(actions), per_chunk):
        chunk = actions[i:i + per_chunk]
        res = play(env, ConstantActor(chunk, num_envs), seed, rounds, num_envs,
                   copies=len(chunk))
        out.extend(r.returns.mean() for r in res)
        tick(len(chunk))
    return np.asarray(out)


def search_constant(env: ScenarioConfig, settings: ProtocolSettings,
                    progress: bool = False) -> dict[str, Any]:
    """The constant action with the best mean return on the selection seed."""
    spec = spec_of(env, settings.num_envs)
    nvec, names = spec["action_nvec"], spec["action_branch_names"]
    size = int(np.prod(nvec, dtype=object))
    bar = _bar(progress, f"best constant of {size:,} actions")
    tick = bar.update if bar is not None else (lambda n: None)
    sel = (settings.selection_seed, settings.selection_rounds, settings.num_envs)
    scored: dict[tuple[int, ...], float] = {}

    def score(actions: np.ndarray) -> None:
        todo = np.array([a for a in actions if tuple(a) not in scored], dtype=np.int64)
        if todo.size:
            for a, v in zip(todo, _score_constants(env, todo, *sel, tick)):
                scored[tuple(int(x) for x in a)] = float(v)

    if size <= settings.max_grid:
        method = f"every one of the {size} actions"
        score(np.array(list(itertools.product(*[range(n) for n in nvec])), dtype=np.int64))
    else:
        # coordinate ascent from the no-op: each branch in turn over all its values
        method = "coordinate ascent from the no-op (2 passes over the branches)"
        current = np.asarray(spec["noop_action"], dtype=np.int64)
        for _ in range(2):
            for branch, n in enumerate(nvec):
                cands = np.tile(current, (n, 1))
                cands[:, branch] = np.arange(n)
                score(cands)
                values = [scored[tuple(int(x) for x in c)] for c in cands]
                current = cands[int(np.argmax(values))]
    ranked = sorted(scored.items(), key=lambda kv: -kv[1])
    finalists = np.array([k for k, _ in ranked[:settings.finalists]], dtype=np.int64)
    rounds = 4 * settings.selection_rounds
    final = _score_constants(env, finalists, settings.selection_seed, rounds,
                             settings.num_envs, lambda n: None)
    best = finalists[int(np.argmax(final))]
    if bar is not None:
        bar.close()
    return {"action": [int(a) for a in best], "action_names": list(names),
            "described": describe(best, names), "searched": method,
            "constants_scored": len(scored),
            "selection_seed": settings.selection_seed,
            "screen_rounds": settings.selection_rounds, "final_rounds": rounds,
            "finalists": [{"action": [int(x) for x in f], "selection_return": float(v)}
                          for f, v in zip(finalists, final)]}


# -- 2. and 3. the table -----------------------------------------------------------------


def _numbers(res: EpisodeNumbers) -> dict[str, Any]:
    out: dict[str, Any] = {"episodes": res.episodes}
    for key, arr in (("mean_return", res.returns), ("mean_energy_j", res.energy_j),
                     ("satisfied_fraction", res.satisfied)):
        m, h = mean_ci(arr)
        out[key], out[key + "_ci95"] = m, h
    counts = res.first_branch_counts
    out["move_share"] = (counts / max(counts.sum(), 1)).round(4).tolist()
    return out


def _diff(a: EpisodeNumbers, b: EpisodeNumbers, key: str = "returns") -> dict[str, Any]:
    m, h = paired(getattr(a, key), getattr(b, key))
    return {"mean": m, "ci95": h, "excludes_zero": bool(h is not None and abs(m) > h)}


def _heuristics(env: ScenarioConfig, best: list[int], num_envs: int) -> dict[str, PolicyActor]:
    """weakest and greedy with their move, the best constant's power split and phases."""
    from .greedy import GreedyPolicy, WeakestUserPolicy

    spec = spec_of(env, num_envs)
    names = spec["action_branch_names"]
    args = (names, spec["noop_action"], spec["action_nvec"])
    absolute = {i: best[i] for i, n in enumerate(names)
                if n.startswith(("split_", "phase_"))}
    keep = {i: best[i] for i in range(1, len(names))}  # weakest changes only the move
    return {"weakest": PolicyActor(WeakestUserPolicy(*args), fixed=keep),
            "greedy": PolicyActor(GreedyPolicy(*args), fixed=absolute)}


def judge_actors(env: ScenarioConfig, learners: dict[str, PolicyActor],
                 settings: ProtocolSettings, best: dict[str, Any] | None = None,
                 progress: bool = False, planner: bool = True) -> dict[str, Any]:
    """The protocol for one environment: ``learners`` {label: actor} against its
    references. ``best``: a constant search already made (else it is made here)."""
    settings.check()
    if best is None:
        best = search_constant(env, settings, progress)
    spec = spec_of(env, settings.num_envs)
    ev = (settings.eval_seed, settings.eval_rounds, settings.num_envs)
    say = _say(progress)
    refs: dict[str, EpisodeNumbers] = {}
    refs[BLIND] = play(env, ConstantActor(best["action"], settings.num_envs), *ev)[0]
    for name, actor in _heuristics(env, best["action"], settings.num_envs).items():
        refs[name] = play(env, actor, *ev)[0]
    if planner:
        say(f"planner (horizon {settings.planner_horizon}, {settings.planner_samples} samples)")
        refs[PLANNER] = play(env, PlannerActor(best["action"], spec["action_branch_names"],
                                               spec["action_nvec"], settings.planner_horizon,
                                               settings.planner_samples, settings.eval_seed),
                             *ev)[0]
    blind = refs[BLIND]
    rows: dict[str, Any] = {}
    for name, res in refs.items():
        rows[name] = {"kind": "reference", **_numbers(res),
                      "vs_best_constant": _diff(res, blind)}
    groups = observation_groups(env)
    for label, actor in learners.items():
        say(f"{label}: evaluation, shuffled and {len(groups)} group ablations")
        res = play(env, actor, *ev)[0]
        shuffled = play(env, actor, *ev, transform=shuffle_rows(settings.shuffle_seed))[0]
        drop = _diff(res, shuffled)
        group_drops = {}
        for g, cols in groups.items():
            ablated = play(env, actor, *ev,
                           transform=replace_columns(cols, res.mean_observation[cols]))[0]
            group_drops[g] = _diff(res, ablated)
        vs = _diff(res, blind)
        row = {"kind": "learner", **_numbers(res), "vs_best_constant": vs,
               "shuffle_drop": drop, "group_drops": group_drops,
               "uses_state": bool(drop["ci95"] is not None and drop["mean"] > drop["ci95"]),
               "beats_best_constant": bool(vs["ci95"] is not None and vs["mean"] > vs["ci95"])}
        if PLANNER in refs:
            # a share of the headroom only where the planner has some (interval above 0)
            head = _diff(refs[PLANNER], blind)
            gap = head["mean"]
            row["gap_closed_constant_to_planner"] = (
                float((res.returns.mean() - blind.returns.mean()) / gap)
                if head["excludes_zero"] and gap > 0 else None)
        heur = max(HEURISTICS, key=lambda h: refs[h].returns.mean())
        row["vs_best_heuristic"] = {"heuristic": heur, **_diff(res, refs[heur])}
        rows[label] = row
    if PLANNER in refs:
        for h in (BLIND, *HEURISTICS):
            rows[PLANNER].setdefault("planner_minus", {})[h] = _diff(refs[PLANNER], refs[h])
    return {"environment_hash": env.stable_hash(), "scenario_name": env.name,
            "action_nvec": spec["action_nvec"], "action_branch_names":
            spec["action_branch_names"], "environment": _env_summary(env),
            "best_constant": best, "settings": asdict(settings), "rows": rows}


def _env_summary(env: ScenarioConfig) -> str:
    return (f"RIS {env.ris.mode}, moves {env.uav.move_action}, power "
            f"{env.access.power_action if env.access.power_allocation == 'agent' else 'fixed'}"
            f", feedback {'on' if env.observation.feedback else 'off'}")


def judge(scenario: str, run_dirs: dict[str, Path], settings: ProtocolSettings,
          out: Path | None = None, progress: bool = False, planner: bool = True,
          notes: list[str] | None = None) -> dict[str, Any]:
    """The protocol for the learners in ``run_dirs`` {label: run directory} of one
    scenario, grouped by the environment each was trained in; writes
    ``OUT/protocol.json`` and ``OUT/protocol.md`` with ``out``."""
    settings.check()
    by_env: dict[str, tuple[ScenarioConfig, dict[str, PolicyActor]]] = {}
    algos: dict[str, str] = {}
    for label, d in run_dirs.items():
        env, actor, algo = load_learner(d, settings.num_envs)
        algos[label] = algo
        by_env.setdefault(env.stable_hash(), (env, {}))[1][label] = actor
    envs = []
    for h, (env, learners) in by_env.items():
        _say(progress)(f"environment {h} ({_env_summary(env)}): {', '.join(learners)}")
        envs.append(judge_actors(env, learners, settings, progress=progress, planner=planner))
    from uavris_sim import kernels

    result = {"scenario": scenario, "settings": asdict(settings), "environments": envs,
              "learner_algos": algos,
              # relative to the folder protocol.json is in (where one is written)
              "run_dirs": {k: (os.path.relpath(v, out) if out is not None else str(v))
                           for k, v in run_dirs.items()},
              "notes": list(notes or []), "kernels": kernels.active(),
              "versions": package_versions(), **stamp()}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "protocol.json").write_text(json.dumps(result, indent=2) + "\n")
        (out / "protocol.md").write_text(protocol_markdown(result) + "\n")
    return result


# -- the table as markdown -----------------------------------------------------------------


def _pm(m, h, spec=".1f", scale=1.0) -> str:
    if m is None:
        return "n/a"
    s = format(m * scale, spec)
    return s if h is None else f"{s} ± {format(h * scale, spec)}"


def _d(d: dict | None) -> str:
    if d is None:
        return "n/a"
    return f"{d['mean']:+.1f}" + ("" if d["ci95"] is None else f" ± {d['ci95']:.1f}")


def protocol_markdown(result: dict[str, Any], compact: bool = False) -> str:
    """The protocol's table per environment; ``compact``: without the group drops."""
    s = result["settings"]
    lines = [(f"Scenario `{result['scenario']}`: every policy on the evaluation seed "
             f"{s['eval_seed']} ({s['eval_rounds']} rounds x {s['num_envs']} = "
             f"{s['eval_rounds'] * s['num_envs']} episodes, the same for all); differences "
             f"are paired over those episodes (95 % interval). The best constant was "
             f"selected on seed {s['selection_seed']}.")]
    for note in result.get("notes", []):
        lines += ["", f"Note: {note}"]
    for env in result["environments"]:
        best = env["best_constant"]
        lines += ["", (f"Environment `{env['environment_hash']}` ({env['environment']}; "
                      f"branches {', '.join(env['action_branch_names'][:4])}"
                      f"{', ...' if len(env['action_branch_names']) > 4 else ''}). Best "
                      f"constant: `{best['described'] if len(best['action']) <= 8 else best['action']}`"
                      f" ({best['searched']})."), "",
                  "| policy | return | satisfied | energy (J) | vs best constant | "
                  "shuffle drop | uses the state |" + ("" if compact else
                                                        " group drops (return) |"),
                  "|---|---|---|---|---|---|---|" + ("" if compact else "---|")]
        for name, r in env["rows"].items():
            groups = r.get("group_drops")
            gtxt = ("; ".join(f"{g} {_d(v)}" for g, v in groups.items()) if groups else "")
            uses = ("yes" if r.get("uses_state") else "no") if r["kind"] == "learner" else ""
            lines.append(
                f"| {name} | {_pm(r['mean_return'], r['mean_return_ci95'])} | "
                f"{_pm(r['satisfied_fraction'], r['satisfied_fraction_ci95'], '.1f', 100)} % | "
                f"{_pm(r['mean_energy_j'], r['mean_energy_j_ci95'], '.0f')} | "
                f"{'—' if name == BLIND else _d(r['vs_best_constant'])} | "
                f"{_d(r.get('shuffle_drop')) if r['kind'] == 'learner' else ''} | {uses} |"
                + ("" if compact else f" {gtxt} |"))
        planner = env["rows"].get(PLANNER)
        if planner:
            lines += ["", "Planner minus " + ", ".join(
                f"{h}: {_d(v)}" for h, v in planner.get("planner_minus", {}).items())
                + "; gap closed (best constant -> planner): " + ", ".join(
                f"{n} {r['gap_closed_constant_to_planner']:.2f}" for n, r in env["rows"].items()
                if r["kind"] == "learner" and r.get("gap_closed_constant_to_planner")
                is not None)]
    return "\n".join(lines)


# -- progress ----------------------------------------------------------------------------------


def _bar(enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(desc=desc, unit="action", file=sys.stderr, leave=False)


def _say(enabled: bool) -> Callable[[str], None]:
    return (lambda msg: print(f"protocol: {msg}", file=sys.stderr, flush=True)) if enabled \
        else (lambda msg: None)
