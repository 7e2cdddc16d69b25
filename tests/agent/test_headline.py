"""The headline-claims table (uavris_agent.headline) on a crafted claims figure whose
answers are known by construction."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from uavris_agent.headline import answer, main, markdown
from uavris_agent.reproduce import EPISODE_COLUMNS

N = 32


def _write(tmp_path, cells):
    """cells: {(group, policy): (energy J, satisfied fraction, return)}; the episodes
    scatter around those means by a known +-1 % pattern."""
    wiggle = np.where(np.arange(N) % 2 == 0, 1.01, 0.99)
    rows = []
    for (group, policy), (energy, sat, ret) in cells.items():
        for i in range(N):
            rows.append({"figure": "claims", "series": f"{group} | {policy}", "x": "",
                         "seed": 0, "scenario_hash": "h", "eval_seed": 1_000_000,
                         "episode": i, "return": ret, "energy_j": energy * wiggle[i],
                         "satisfied": sat, "sum_rate_mbps": 1.0, "physics_version": 1})
    with (tmp_path / "claims-episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EPISODE_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    (tmp_path / "claims.json").write_text(json.dumps({"budget": "full", "seeds": 1,
                                                      "physics_version": 1}))


def _cells():
    cells = {}
    for geo, e in (("paper-default", {"RIS-NOMA": (100, .6), "no RIS": (100, .6),
                                      "RIS-OMA": (100, .6), "3 clusters": (100, .6),
                                      "random phases": (110, .8)}),
                   ("ris-compact", {"RIS-NOMA": (70, .6), "no RIS": (100, .6),
                                    "RIS-OMA": (60, .6), "3 clusters": (77, .6),
                                    "random phases": (80, .6)})):
        for case, (energy, sat) in e.items():
            cells[(f"{geo}: {case}", "D-DQN")] = (energy, sat, -200.0)
            # a worse controller (lower return) whose numbers must not be used
            cells[(f"{geo}: {case}", "static")] = (1.0, 0.0, -900.0)
    return cells


def test_claims_verdicts_known_by_construction(tmp_path):
    _write(tmp_path, _cells())
    res = answer(tmp_path)
    got = {(r["geometry"], r["claim"].split(" (")[0]): r for r in res["claims"]}
    assert len(got) == 8
    for r in res["claims"]:
        assert r["case"]["controller"] == "D-DQN" and r["reference"]["controller"] == "D-DQN"
    pd = {k[1]: v for k, v in got.items() if k[0] == "paper-default"}
    rc = {k[1]: v for k, v in got.items() if k[0] == "ris-compact"}
    assert pd["energy saved by the RIS"]["verdict"].startswith("refuted: no measurable")
    # (100 - 70) / 100 = 30 % > the paper's 23.3 %
    ris = rc["energy saved by the RIS"]
    assert ris["relative_energy"]["mean_percent"] == pytest.approx(30.0)
    assert ris["verdict"] == "holds"
    # 70 / 60 - 1 = +16.7 % against the paper's -11.7 %
    oma = rc["RIS-NOMA vs RIS-OMA energy"]
    assert oma["relative_energy"]["mean_percent"] == pytest.approx(100 * (70 / 60 - 1))
    assert oma["verdict"] == "refuted: the opposite"
    # 77 / 70 - 1 = +10 %: the paper's +10.3 % lies in the interval
    assert rc["3 clusters vs 2 clusters energy"]["verdict"] == "holds"
    # designed (70) vs random (80): (80 - 70) / 80 = 12.5 % saved
    assert rc["designed phases save energy against random ones"]["relative_energy"][
        "mean_percent"] == pytest.approx(12.5)
    # paper-default: designed phases use 100 J against random's 110 J but serve 60 %
    # of the user-slots against 80 %
    phases = pd["designed phases save energy against random ones"]
    assert phases["verdict"].startswith("holds only by serving fewer users")
    assert "-20.0 points" in phases["verdict"]
    table = markdown(res)
    assert table.count("\n") == 9 and "ris-compact" in table


def test_missing_claims_figure_exits_2(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "uavris reproduce claims" in capsys.readouterr().err
