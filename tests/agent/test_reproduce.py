"""`uavris reproduce`: each figure's quick budget on a reduced grid.

Checks the files exist and parse, hold one row per (point, seed) (per episode
for the convergence curves, per slot for the rate-over-time traces), and that
the JSON aggregates equal those recomputed here from the CSV.
"""

import csv
import json
import math

import numpy as np
import pytest
from uavris_agent.figures import FIGURES, points_for
from uavris_agent.reproduce import ci95_half_width, main, reproduce

ENERGY_FIGURES = ("energy-vs-power", "energy-vs-elements", "ablation", "altitude",
                  "energy-models")


def test_ci95_known_values():
    # t_{0.975,1} = 12.706; values 1, 3: mean 2, s = sqrt(2), half-width 12.706*sqrt(2)/sqrt(2)
    assert ci95_half_width([1.0, 3.0]) == pytest.approx(12.706)
    # t_{0.975,4} = 2.776; values 1..5: s = sqrt(2.5)
    assert ci95_half_width([1, 2, 3, 4, 5]) == pytest.approx(2.776 * math.sqrt(2.5) / math.sqrt(5))
    assert ci95_half_width([4.0]) is None


@pytest.mark.parametrize("figure", ENERGY_FIGURES)
def test_every_energy_figure_has_greedy_and_static_at_every_x(figure):
    points = points_for(figure, "full", 1)
    for x in {p.x for p in points}:
        algos = {p.algo for p in points if p.x == x}
        assert {"greedy", "static"} <= algos, (figure, x, algos)


def test_bad_figure_and_budget_exit_2(capsys):
    assert main(["fig-12", "--out", "/tmp/x"]) == 2
    assert "unknown figure" in capsys.readouterr().err
    assert main(["ablation", "--budget", "huge", "--out", "/tmp/x"]) == 2


def _recompute(rows):
    groups = {}
    for r in rows:
        groups.setdefault((r["series"], r["x"], r["index"]), []).append(r)
    return groups


@pytest.mark.parametrize("figure", FIGURES)
def test_quick_reduced_grid(figure, tmp_path):
    seeds = 2
    summary = reproduce(figure, "quick", seeds, tmp_path, workers=1, progress=False,
                        grid_limit=2, train_episodes=2)
    for ext in ("csv", "json", "png"):
        assert (tmp_path / f"{figure}.{ext}").stat().st_size > 0
    assert (tmp_path / f"{figure}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (tmp_path / f"{figure}.csv").open() as f:
        rows = list(csv.DictReader(f))
    points = summary["points"]
    assert points == 2 * seeds
    ids = {(r["series"], r["x"], r["seed"]) for r in rows}
    assert len(ids) == points  # every (point, seed) present
    if figure == "convergence":
        assert len(rows) == points * 2  # one row per training episode
    elif figure == "rate-over-time":
        assert len(rows) == points * 60  # one row per slot of the evaluation episode
    else:
        assert len(rows) == points  # one row per point and seed
    # aggregates recomputed from the CSV
    data = json.loads((tmp_path / f"{figure}.json").read_text())
    metric = "sum_rate_mbps" if figure == "rate-over-time" else "energy_j"
    groups = _recompute(rows)
    assert len(data["aggregates"]) == len(groups)
    for agg in data["aggregates"]:
        key = (agg["series"], "" if agg["x"] is None else str(agg["x"]),
               "" if agg["index"] is None else str(agg["index"]))
        members = groups[key]
        vals = [float(m[metric]) for m in members]
        assert agg[metric]["mean"] == pytest.approx(np.mean(vals))
        assert agg[metric]["ci95"] == pytest.approx(ci95_half_width(vals))
        assert agg["seeds"] == sorted(int(m["seed"]) for m in members)
    assert len(list((tmp_path / "configs" / figure).glob("*.json"))) == 2


def test_interrupted_reproduction_resumes_without_redoing(tmp_path):
    reproduce("ablation", "quick", 1, tmp_path, workers=1, progress=False, grid_limit=2,
              train_episodes=1)
    files = sorted((tmp_path / "points" / "ablation").glob("*.json"))
    assert len(files) == 2
    kept, removed = files
    kept_mtime = kept.stat().st_mtime_ns
    removed.unlink()  # as if the run had been interrupted before this point
    reproduce("ablation", "quick", 1, tmp_path, workers=1, progress=False, grid_limit=2,
              train_episodes=1)
    assert kept.stat().st_mtime_ns == kept_mtime  # not redone
    assert removed.is_file()  # redone
