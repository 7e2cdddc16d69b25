"""Every /scene message of an episode validates against Foxglove's own SceneUpdate schema.

The schema is the file vendored from the ``@foxglove/schemas`` npm package (2.1.0), not
one written here; the MCAP files register that same schema on their /scene channel.
"""

import hashlib
import json
import math
from importlib import resources

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from uavris_common.config import load_scenario
from uavris_common.episode_log import iter_episode
from uavris_common.scene import (
    PRIMITIVE_KINDS,
    scene_update_schema,
    static_entities,
    telemetry_scene,
)
from uavris_common.settings import episode_path
from uavris_sim.episode_sink import EpisodeLogger
from uavris_sim.runner import SimRun
from uavris_sim.scene_layout import static_scene
from uavris_sim.world import WorldParams

# sha256 of the vendored file as scripts/vendor_foxglove_schemas.sh writes it from the
# package: an edit by hand fails here (re-vendor instead).
VENDORED_SHA256 = "bc563208a8b4bb2eaecd17713405ef2d9ba87264ac73ae375ba5ab30368c8991"


def _validator():
    schema = scene_update_schema()
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


def _errors(msg):
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
            for e in _validator().iter_errors(msg)]


def _play(tmp_path, scenario, episodes=1, num_envs=3, overrides=None):
    cfg = load_scenario(scenario, overrides)
    logger = EpisodeLogger(tmp_path, "r1", cfg, seed=2, algorithm="static", num_envs=num_envs,
                           episodes_total=episodes, log_envs=2)
    run = SimRun(cfg, num_envs, 2, episodes, episode_sink=logger)
    rng = np.random.default_rng(0)
    nvec = np.asarray(run.spec()["action_nvec"])
    rec = run.start()
    while rec is not None:
        rec = run.next_episode() if rec.episode_over else run.advance(
            rng.integers(0, nvec, size=(num_envs, len(nvec))))
    return cfg


def test_the_vendored_schema_is_the_package_file():
    raw = resources.files("uavris_common").joinpath("foxglove_schemas",
                                                    "SceneUpdate.json").read_bytes()
    assert hashlib.sha256(raw).hexdigest() == VENDORED_SHA256
    schema = json.loads(raw)
    assert schema["title"] == "foxglove.SceneUpdate"
    entity = schema["properties"]["entities"]["items"]
    # What makes it Foxglove's: every primitive array of an entity is required.
    assert set(PRIMITIVE_KINDS) <= set(entity["required"])


@pytest.mark.parametrize("scenario,overrides", [
    ("small", None),                                        # no buildings (3GPP LoS)
    ("paper-default", {"episode.length_slots": 6}),        # radio map: buildings, LoS flags
])
def test_every_scene_message_of_an_episode_validates(tmp_path, scenario, overrides):
    _play(tmp_path, scenario, overrides=overrides)
    path = episode_path(tmp_path, "r1", 0)
    scenes = [m.data for m in iter_episode(path, "/scene")]
    assert len(scenes) >= 7
    for i, msg in enumerate(scenes):
        assert _errors(msg) == [], f"/scene message {i}"
    # The file's /scene channel carries the same official schema.
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    (ch,) = [c for c in summary.channels.values() if c.topic == "/scene"]
    sch = summary.schemas[ch.schema_id]
    assert (sch.name, sch.encoding) == ("foxglove.SceneUpdate", "jsonschema")
    assert json.loads(sch.data) == scene_update_schema()


def test_the_validator_is_not_vacuous():
    """The defect of the old writer (primitive arrays left out) is caught."""
    cfg = load_scenario("paper-default")
    msg = static_scene(cfg)
    assert _errors(msg) == []
    broken = json.loads(json.dumps(msg))
    for e in broken["entities"]:
        for kind in ("arrows", "cylinders", "models", "texts"):
            del e[kind]
    errors = _errors(broken)
    assert len(errors) == 2 * 4 and all("is a required property" in e for e in errors)
    wrong = json.loads(json.dumps(msg))
    wrong["entities"][0]["cubes"][0]["size"]["x"] = "10"
    assert _errors(wrong)


def _rotate(q, v):
    """v rotated by the unit quaternion q (x, y, z, w): v + 2w(u x v) + 2 u x (u x v)."""
    u = np.array([q["x"], q["y"], q["z"]])
    v = np.asarray(v, dtype=float)
    t = 2 * np.cross(u, v)
    return v + q["w"] * t + np.cross(u, t)


@pytest.mark.parametrize("facing", ["+x", "-x", "+y", "-y"])
def test_ris_arrow_points_the_way_the_panel_faces(facing):
    cfg = load_scenario("paper-default", {"ris.facing": facing})
    params = WorldParams.from_scenario(cfg)
    ris = {e["id"]: e for e in static_scene(cfg)["entities"]}["ris"]
    (arrow,) = ris["arrows"]
    # An arrow primitive points along +x of its pose.
    direction = _rotate(arrow["pose"]["orientation"], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(direction, params.ris_normal, atol=1e-12)
    centre = np.mean([[p["x"], p["y"], p["z"]] for p in ris["triangles"][0]["points"]], axis=0)
    np.testing.assert_allclose([arrow["pose"]["position"][k] for k in "xyz"],
                               params.ris_position_m, atol=1e-9)
    np.testing.assert_allclose(centre, params.ris_position_m, atol=1e-9)


def test_buildings_are_the_radio_map_boxes():
    cfg = load_scenario("paper-default")
    params = WorldParams.from_scenario(cfg)
    cubes = {e["id"]: e for e in static_scene(cfg)["entities"]}["buildings"]["cubes"]
    assert len(cubes) == params.buildings.num_buildings > 0
    lo = np.array([[c["pose"]["position"][k] - c["size"][k] / 2 for k in "xyz"] for c in cubes])
    hi = np.array([[c["pose"]["position"][k] + c["size"][k] / 2 for k in "xyz"] for c in cubes])
    np.testing.assert_allclose(lo, params.buildings.lo_m, atol=1e-9)
    np.testing.assert_allclose(hi, params.buildings.hi_m, atol=1e-9)
    assert static_scene(load_scenario("small"))["entities"][0]["cubes"] == []


class _Tel:
    uav_position_m = [[1.0, 2.0, 100.0], [0.0, 0.0, 50.0]]
    user_positions_m = [[[10.0, 0.0], [0.0, 10.0], [5.0, 5.0]], [[0.0, 0.0]] * 3]
    satisfied = [[True, True, False], [False] * 3]
    los = {"uav_user": [[False, True, True], [True] * 3]}


def test_links_follow_the_los_flags_else_rate_min():
    by_id = {e["id"]: e for e in telemetry_scene(_Tel(), timestamp_ns=0)["entities"]}
    assert set(by_id) == {"uav", "users", "links"}
    green, red = by_id["links"]["lines"]
    assert green["color"]["g"] > green["color"]["r"] and red["color"]["r"] > red["color"]["g"]
    ends = lambda line: [(p["x"], p["y"]) for p in line["points"][1::2]]  # noqa: E731
    assert ends(green) == [(0.0, 10.0), (5.0, 5.0)] and ends(red) == [(10.0, 0.0)]
    no_los = _Tel()
    no_los.los = {}
    green, red = {e["id"]: e for e in telemetry_scene(no_los, timestamp_ns=0)[
        "entities"]}["links"]["lines"]
    assert ends(green) == [(10.0, 0.0), (0.0, 10.0)] and ends(red) == [(5.0, 5.0)]
    env1 = {e["id"]: e for e in telemetry_scene(_Tel(), timestamp_ns=0, env=1)["entities"]}
    assert env1["uav"]["spheres"][0]["pose"]["position"]["z"] == 50.0
    with pytest.raises(ValueError, match="env"):
        telemetry_scene(_Tel(), timestamp_ns=0, env=2)
    assert _errors(telemetry_scene(_Tel(), timestamp_ns=1_500_000_000)) == []


def test_static_entities_reject_bad_input():
    ris = [[0, 0, 10], [1, 0, 10], [1, 0, 11], [0, 0, 11]]
    with pytest.raises(ValueError, match="ris_normal"):
        static_entities([], ris, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="buildings_lo_hi"):
        static_entities([[[0, 0, 5], [1, 1, 0]]], ris)
    assert math.isclose(static_entities([], ris, [0, 1, 0])[1]["arrows"][0]["pose"][
        "orientation"]["z"], math.sqrt(0.5))
