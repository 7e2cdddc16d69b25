"""Are the committed results still what this code gives? (issue #23)

A result is *fresh* when it records the physics version of the code
(``uavris_sim.physics_version.PHYSICS_VERSION``) and, where it names the scenario it
was made with, the hash this code gives that scenario. ``check(ROOT)`` walks a results
folder and returns what is not:

* every ``*.json`` (``physics.json`` aside) needs a top-level ``physics_version``;
  every ``*.csv`` a ``physics_version`` column, the same in every row;
* a run's ``config.json`` (``checkpoints/SCENARIO/RUN/``) needs its ``scenario_hash``
  to be the hash of the ``scenario`` it stores;
* an ``eval.json`` (``learning/SCENARIO/eval/NAME/``) the hash of its run's
  ``config.json`` (learners) or of its scenario with the algorithm's settings
  (references, ceilings);
* a ``protocol.json`` the hash of every environment it judged, recomputed from the
  runs it names;
* a reproduced figure's ``FIGURE.csv`` and ``FIGURE-episodes.csv`` the hash of every
  row's point, rebuilt from the budget, seeds and grid in ``FIGURE.json``.

Plots (``*.png``), markdown tables and a run's ``metrics.csv`` are drawn from, or
belong to, a file that is checked. ``python -m uavris_agent.freshness [ROOT]`` prints
the findings and exits 1 when there are any.
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["DEFAULT_ROOT", "Finding", "check", "main", "stamp"]

DEFAULT_ROOT = Path("docs") / "results"
_SKIP_NAMES = {"physics.json", "metrics.csv"}


@dataclass(frozen=True)
class Finding:
    path: str  # relative to the root checked
    reason: str


def stamp() -> dict[str, Any]:
    """What every result writer adds to its file."""
    from uavris_sim.physics_version import PHYSICS_VERSION

    return {"physics_version": PHYSICS_VERSION}


def _scenario_hash_of_dict(data: dict) -> str:
    from uavris_common.config import scenario_from_dict

    return scenario_from_dict(data).stable_hash()


def _reference_hash(body: dict) -> str | None:
    """The hash a reference or ceiling evaluation's scenario has today."""
    from uavris_common.algorithms import ALGORITHMS, CEILINGS, algo_scenario_overrides
    from uavris_common.config import load_scenario

    algo, name = body.get("algo"), body.get("scenario_name")
    if not name:
        return None
    if algo in CEILINGS:
        return load_scenario(name, {"ris.mode": "aligned"}).stable_hash()
    if algo in ALGORITHMS:
        base = load_scenario(name)
        return load_scenario(name, algo_scenario_overrides(algo, {}, base=base) or None
                             ).stable_hash()
    return None


def _check_json(path: Path, rel: str, root: Path, current: int) -> list[Finding]:
    try:
        body = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return [Finding(rel, f"not readable JSON ({exc})")]
    if not isinstance(body, dict):
        return [Finding(rel, "not a JSON object")]
    out = []
    version = body.get("physics_version")
    if version != current:
        out.append(Finding(rel, "no physics_version (made before versions were recorded)"
                           if version is None else
                           f"physics_version {version}, this code is {current}"))
    try:
        if path.name == "config.json" and "scenario" in body:
            now = _scenario_hash_of_dict(body["scenario"])
            if body.get("scenario_hash") != now:
                out.append(Finding(rel, f"scenario_hash {body.get('scenario_hash')}, this code "
                                        f"gives its scenario {now}"))
        elif path.name == "eval.json" and path.parent.parent.name == "eval":
            scenario_dir = path.parent.parent.parent.name
            run_cfg = root / "checkpoints" / scenario_dir / path.parent.name / "config.json"
            if run_cfg.is_file():
                now = json.loads(run_cfg.read_text()).get("scenario_hash")
            else:
                now = _reference_hash(body)
            if now is not None and body.get("scenario_hash") != now:
                out.append(Finding(rel, f"scenario_hash {body.get('scenario_hash')}, its "
                                        f"scenario hashes {now} today"))
        elif path.name == "protocol.json":
            out += _check_protocol(body, rel, path.parent)
    except Exception as exc:  # noqa: BLE001 - a scenario this code cannot load is stale too
        out.append(Finding(rel, f"its scenario no longer loads ({type(exc).__name__}: {exc})"))
    return out


def _check_protocol(body: dict, rel: str, folder: Path) -> list[Finding]:
    out = []
    run_dirs = body.get("run_dirs", {})
    for env in body.get("environments", []):
        for label, row in env.get("rows", {}).items():
            if row.get("kind") != "learner" or label not in run_dirs:
                continue
            d = folder / run_dirs[label]  # recorded relative to protocol.json's folder
            cfg = d / "config.json"
            if not cfg.is_file():
                out.append(Finding(rel, f"{label}: its run {d} is gone"))
                continue
            data = json.loads(cfg.read_text())
            if "scenario" not in data:
                out.append(Finding(rel, f"{label}: its run's config.json names no scenario"))
                continue
            now = _scenario_hash_of_dict(data["scenario"])
            if now != env.get("environment_hash"):
                out.append(Finding(rel, f"{label}: environment {env.get('environment_hash')}, "
                                        f"its run's scenario hashes {now} today"))
    return out


def _check_csv(path: Path, rel: str, current: int) -> list[Finding]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if "physics_version" not in (reader.fieldnames or []):
            return [Finding(rel, "no physics_version column (made before versions were "
                                 "recorded)")]
        versions = {row["physics_version"] for row in reader}
    bad = sorted(v for v in versions if v != str(current))
    return [Finding(rel, f"physics_version {', '.join(bad)} in some rows, this code is "
                         f"{current}")] if bad else []


def _figure_hashes(figure: str, summary: dict) -> dict[tuple, str]:
    """{(series, x): the scenario hash this code gives that point} for a reproduced
    figure, from the budget, seeds and grid its JSON records."""
    from .figures import point_scenario, points_for

    points = points_for(figure, summary["budget"], int(summary["seeds"]),
                        grid=summary.get("grid"))
    out: dict[tuple, str] = {}
    for p in points:
        key = (p.series, "" if p.x is None else repr(float(p.x)))
        if key not in out:
            out[key] = point_scenario(p).stable_hash()
    return out


def _check_figure_csv(path: Path, rel: str) -> list[Finding]:
    """A reproduced figure's rows (FIGURE.csv, FIGURE-episodes.csv) against the scenario
    hashes this code gives their points."""
    from .figures import FIGURES

    figure = path.stem.removesuffix("-episodes")
    summary_path = path.with_name(f"{figure}.json")
    if figure not in FIGURES or not summary_path.is_file():
        return []
    summary = json.loads(summary_path.read_text())
    if summary.get("grid_limit") is not None or "budget" not in summary:
        return [Finding(rel, "a reduced grid (grid_limit), not a figure")]
    try:
        now = _figure_hashes(figure, summary)
    except Exception as exc:  # noqa: BLE001 - a figure this code cannot rebuild is stale
        return [Finding(rel, f"its points no longer load ({type(exc).__name__}: {exc})")]
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            key = (row["series"], "" if row["x"] == "" else repr(float(row["x"])))
            if key not in now:
                return [Finding(rel, f"{row['series']} x={row['x']}: no such point in this "
                                     f"code's {figure}")]
            if row["scenario_hash"] != now[key]:
                return [Finding(rel, f"{row['series']} x={row['x']}: scenario_hash "
                                     f"{row['scenario_hash']}, this code gives {now[key]}")]
    return []


def check(root: str | Path = DEFAULT_ROOT) -> list[Finding]:
    """Every result under ``root`` that this code would not give again, with why."""
    from uavris_sim.physics_version import PHYSICS_VERSION

    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"results folder {str(root)!r} not found")
    findings: list[Finding] = []
    for path in sorted(root.rglob("*")):
        if not path.is_file() or path.name in _SKIP_NAMES:
            continue
        rel = path.relative_to(root).as_posix()
        if path.suffix == ".json":
            findings += _check_json(path, rel, root, PHYSICS_VERSION)
        elif path.suffix == ".csv":
            found = _check_csv(path, rel, PHYSICS_VERSION)
            findings += found or _check_figure_csv(path, rel)
    return findings


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    root = Path(args[0]) if args else DEFAULT_ROOT
    try:
        findings = check(root)
    except ValueError as exc:
        print(f"uavris_agent.freshness: {exc}", file=sys.stderr)
        return 2
    for f in findings:
        print(f"{f.path}: {f.reason}")
    print(f"{len(findings)} stale result file(s) under {root}" if findings
          else f"every result under {root} is fresh", file=sys.stderr)
    return 1 if findings else 0


if __name__ == "__main__":  # pragma: no cover - a command
    raise SystemExit(main())
