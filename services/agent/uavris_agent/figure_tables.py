"""A reproduced figure's JSON as Markdown tables (what docs/results.md quotes).

``python -m uavris_agent.figure_tables DIR [FIGURE ...]``: per figure, one row per
configuration (and x) with, for each policy, the energy per episode, the satisfied
fraction and the paired return difference to the best constant in the same action
space (where the policy has one); then the training curves' flatness.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from .figures import FIGURES
from .stats import ci95_half_width

_ORDER = ("D-DQN", "PPO-batched", "best constant", "static", "greedy")


def _cell(agg: dict[str, Any], paired: dict[str, Any] | None) -> str:
    e, s = agg.get("energy_j"), agg.get("satisfied_fraction")
    if e is None:
        return ""
    text = f"{e['mean']:,.0f} J, {100 * s['mean']:.1f} %"
    if paired is not None:
        r = paired["return"]
        ci = "" if r["ci95"] is None else f" ± {r['ci95']:.1f}"
        text += f", {r['mean']:+.1f}{ci}"
    return text


def figure_markdown(summary: dict[str, Any]) -> str:
    aggs = [a for a in summary["aggregates"] if a.get("index") is None]
    if not aggs:
        return training_markdown(summary)
    # the paired return difference to the best constant per (series, x): over the
    # evaluation episodes for one seed; over the seeds' paired means for several
    by_seed: dict[tuple, list[dict]] = {}
    for row in summary.get("vs_best_constant", []):
        by_seed.setdefault((row["series"], row["x"]), []).append(row)
    paired: dict[tuple, dict] = {}
    for key, rows in by_seed.items():
        if len(rows) == 1:
            paired[key] = rows[0]
        else:
            means = [r["return"]["mean"] for r in rows]
            paired[key] = {"return": {"mean": float(sum(means) / len(means)),
                                      "ci95": ci95_half_width(means)}}
    several = any(len(rows) > 1 for rows in by_seed.values())
    cells: dict[tuple, dict[str, dict]] = {}
    shared_refs: dict[Any, dict[str, dict]] = {}
    for a in aggs:
        group, policy = a.get("group") or "", a.get("policy") or a["series"]
        if not group:  # static/greedy for the first configuration of an x axis
            shared_refs.setdefault(a["x"], {})[policy] = a
        else:
            cells.setdefault((group, a["x"]), {})[policy] = a
    policies = [p for p in _ORDER if any(p in c for c in cells.values())
                or any(p in r for r in shared_refs.values())]
    head = "| configuration | x | " + " | ".join(policies) + " |"
    lines = [head, "|" + "---|" * (len(policies) + 2)]
    first_group = {}
    for (group, x) in cells:
        first_group.setdefault(x, group)
    for (group, x), by_policy in cells.items():
        row = dict(by_policy)
        if first_group[x] == group:
            row.update(shared_refs.get(x, {}))
        vals = [_cell(row[p], paired.get((row[p]["series"], x))) if p in row else ""
                for p in policies]
        lines.append(f"| {group} | {'' if x is None else f'{x:g}'} | " + " | ".join(vals)
                     + " |")
    out = "\n".join(lines)
    out += ("\n\n(energy per episode, satisfied user-slots, and the paired return "
            "difference to the best constant with its 95 % interval over the shared "
            "evaluation episodes" + (
                "; for a learner with several training seeds the means over the seeds and "
                "the interval over the seeds' paired differences" if several else "") + ".)")
    flat = training_markdown(summary)
    return out + ("\n\n" + flat if flat else "")


def training_markdown(summary: dict[str, Any]) -> str:
    """Per learner: how many of its training curves are flat, and by how much the others
    still move (the JSON's training_flatness has every curve)."""
    rows = summary.get("training_flatness") or []
    if not rows:
        return ""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["series"].split(" | ")[-1], []).append(r)
    parts = []
    for policy, rs in by.items():
        moving = [r["last_minus_previous"]["mean"] for r in rs if not r["flat"]]
        text = f"{policy}: {len(rs) - len(moving)} of {len(rs)} flat"
        if moving:
            span = (f"{moving[0]:+.1f}" if len(moving) == 1
                    else f"{min(moving):+.1f} to {max(moving):+.1f}")
            text += (f", {'it' if len(rs) == 1 else 'the others'} still moving by {span} "
                     f"return over {rs[0]['rounds']} rounds")
        parts.append(text)
    return ("Training curves (the last fifth of the rounds against the fifth before; flat "
            "where the 95 % interval of the change holds 0): " + "; ".join(parts) + ".")


def budget_markdown(shorter: dict[str, Any], longer: dict[str, Any], seed: int = 0) -> str:
    """Two reproductions of one figure at two budgets, side by side: per configuration
    and learner, its training rounds and paired return difference to the best constant
    (training seed ``seed`` of both, the same evaluation episodes), and whether the
    longer run's curve is flat."""
    def by_key(summary):
        vs = {r["series"]: r for r in summary.get("vs_best_constant", [])
              if r["seed"] == seed and r["x"] is None}
        fl = {r["series"]: r for r in summary.get("training_flatness", [])
              if r["seed"] == seed and r["x"] is None}
        return vs, fl

    def paired(r):
        ret = r["return"]
        ci = "" if ret["ci95"] is None else f" ± {ret['ci95']:.1f}"
        mark = " (beats it)" if ret.get("excludes_zero") and ret["mean"] > 0 else (
            " (trails it)" if ret.get("excludes_zero") else "")
        return f"{ret['mean']:+.1f}{ci}{mark}"

    (vs_a, fl_a), (vs_b, fl_b) = by_key(shorter), by_key(longer)
    lines = [f"| configuration | learner | {shorter['budget']}: rounds, vs best constant | "
             f"{longer['budget']}: rounds, vs best constant | {longer['budget']}: last fifth "
             f"vs the one before |", "|---|---|---|---|---|"]
    for series in vs_b:
        if series not in vs_a or series not in fl_b:
            continue  # the references (static, greedy) are not trained
        group, learner = series.split(" | ")
        a, b, f = vs_a[series], vs_b[series], fl_b[series]
        ra = fl_a[series]["rounds"] if series in fl_a else ""
        change = f["last_minus_previous"]
        lines.append(f"| {group} | {learner} | {ra}: {paired(a)} | {f['rounds']}: {paired(b)} "
                     f"| {change['mean']:+.1f} ± {change['ci95']:.1f}"
                     f"{' (flat)' if f['flat'] else ''} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    d = Path(argv[0])
    figures = argv[1:] or [f for f in FIGURES if (d / f"{f}.json").is_file()]
    for f in figures:
        path = d / f"{f}.json"
        if not path.is_file():
            print(f"figure_tables: {path} not found", file=sys.stderr)
            return 2
        print(f"### {f}\n\n{figure_markdown(json.loads(path.read_text()))}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
