"""The paper's headline claims answered from a reproduction's ``claims`` figure.

``python -m uavris_agent.headline DIR [--out FILE.json] [--markdown FILE.md]`` reads
``DIR/claims.csv`` and ``DIR/claims-episodes.csv`` (``uavris reproduce claims``) and,
for each geometry (paper-default, where the RIS cannot matter; ris-compact, where it
does), compares two configurations each played by its **best controller** (the policy
with the highest mean return on the evaluation episodes, among the paper's D-DQN,
PPO-batched, the best constant, ``static`` and ``greedy``):

- energy saved by the RIS: (E(no RIS) - E(RIS-NOMA)) / E(no RIS), paper ~ +23.3 %;
- RIS-NOMA against RIS-OMA: E(NOMA) / E(OMA) - 1, paper -11.7 %;
- 3 against 2 clusters: E(3 clusters) / E(2 clusters) - 1, paper +10.3 %;
- designed against random phases (Fig. 10): E(random) / E(designed) - 1, the paper says
  designed phases save energy.

Each relative difference comes with a 95 % Welch interval (the two configurations are
different environments: unpaired) divided by the reference configuration's mean energy.
A learner's sample is its per-seed means: two trainings of one algorithm in two
environments differ by what each training found, which one seed's evaluation episodes
cannot show, so a learner with one seed gets no verdict. A fixed policy's sample is its
evaluation episodes. The satisfied fractions (user-slots at R_min) of both sides come
with it: an energy saving bought by serving fewer users is said to be one. The verdict
is one line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .stats import welch_ci

# claim: (label, configuration, reference configuration, sign, paper's value in %)
# sign +1: the claim is that ``configuration`` uses less energy than the reference by
# the paper's percentage of the reference ("saves"); the relative difference reported
# is (E_ref - E) / E_ref. sign -1: reported as E / E_ref - 1 (the paper's NOMA/OMA and
# cluster numbers are quoted that way).
CLAIMS = (
    ("energy saved by the RIS (RIS-NOMA vs no RIS)", "RIS-NOMA", "no RIS", +1, 23.3),
    ("RIS-NOMA vs RIS-OMA energy", "RIS-NOMA", "RIS-OMA", -1, -11.7),
    ("3 clusters vs 2 clusters energy", "3 clusters", "RIS-NOMA", -1, 10.3),
    ("designed phases save energy against random ones (Fig. 10)", "RIS-NOMA",
     "random phases", +1, None),
)
GEOMETRIES = ("paper-default", "ris-compact")


def _samples(d: Path) -> dict[str, dict[str, Any]]:
    """Per series of the claims figure: its policy and its sample of each metric (a
    learner: one mean per training seed, so the interval carries the spread between
    trainings; a fixed policy: one value per evaluation episode)."""
    from .figures import TRAINED
    from .figure_data import read_csv

    algo = {r["series"]: r["algo"] for r in read_csv(d / "claims.csv")}
    per: dict[str, dict[int, dict[str, list]]] = {}
    for e in read_csv(d / "claims-episodes.csv"):
        cell = per.setdefault(e["series"], {}).setdefault(
            e["seed"], {"energy_j": [], "satisfied": [], "return": []})
        for k in cell:
            cell[k].append(e[k])
    out = {}
    for series, seeds in per.items():
        learner = algo.get(series) in TRAINED
        sample = {}
        for k in ("energy_j", "satisfied", "return"):
            if learner:
                sample[k] = np.array([np.mean(v[k]) for _, v in sorted(seeds.items())])
            else:
                sample[k] = np.concatenate([np.asarray(v[k], dtype=np.float64)
                                            for _, v in sorted(seeds.items())])
        out[series] = {"learner": learner, "seeds": sorted(seeds), "sample": sample,
                       "episodes": int(sum(len(v["energy_j"]) for v in seeds.values()))}
    return out


def best_controller(samples: dict[str, dict[str, Any]], group: str) -> tuple[str, dict]:
    """(policy, its entry) with the highest mean return among the group's series."""
    cands = [(series, entry) for series, entry in samples.items()
             if series.split(" | ")[0] == group]
    if not cands:
        raise KeyError(f"no series of {group!r} in claims-episodes.csv")
    series, entry = max(cands, key=lambda c: c[1]["sample"]["return"].mean())
    return series.split(" | ", 1)[1], entry


def _relative(a: np.ndarray, ref: np.ndarray, sign: int) -> dict[str, float | None]:
    m, h = welch_ci(a, ref)  # E - E_ref
    base = float(ref.mean())
    rel = (-m if sign > 0 else m) / base
    return {"mean_percent": 100 * rel, "ci95_percent": None if h is None else 100 * h / base}


def claimed_direction(sign: int, paper: float | None) -> int:
    """+1 where the claim is that the reported relative difference is positive."""
    return 1 if sign > 0 or paper is None else int(np.sign(paper))


def verdict(rel: dict, sat_diff: dict, sign: int, paper: float | None) -> str:
    """One line: holds / refuted / holds only by serving fewer users, and how it
    compares with the paper's number."""
    if rel["ci95_percent"] is None:
        return ("undecided: one training seed of a learner (the interval over trainings "
                "needs at least 2)")
    m, h = rel["mean_percent"], rel["ci95_percent"]
    s, hs = sat_diff["mean"], sat_diff["ci95"] or 0.0
    direction = claimed_direction(sign, paper)
    # the claim has the case use less energy than the reference (RIS, NOMA, designed
    # phases): a saving that comes with fewer satisfied users is not the claimed one
    case_saves = sign > 0 or direction < 0
    if abs(m) <= h:
        text = "refuted: no measurable difference in energy"
    elif np.sign(m) != direction:
        text = "refuted: the opposite"
    elif case_saves and s < -hs:
        text = "holds only by serving fewer users"
    else:
        text = "holds"
        if paper is not None and abs(m) + h < abs(paper):
            text += f", but smaller than the paper's {paper:+.1f} %"
    if abs(s) > hs:
        text += f"; satisfied user-slots {100 * s:+.1f} points"
    return text


def _side(configuration: str, policy: str, entry: dict[str, Any]) -> dict[str, Any]:
    smp = entry["sample"]
    return {"configuration": configuration, "controller": policy,
            "learner": entry["learner"], "seeds": entry["seeds"],
            "energy_j": float(smp["energy_j"].mean()),
            "satisfied_fraction": float(smp["satisfied"].mean())}


def answer(d: str | Path) -> dict[str, Any]:
    from .freshness import stamp

    d = Path(d)
    samples = _samples(d)
    summary = json.loads((d / "claims.json").read_text())
    rows = []
    for geometry in GEOMETRIES:
        for label, case, ref_case, sign, paper in CLAIMS:
            pol, ent = best_controller(samples, f"{geometry}: {case}")
            rpol, rent = best_controller(samples, f"{geometry}: {ref_case}")
            rel = _relative(ent["sample"]["energy_j"], rent["sample"]["energy_j"], sign)
            ds, hs = welch_ci(ent["sample"]["satisfied"], rent["sample"]["satisfied"])
            sat = {"mean": ds, "ci95": hs}
            rows.append({
                "geometry": geometry, "claim": label, "paper_percent": paper,
                "case": _side(case, pol, ent), "reference": _side(ref_case, rpol, rent),
                "relative_energy": rel, "satisfied_difference": sat,
                "verdict": verdict(rel, sat, sign, paper)})
    return {"claims": rows, "source": str(d / "claims.json"),
            "budget": summary.get("budget"), "seeds": summary.get("seeds"),
            "interval": "Welch 95 % over the learner's per-seed means, or a fixed "
                        "policy's evaluation episodes",
            **stamp(), "physics_version": summary.get("physics_version")}


def markdown(result: dict[str, Any]) -> str:
    lines = ["| geometry | claim | paper | ours: relative energy (95 % CI) | satisfied "
             "(case / reference) | best controllers | verdict |",
             "|---|---|---|---|---|---|---|"]
    for r in result["claims"]:
        rel = r["relative_energy"]
        ci = "" if rel["ci95_percent"] is None else f" ± {rel['ci95_percent']:.1f}"
        paper = "designed < random" if r["paper_percent"] is None else \
            f"{r['paper_percent']:+.1f} %"
        lines.append(
            f"| {r['geometry']} | {r['claim']} | {paper} | {rel['mean_percent']:+.1f}{ci} % "
            f"| {100 * r['case']['satisfied_fraction']:.1f} % / "
            f"{100 * r['reference']['satisfied_fraction']:.1f} % "
            f"| {r['case']['controller']} / {r['reference']['controller']} "
            f"| {r['verdict']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m uavris_agent.headline",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("dir", help="a reproduction's output folder holding claims.csv")
    ap.add_argument("--out", default=None, help="write the JSON here (default: print it)")
    ap.add_argument("--markdown", default=None, help="also write the table here")
    args = ap.parse_args(argv)
    d = Path(args.dir)
    for name in ("claims.json", "claims-episodes.csv"):
        if not (d / name).is_file():
            print(f"headline: {d / name} not found: run `uavris reproduce claims --out {d}`",
                  file=sys.stderr)
            return 2
    result = answer(d)
    text = json.dumps(result, indent=1, default=float)
    if args.out:
        Path(args.out).write_text(text + "\n")
    else:
        print(text)
    if args.markdown:
        Path(args.markdown).write_text(markdown(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
