"""The headline-claims table (uavris_agent.headline) on a crafted claims figure whose
answers are known by construction."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from uavris_agent.headline import answer, main, markdown
from uavris_agent.figure_data import EPISODE_COLUMNS

N = 32


ALGO = {"best constant": "best-constant", "static": "static", "PPO-batched": "ppo-batched"}


def _write(tmp_path, cells):
    """cells: {(group, policy): (energy J, satisfied fraction, return[, seeds])}; the
    episodes scatter around those means by a known +-1 % pattern; a learner's seeds
    by +-2 % of the energy."""
    wiggle = np.where(np.arange(N) % 2 == 0, 1.01, 0.99)
    rows, fig_rows = [], []
    for (group, policy), (energy, sat, ret, *seeds) in cells.items():
        seeds = seeds[0] if seeds else [0]
        for k, seed in enumerate(seeds):
            scale = 1.0 + 0.02 * (k - (len(seeds) - 1) / 2)
            fig_rows.append({"series": f"{group} | {policy}", "algo": ALGO[policy],
                             "seed": seed})
            for i in range(N):
                rows.append({"figure": "claims", "series": f"{group} | {policy}", "x": "",
                             "seed": seed, "scenario_hash": "h", "eval_seed": 1_000_000,
                             "episode": i, "return": ret,
                             "energy_j": energy * scale * wiggle[i], "satisfied": sat,
                             "sum_rate_mbps": 1.0, "physics_version": 1})
    with (tmp_path / "claims-episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EPISODE_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    with (tmp_path / "claims.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["series", "algo", "seed"])
        w.writeheader()
        w.writerows(fig_rows)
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
            cells[(f"{geo}: {case}", "best constant")] = (energy, sat, -200.0)
            # a worse controller (lower return) whose numbers must not be used
            cells[(f"{geo}: {case}", "static")] = (1.0, 0.0, -900.0)
    return cells


def test_claims_verdicts_known_by_construction(tmp_path):
    _write(tmp_path, _cells())
    res = answer(tmp_path)
    got = {(r["geometry"], r["claim"].split(" (")[0]): r for r in res["claims"]}
    assert len(got) == 8
    for r in res["claims"]:
        assert r["case"]["controller"] == "best constant"
        assert r["reference"]["controller"] == "best constant"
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


def test_a_learner_is_judged_over_its_training_seeds(tmp_path):
    """Two trainings differ by what each found: a learner's interval is over its
    per-seed means, and one seed gives no verdict."""
    cells = _cells()
    cells[("ris-compact: RIS-NOMA", "PPO-batched")] = (70, .6, -100.0, [0, 10_000, 20_000])
    cells[("ris-compact: no RIS", "PPO-batched")] = (100, .6, -100.0, [0])
    _write(tmp_path, cells)
    got = {(r["geometry"], r["claim"].split(" (")[0]): r for r in answer(tmp_path)["claims"]}
    ris = got[("ris-compact", "energy saved by the RIS")]
    assert ris["case"]["controller"] == "PPO-batched" and ris["case"]["seeds"] == [0, 10_000, 20_000]
    assert ris["verdict"].startswith("undecided: one training seed")
    # against a fixed policy: seed means 68.6, 70, 71.4 J (sd 1.4) vs the RIS-OMA constant
    oma = got[("ris-compact", "RIS-NOMA vs RIS-OMA energy")]
    assert oma["relative_energy"]["mean_percent"] == pytest.approx(100 * (70 / 60 - 1))
    assert oma["relative_energy"]["ci95_percent"] > 100 * 4.303 * 1.4 / np.sqrt(3) / 60 * 0.9
    assert oma["verdict"] == "refuted: the opposite"
