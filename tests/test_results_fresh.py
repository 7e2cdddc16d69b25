"""Committed results are never stale without saying so (issue #23).

* ``docs/results/physics.json`` holds the fingerprint of ``PHYSICS_VERSION``: when the
  simulator's numbers move and the version does not, this fails (bump it, regenerate).
* Every file under docs/results records the physics version and the scenario hash this
  code gives it (``uavris_agent.freshness``). The files made before versions were
  recorded, and not re-verified since, are listed in ``KNOWN_STALE``: the list may only
  shrink. A stale file that is not on it fails the test, and so does a listed file that
  is fresh again (take it off the list). docs/results.md marks the same files stale.
"""

from __future__ import annotations

import json
from pathlib import Path

from uavris_agent.freshness import check
from uavris_sim.physics_version import PHYSICS_VERSION, fingerprint

ROOT = Path(__file__).resolve().parents[1] / "docs" / "results"

# Empty since issue #23 regenerated Figs. 6-11, the energy models and the headline claims
# on physics version 1. A file may only join it with a reason in docs/results.md.
KNOWN_STALE: set[str] = set()


def test_the_physics_fingerprint_is_the_one_of_this_version():
    stored = json.loads((ROOT / "physics.json").read_text())
    assert stored["physics_version"] == PHYSICS_VERSION, (
        "docs/results/physics.json is of another physics version: after a deliberate bump "
        "write it with `python -m uavris_sim.physics_version --write docs/results/physics.json`")
    assert fingerprint() == stored["fingerprint"], (
        "the simulator's numbers changed for unchanged scenarios: bump PHYSICS_VERSION in "
        "uavris_sim/physics_version.py (say what changed there), rewrite physics.json and "
        "regenerate or mark stale the results in docs/results")


def test_every_committed_result_is_fresh_or_known_stale():
    found = {f.path: f.reason for f in check(ROOT)}
    unexpected = {p: r for p, r in found.items() if p not in KNOWN_STALE}
    assert not unexpected, "stale results: " + "; ".join(f"{p}: {r}" for p, r in
                                                        sorted(unexpected.items()))
    fresh_again = sorted(KNOWN_STALE - set(found))
    assert not fresh_again, f"fresh again, take them off KNOWN_STALE: {fresh_again}"


def test_the_checker_names_what_is_stale(tmp_path):
    from uavris_common.config import load_scenario

    sc = load_scenario("small")
    good = {"scenario": sc.model_dump(mode="json"), "scenario_hash": sc.stable_hash(),
            "physics_version": PHYSICS_VERSION}
    run = tmp_path / "checkpoints" / "small" / "ddqn-seed0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(good))
    assert check(tmp_path) == []
    (run / "config.json").write_text(json.dumps(good | {"scenario_hash": "0" * 16}))
    (tmp_path / "old.json").write_text(json.dumps({"figure": "x"}))
    (tmp_path / "later.json").write_text(json.dumps({"physics_version": PHYSICS_VERSION + 1}))
    (tmp_path / "table.csv").write_text("a,physics_version\n1,1\n2,0\n")
    (tmp_path / "plain.csv").write_text("a,b\n1,2\n")
    got = {f.path: f.reason for f in check(tmp_path)}
    assert "this code gives its scenario" in got["checkpoints/small/ddqn-seed0/config.json"]
    assert "no physics_version" in got["old.json"]
    assert f"this code is {PHYSICS_VERSION}" in got["later.json"]
    assert "physics_version 0 in some rows" in got["table.csv"]
    assert "no physics_version column" in got["plain.csv"]


def test_a_figures_rows_are_checked_against_the_hash_of_their_point(tmp_path):
    """FIGURE.csv rows name their point (series, x); the checker rebuilds the figure's
    points from FIGURE.json's budget and seeds and compares the scenario hashes."""
    from uavris_agent.figures import points_for
    from uavris_agent.figure_data import CSV_COLUMNS
    from uavris_agent.figure_point import point_scenario

    p = next(p for p in points_for("altitude", "full", 1) if p.x == 200.0)
    good = point_scenario(p).stable_hash()
    (tmp_path / "altitude.json").write_text(json.dumps(
        {"figure": "altitude", "budget": "full", "seeds": 1, "grid": "short",
         "grid_limit": None, "physics_version": PHYSICS_VERSION}))

    def write(hash_, series=p.series, x="200.0"):
        row = {k: "" for k in CSV_COLUMNS} | {"series": series, "x": x,
                                               "scenario_hash": hash_,
                                               "physics_version": PHYSICS_VERSION}
        (tmp_path / "altitude.csv").write_text(",".join(CSV_COLUMNS) + "\n"
                                               + ",".join(str(row[k]) for k in CSV_COLUMNS)
                                               + "\n")

    write(good)
    assert check(tmp_path) == []
    write("0" * 16)
    assert "this code gives " + good in check(tmp_path)[0].reason
    write(good, x="123.0")
    assert "no such point" in check(tmp_path)[0].reason
