"""`uavris calibrate`: recovering known channel parameters from measurements made by the
simulator's own path-loss models (TR 36.777 UMi-AV eq. (1); C0 d^-alpha) with noise."""

import csv

import numpy as np
import pytest
import yaml

from uavris_common.config import scenario_from_dict
from uavris_sim.calibrate import calibrate, fit_log_distance, main, read_measurements
from uavris_sim.physics.pathloss import (
    pathloss_exponent_db,
    pathloss_umi_av_db,
    shadow_fading_std_db,
)


def _write(path, uav, rx, gain_db, tx_dbm=20.0, los=None):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["uav_x_m", "uav_y_m", "uav_z_m", "rx_x_m", "rx_y_m", "rx_z_m",
                    "rx_power_dbm", "tx_power_dbm"] + (["los"] if los is not None else []))
        for i in range(len(gain_db)):
            w.writerow([*uav[i], *rx[i], tx_dbm + gain_db[i], tx_dbm]
                       + ([int(los[i])] if los is not None else []))
    return path


def _geometry(rng, n, height=100.0):
    uav = np.column_stack([rng.uniform(0, 500, n), rng.uniform(0, 500, n), np.full(n, height)])
    rx = np.column_stack([rng.uniform(0, 500, n), rng.uniform(0, 500, n), np.zeros(n)])
    return uav, rx, np.linalg.norm(uav - rx, axis=1)


def test_the_log_distance_parameters_come_back(tmp_path):
    rng = np.random.default_rng(1)
    uav, rx, d = _geometry(rng, 600)
    gain = -pathloss_exponent_db(d, c0_db=-35.0, exponent=3.2) + rng.normal(0, 4.0, d.size)
    m = read_measurements(_write(tmp_path / "m.csv", uav, rx, gain))
    free = fit_log_distance(m)
    assert abs(free.c0_db + 35.0) <= free.ci95(free.c0_se_db)
    assert abs(free.exponent - 3.2) <= free.ci95(free.exponent_se)
    assert free.exponent == pytest.approx(3.2, abs=0.15)
    assert free.residual_sigma_db == pytest.approx(4.0, rel=0.1)
    held = fit_log_distance(m, c0_db=-35.0)  # the true intercept held: a tighter exponent
    assert abs(held.exponent - 3.2) <= held.ci95(held.exponent_se) < free.ci95(free.exponent_se)


def test_umi_av_measurements_fit_umi_av(tmp_path):
    """Gains drawn from eq. (1) with TR 36.777's shadowing, link states known: UMi-AV
    has no bias, its residual sigma is the shadowing's, and it explains the data better
    than one log-distance line; LoS is stronger than NLoS."""
    rng = np.random.default_rng(2)
    uav, rx, d = _geometry(rng, 800)
    h = uav[:, 2] - rx[:, 2]
    los = rng.random(d.size) < 0.5
    sigma = shadow_fading_std_db(h, los)
    gain = -pathloss_umi_av_db(d, h, 2.0, los) + rng.normal(0, 1, d.size) * sigma
    report = calibrate("paper-default", read_measurements(
        _write(tmp_path / "m.csv", uav, rx, gain, los=los)))
    u = report["umi_av"]
    assert abs(u["bias_db"]) <= u["bias_ci95_db"]
    want = float(np.sqrt((sigma ** 2).mean()))
    assert u["residual_sigma_db"] == pytest.approx(want, rel=0.1)
    assert report["better_explained_by"] == "UMi-AV"
    assert report["los_minus_nlos_db_at_median_distance"]["db"] > 5.0
    assert report["los"]["rows"] + report["nlos"]["rows"] == d.size


def test_the_cli_writes_a_calibrated_scenario(tmp_path, capsys):
    rng = np.random.default_rng(3)
    uav, rx, d = _geometry(rng, 300)
    # paper-default's C0 is -30 dB: data made with it give the exponent back
    gain = -pathloss_exponent_db(d, c0_db=-30.0, exponent=3.0) + rng.normal(0, 2.0, d.size)
    path = _write(tmp_path / "m.csv", uav, rx, gain)
    out = tmp_path / "cal.yaml"
    assert main(["paper-default", str(path), "--out", str(out), "--json",
                 str(tmp_path / "r.json")]) == 0
    text = capsys.readouterr().out
    assert "log-distance, C0 held" in text and "better explained by" in text
    sc = scenario_from_dict(yaml.safe_load(out.read_text()))
    assert sc.channel.direct_link_model == "exponent"
    assert sc.channel.uav_user_exponent == pytest.approx(3.0, abs=0.05)
    assert sc.name == "paper-default-calibrated"


@pytest.mark.parametrize("body,words", [
    ("uav_x_m,uav_y_m\n1,2\n", "missing column"),
    ("uav_x_m,uav_y_m,uav_z_m,rx_x_m,rx_y_m,rx_z_m,rx_power_dbm\n1,2,100,3,4,0,-80\n",
     "--tx-power-dbm"),
    ("uav_x_m,uav_y_m,uav_z_m,rx_x_m,rx_y_m,rx_z_m,rx_power_dbm,tx_power_dbm\n"
     "1,2,100,3,4,0,nan,20\n", "line 2"),
    ("uav_x_m,uav_y_m,uav_z_m,rx_x_m,rx_y_m,rx_z_m,rx_power_dbm,tx_power_dbm,los\n"
     "1,2,100,3,4,0,-80,20,yes\n", "los must be 0 or 1"),
])
def test_bad_measurements_are_named(tmp_path, capsys, body, words):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    assert main(["paper-default", str(path)]) == 1
    assert words in capsys.readouterr().err


def test_bad_arguments_exit_2(tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["no-such-scenario", str(tmp_path / "x.csv")])
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        main(["paper-default", str(tmp_path / "missing.csv")])
