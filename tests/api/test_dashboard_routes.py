"""The dashboard's page and its two read-only routes: the static scene, decoded episodes."""

from __future__ import annotations

import jsonschema
import numpy as np
import pytest
from uavris_common.config import load_scenario
from uavris_common.scene import scene_update_schema
from uavris_sim.world import WorldParams

from .fakes import write_episode

pytestmark = pytest.mark.timeout(60)


def test_page_and_assets_are_served_without_touching_the_api(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "uavris-twin dashboard" in r.text and "/ui/app.js" in r.text
    for path, kind in (("/ui/app.js", "javascript"), ("/ui/scene.js", "javascript"),
                       ("/ui/style.css", "text/css"),
                       ("/ui/vendor/uplot/uPlot.iife.min.js", "javascript"),
                       ("/ui/vendor/uplot/LICENSE", "")):
        a = client.get(path)
        assert a.status_code == 200, path
        assert kind in a.headers["content-type"], (path, a.headers["content-type"])
    assert client.get("/ui/nothing.js").status_code == 404
    # The API keeps its paths and its JSON errors; the page is not in the schema.
    assert client.get("/no-such-path").json() == {"detail": "Not Found"}
    assert client.get("/health").json()["status"] == "ok"
    paths = client.get("/openapi.json").json()["paths"]
    assert "/" not in paths and not any(p.startswith("/ui") for p in paths)
    assert {"/runs/{run_id}/scene", "/runs/{run_id}/episodes/{index}/messages"} <= set(paths)


def _validate(msg):
    schema = scene_update_schema()
    jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)(
        schema).validate(msg)


def test_scene_is_the_runs_static_layout(client):
    # A stored scenario: the run keeps its own copy, so the scene follows the run.
    assert client.post("/scenarios", json={"name": "city-west", "base": "paper-default",
                                           "overrides": {"ris.facing": "-x"}}).status_code == 201
    rid = client.post("/runs", json={"scenario": "city-west", "episodes": 1}).json()["id"]
    r = client.get(f"/runs/{rid}/scene")
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    scene = r.json()
    _validate(scene)
    params = WorldParams.from_scenario(load_scenario("paper-default", {"ris.facing": "-x"}))
    by_id = {e["id"]: e for e in scene["entities"]}
    assert set(by_id) == {"buildings", "ris"}
    assert len(by_id["buildings"]["cubes"]) == params.buildings.num_buildings
    q = by_id["ris"]["arrows"][0]["pose"]["orientation"]
    # yaw 180 degrees: the arrow (+x of its pose) points to -x
    assert abs(q["z"]) == pytest.approx(1.0) and q["w"] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose([by_id["ris"]["arrows"][0]["pose"]["position"][k] for k in "xyz"],
                               params.ris_position_m)
    small = client.post("/runs", json={"scenario": "small", "episodes": 1}).json()["id"]
    assert {e["id"]: e for e in client.get(f"/runs/{small}/scene").json()["entities"]}[
        "buildings"]["cubes"] == []  # no radio map, no buildings
    assert client.get("/runs/run-nope/scene").status_code == 404


def test_a_scenarios_scene_is_there_before_any_run(client):
    """GET /scenarios/{name}/scene (the dashboard's preview): a stored scenario's own
    layout, the same body a run of it gets; 404 for an unknown name."""
    assert client.post("/scenarios", json={"name": "city-east", "base": "paper-default",
                                           "overrides": {"ris.facing": "-x"}}).status_code == 201
    r = client.get("/scenarios/city-east/scene")
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    _validate(r.json())
    params = WorldParams.from_scenario(load_scenario("paper-default", {"ris.facing": "-x"}))
    by_id = {e["id"]: e for e in r.json()["entities"]}
    assert len(by_id["buildings"]["cubes"]) == params.buildings.num_buildings
    np.testing.assert_allclose([by_id["ris"]["arrows"][0]["pose"]["position"][k] for k in "xyz"],
                               params.ris_position_m)
    rid = client.post("/runs", json={"scenario": "city-east", "episodes": 1}).json()["id"]
    assert client.get(f"/runs/{rid}/scene").content == r.content
    assert client.get("/scenarios/small/scene").json()["entities"][0]["cubes"] == []
    assert client.get("/scenarios/no-such/scene").status_code == 404


@pytest.fixture
def run_id(client, settings):
    rid = client.post("/runs", json={"scenario": "small", "episodes": 2}).json()["id"]
    write_episode(settings.data_dir, rid, 0, 5)
    write_episode(settings.data_dir, rid, 1, 3, part=True)  # still being written
    return rid


def test_messages_of_an_episode_in_log_time_order(client, run_id):
    r = client.get(f"/runs/{run_id}/episodes/0/messages")
    assert r.status_code == 200
    body = r.json()
    assert body["total"] == 17 and len(body["messages"]) == 17  # 6 states, 5 actions, 6 tel
    times = [m["log_time_ns"] for m in body["messages"]]
    assert times == sorted(times)
    tel = client.get(f"/runs/{run_id}/episodes/0/messages",
                     params={"topic": "/telemetry"}).json()["messages"]
    assert [m["data"]["step"] for m in tel] == list(range(6))
    assert [m["sequence"] for m in tel] == list(range(6))
    assert tel[2]["data"]["uav_position_m"] == [[0.0, 0.0, 100.0]]
    two = client.get(f"/runs/{run_id}/episodes/0/messages",
                     params={"topic": ["/telemetry", "/action"], "offset": 3, "limit": 4}).json()
    assert two["total"] == 11 and len(two["messages"]) == 4 and two["offset"] == 3
    assert {m["topic"] for m in two["messages"]} <= {"/telemetry", "/action"}


def test_messages_errors(client, run_id, settings):
    base = f"/runs/{run_id}/episodes"
    assert client.get(f"{base}/1/messages").status_code == 404  # .part is never served
    assert client.get(f"{base}/7/messages").status_code == 404
    assert client.get("/runs/run-nope/episodes/0/messages").status_code == 404
    bad = client.get(f"{base}/0/messages", params={"topic": "/secret"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][:2] == ["query", "topic"]
    assert client.get(f"{base}/0/messages", params={"limit": 0}).status_code == 422
    assert client.get(f"{base}/0/messages", params={"limit": "1.0"}).status_code == 422
    path = settings.data_dir / "runs" / run_id / "episodes" / "000000.mcap"
    path.write_bytes(b"not an mcap file at all")
    r = client.get(f"{base}/0/messages")
    assert r.status_code == 409 and "not a readable MCAP file" in r.json()["detail"]
