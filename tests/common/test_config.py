"""Scenario configuration: validation errors name the field, packaged scenarios load."""

import json

import pytest
from uavris_common.config import (
    ScenarioConfig,
    ScenarioError,
    load_scenario,
    nest_overrides,
    packaged_scenarios,
)


def test_packaged_scenarios_exist():
    names = packaged_scenarios()
    assert {"paper-default", "small"} <= set(names)
    for name in names:
        cfg = load_scenario(name)
        assert cfg.name == name


def test_paper_default_matches_table_ii():
    cfg = load_scenario("paper-default")
    # Table II of the paper
    assert cfg.channel.carrier_ghz == 2.0
    assert cfg.uav.speed_mps == 5.0
    assert cfg.channel.uav_user_exponent == 3.5
    assert cfg.channel.uav_ris_exponent == 2.2
    assert cfg.channel.ris_user_exponent == 2.8
    assert cfg.channel.ris_c0_db == -30.0
    assert cfg.channel.noise_psd_dbm_hz == -169.0
    # the paper-default: K=4, M=4, N=24, NOMA, radio map
    assert (cfg.users.num_users, cfg.uav.num_antennas, cfg.ris.num_elements) == (4, 4, 24)
    assert cfg.access.multiple_access == "noma" and cfg.channel.mode == "radiomap"


def test_unknown_key_is_rejected_with_its_path():
    with pytest.raises(ScenarioError, match=r"uav\.altitude"):
        load_scenario("paper-default", {"uav.altitude": 100})


def test_altitude_range_for_umi_av():
    with pytest.raises(ScenarioError, match=r"altitude_m must be in \(22.5, 300.0\]"):
        load_scenario("paper-default", {"uav.altitude_m": 20.0})
    with pytest.raises(ScenarioError, match="altitude_m"):
        load_scenario("paper-default", {"uav.altitude_m": 301.0})
    # the exponent model has no such range
    cfg = load_scenario(
        "paper-default", {"uav.altitude_m": 20.0, "channel.direct_link_model": "exponent"}
    )
    assert cfg.uav.altitude_m == 20.0


def test_noma_needs_even_users_and_enough_antennas():
    with pytest.raises(ScenarioError, match="even for NOMA"):
        load_scenario("paper-default", {"users.num_users": 5})
    with pytest.raises(ScenarioError, match=r"num_antennas \(M=2\) must be >= the number of ZF beams \(4"):
        load_scenario("paper-oma", {"uav.num_antennas": 2})
    # NOMA needs only K/2 beams
    assert load_scenario("paper-default", {"uav.num_antennas": 2}).num_beams == 2


def test_out_of_range_value_names_field():
    with pytest.raises(ScenarioError, match=r"ris\.amplitude"):
        load_scenario("paper-default", {"ris.amplitude": 1.5})
    with pytest.raises(ScenarioError, match=r"access\.multiple_access"):
        load_scenario("paper-default", {"access.multiple_access": "cdma"})


def test_overrides_forms_are_equivalent():
    a = load_scenario("paper-default", {"ris.mode": "none"})
    b = load_scenario("paper-default", {"ris__mode": "none"})
    c = load_scenario("paper-default", {"ris": {"mode": "none"}})
    assert a == b == c
    assert nest_overrides({"a.b": 1, "a.c": 2}) == {"a": {"b": 1, "c": 2}}


def test_files_yaml_json_toml(tmp_path):
    base = load_scenario("small").model_dump(mode="json")
    (tmp_path / "s.json").write_text(json.dumps(base))
    (tmp_path / "s.yaml").write_text("users: {num_users: 2}\nuav: {num_antennas: 2}\n")
    (tmp_path / "s.toml").write_text("[users]\nnum_users = 2\n")
    assert load_scenario(str(tmp_path / "s.json")).stable_hash() == load_scenario("small").stable_hash()
    assert load_scenario(str(tmp_path / "s.yaml")).users.num_users == 2
    assert load_scenario(str(tmp_path / "s.toml")).name == "s"
    (tmp_path / "bad.yaml").write_text("- just\n- a list\n")
    with pytest.raises(ScenarioError, match="mapping"):
        load_scenario(str(tmp_path / "bad.yaml"))
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("no-such-scenario")


def test_frozen_and_hash_ignores_name():
    cfg = load_scenario("small")
    with pytest.raises(Exception):
        cfg.users.num_users = 3  # type: ignore[misc]
    renamed = ScenarioConfig.model_validate({**cfg.model_dump(), "name": "other"})
    assert renamed.stable_hash() == cfg.stable_hash()
    changed = load_scenario("small", {"users.rate_min_bps": 3.0e6})
    assert changed.stable_hash() != cfg.stable_hash()


def test_users_region_defaults_to_the_area_and_hotspot_needs_a_centre():
    cfg = load_scenario("paper-default")
    assert cfg.users.region == "area"
    assert cfg.users.region_bounds_m(cfg.area) == ((0.0, 0.0), (500.0, 500.0))
    with pytest.raises(ScenarioError, match="users.hotspot_center_m is required"):
        load_scenario("paper-default", {"users.region": "hotspot"})
    cfg = load_scenario("paper-default", {"users.region": "hotspot",
                                          "users.hotspot_center_m": [100, 50],
                                          "users.hotspot_half_size_m": 5})
    assert cfg.users.region_bounds_m(cfg.area) == ((95.0, 45.0), (105.0, 55.0))


@pytest.mark.parametrize("centre, half, match", [
    ((5.0, 250.0), 10.0, "must lie inside the area"),  # sticks out west
    ((250.0, 495.0), 10.0, "must lie inside the area"),  # sticks out north
    ((250.0, 250.0), 0.0, "hotspot_half_size_m"),
])
def test_hotspot_square_must_lie_in_the_area(centre, half, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("paper-default", {"users.region": "hotspot",
                                        "users.hotspot_center_m": list(centre),
                                        "users.hotspot_half_size_m": half})


def test_hotspot_with_a_trace_is_an_error(tmp_path):
    trace = tmp_path / "t.csv"
    trace.write_text("t_s,user,x_m,y_m\n0,0,1,1\n")
    with pytest.raises(ScenarioError, match="needs users.mobility 'random_walk'"):
        load_scenario("paper-default", {"users.region": "hotspot", "users.mobility": "trace",
                                        "users.trace_path": str(trace),
                                        "users.hotspot_center_m": [100, 100]})


def test_a_knob_added_later_leaves_old_scenarios_hash_at_its_default():
    """Checkpoints carry the scenario hash and a resume checks it: a knob added with a
    default that is what the simulator did before (uav.move_action = compass) must not
    change the hash, or every earlier run stops resuming. 8af333c7d5c58c64 is
    paper-default's hash at commit 0d2fa6b, before move_action existed."""
    sc = load_scenario("paper-default")
    assert sc.uav.move_action == "compass"
    assert sc.stable_hash() == "8af333c7d5c58c64"
    moved = load_scenario("paper-default", {"uav.move_action": "toward_user"})
    assert moved.stable_hash() != sc.stable_hash()
