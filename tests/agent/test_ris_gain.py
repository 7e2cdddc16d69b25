"""``uavris reproduce ris-gain``: the sweep's geometry family, outputs and CLI."""

import csv
import json

import pytest
from uavris_agent import reproduce, ris_gain
from uavris_common.config import load_scenario

TINY = ris_gain.Grid(ris_height_m=(10.0, 20.0), hotspot_distance_m=(12.0,),
                     ris_shapes=((8, 8),), batch=32)


def test_ris_compact_is_the_family_at_its_point():
    base = load_scenario("ris-compact")
    point = load_scenario("ris-compact", ris_gain.family_overrides(20.0, 12.0, 8, 8))
    assert point.stable_hash() == base.stable_hash()


def test_courtyard_needs_the_hotspot_off_the_facade():
    with pytest.raises(ValueError, match="hotspot_distance_m"):
        ris_gain.courtyard_boxes(ris_gain.HOTSPOT_HALF_SIZE_M, 20.0)
    with pytest.raises(ValueError, match="ris_height_m"):
        ris_gain.courtyard_boxes(12.0, 0.0)


def test_sweep_rows_and_the_roof_line():
    rows = ris_gain.sweep(TINY, seeds=2)
    assert len(rows) == 2 * 2
    assert all(r["samples"] == 32 * 4 for r in rows)
    by_height = {z: [r for r in rows if r["ris_height_m"] == z] for z in (10.0, 20.0)}
    # Hand geometry: at 20 m the RIS is above the 15 m blocks and below the 30 m UAV, so
    # the RIS->UAV segment rises over every roof: always LoS. At 10 m it reaches 15 m only
    # after a quarter of its horizontal run, so it clears the blocks (inner faces 10 m
    # west/east and 30 m north of the RIS) only for a UAV within 4 x those distances in
    # their direction: blocked over most of the 300 m area, and the RIS adds little there.
    assert all(r["los_uav_ris"] == 1.0 for r in by_height[20.0])
    assert all(r["los_uav_ris"] < 0.3 for r in by_height[10.0])
    for lo, hi in zip(by_height[10.0], by_height[20.0]):
        assert hi["frac_gain_ge_3db"] > lo["frac_gain_ge_3db"]
    for r in rows:  # every user in the hot-spot sees the RIS; a gain is never a loss
        assert r["los_ris_user"] == 1.0
        assert 0.0 <= r["frac_random_gain_ge_3db"] <= r["frac_gain_ge_3db"] <= 1.0
        assert r["median_gain_db"] >= 0.0


def test_cli_writes_csv_json_png(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(ris_gain.GRIDS, "quick", TINY)
    rc = reproduce.main(["ris-gain", "--seeds", "2", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    assert "ris-gain: 2 grid points" in capsys.readouterr().out
    with (tmp_path / "ris-gain.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and set(ris_gain.CSV_COLUMNS) == set(rows[0])
    summary = json.loads((tmp_path / "ris-gain.json").read_text())
    assert summary["points"] == 2 and summary["seeds"] == 2
    assert summary["base_point"] == {"ris_height_m": 20.0, "hotspot_distance_m": 12.0,
                                     "num_elements": 64}
    agg = summary["aggregates"][0]
    assert agg["seeds"] == [0, 1] and agg["frac_gain_ge_3db"]["ci95"] is not None
    assert (tmp_path / "ris-gain.png").stat().st_size > 1000


def test_cli_rejects_a_bad_budget(tmp_path, capsys):
    assert reproduce.main(["ris-gain", "--budget", "huge", "--out", str(tmp_path)]) == 2
    assert "unknown budget" in capsys.readouterr().err
