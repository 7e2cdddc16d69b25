"""The live Foxglove bridge, seen by a real client of the Foxglove WebSocket protocol.

The server is the foxglove-sdk's own (loopback, a free port); samples go in through
``Bridge.on_sample`` exactly as the Zenoh subscription hands them over. The slow
end-to-end test with real nodes is in tests/integration/test_foxglove_live.py.
"""

from __future__ import annotations

import json
import time

import jsonschema
import pytest

foxglove = pytest.importorskip("foxglove")

from uavris_common.config import load_scenario  # noqa: E402
from uavris_common.foxglove_bridge import Bridge  # noqa: E402
from uavris_common.messages import Telemetry, encode_json  # noqa: E402
from uavris_common.scene import scene_update_schema  # noqa: E402
from uavris_sim.scene_layout import static_scene  # noqa: E402

from .foxglove_ws import FoxgloveClient  # noqa: E402

pytestmark = pytest.mark.timeout(60)

STATIC = static_scene(load_scenario("paper-default"))["entities"]


def tel(run_id="run-a", episode=0, step=1, rates=(2e6, 0.5e6), x=10.0):
    return Telemetry(run_id=run_id, episode=episode, step=step,
                     uav_position_m=[[x, 20.0, 100.0], [0.0, 0.0, 100.0]],
                     user_positions_m=[[[1.0, 2.0], [3.0, 4.0]], [[0.0, 0.0], [1.0, 1.0]]],
                     rates_bps=[list(rates), [0.0, 0.0]], rate_min_bps=1e6,
                     satisfied=[[r >= 1e6 for r in rates], [False, False]],
                     propulsion_power_w=[150.0, 160.0], energy_j=[150.0, 160.0],
                     tx_power_w=[0.2, 0.1], reward=[-1.5, -2.0],
                     los={"uav_user": [[True, False], [True, True]]})


@pytest.fixture
def served():
    ctx = foxglove.Context()
    fetched = []

    def fetch(run_id):
        fetched.append(run_id)
        return STATIC

    bridge = Bridge(ctx, fetch, max_scene_hz=1000.0, switch_after_s=0.3)
    from uavris_common.foxglove_bridge import _listener

    server = foxglove.start_server(host="127.0.0.1", port=0, context=ctx,
                                   server_listener=_listener(bridge))
    bridge.start()
    client = FoxgloveClient(f"ws://127.0.0.1:{server.port}")
    try:
        yield bridge, client, fetched
    finally:
        client.close()
        bridge.close()
        server.stop()


def _validator():
    schema = scene_update_schema()
    return jsonschema.validators.validator_for(
        schema, default=jsonschema.Draft202012Validator)(schema)


def _collect(client, bridge, samples, want, timeout_s=10.0):
    """Feed ``samples`` (again and again) until ``want(got)`` holds for the messages."""
    got = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for s in samples:
            bridge.on_sample("uavris/runs/x/telemetry", encode_json(s))
        for topic, log_time, payload in client.messages(timeout_s=0.3):
            got.append((topic, log_time, json.loads(payload)))
            if want(got):
                return got
    raise AssertionError(f"got {[(t, m.get('entities', m)) for t, _, m in got][:5]}")


def test_channels_are_advertised_with_the_official_scene_schema(served):
    _bridge, client, _ = served
    client.wait_channels("/scene", "/rates", "/power", "/reward")
    assert client.server_info["name"] is not None
    scene = client.channels["/scene"]
    assert (scene["encoding"], scene["schemaName"]) == ("json", "foxglove.SceneUpdate")
    assert scene.get("schemaEncoding", "jsonschema") == "jsonschema"
    assert json.loads(scene["schema"]) == scene_update_schema()


def test_a_subscribed_client_gets_decodable_scene_updates_with_the_static_layout(served):
    bridge, client, fetched = served
    client.wait_channels("/scene", "/rates")
    client.subscribe("/scene")
    client.subscribe("/rates")
    time.sleep(0.3)  # the subscription reaches the server before the first sample
    got = _collect(client, bridge, [tel(step=1)],
                   lambda g: {t for t, _, _ in g} >= {"/scene", "/rates"})
    scenes = [m for t, _, m in got if t == "/scene"]
    for m in scenes:
        assert list(_validator().iter_errors(m)) == []
    ids = [e["id"] for e in scenes[0]["entities"]]
    # Subscribing asked for the static entities; then they come only at step 0.
    assert ids == ["buildings", "ris", "uav", "users", "links"]
    assert fetched == ["run-a"]
    by_id = {e["id"]: e for e in scenes[0]["entities"]}
    assert by_id["uav"]["spheres"][0]["pose"]["position"] == {"x": 10.0, "y": 20.0, "z": 100.0}
    green, red = by_id["links"]["lines"]  # user 1 LoS, user 2 not
    assert green["points"][1] == {"x": 1.0, "y": 2.0, "z": 0.0}
    assert red["points"][1] == {"x": 3.0, "y": 4.0, "z": 0.0}
    rates = next(m for t, _, m in got if t == "/rates")
    assert rates["rates_mbps"] == [2.0, 0.5] and rates["rate_min_mbps"] == 1.0
    assert rates["satisfied"] == [True, False] and rates["satisfied_fraction"] == 0.5
    later = _collect(client, bridge, [tel(step=2, x=11.0)],
                     lambda g: any(t == "/scene" for t, _, _ in g))
    assert [e["id"] for e in next(m for t, _, m in later if t == "/scene")["entities"]] == [
        "uav", "users", "links"]
    zero = _collect(client, bridge, [tel(episode=1, step=0)],
                    lambda g: any(t == "/scene" and m["entities"][0]["id"] == "buildings"
                                  for t, _, m in g))
    assert zero


def test_follows_one_run_and_switches_when_it_goes_quiet(served):
    bridge, _client, fetched = served
    bridge.handle(tel(run_id="run-a"))
    bridge.handle(tel(run_id="run-b"))  # run-a is still going: ignored
    assert bridge.run_id == "run-a"
    time.sleep(0.4)
    bridge.handle(tel(run_id="run-b"))
    assert bridge.run_id == "run-b" and fetched == ["run-a", "run-b"]


def test_malformed_samples_are_dropped_not_fatal(served):
    bridge, client, _ = served
    client.wait_channels("/reward")
    client.subscribe("/reward")
    time.sleep(0.3)
    bridge.on_sample("k", b"{not json")
    got = _collect(client, bridge, [tel(step=3)], lambda g: any(t == "/reward" for t, _, _ in g))
    assert next(m for t, _, m in got if t == "/reward")["reward"] == -1.5


def test_a_shadow_runs_advice_is_drawn_and_logged(served):
    """Advice of the followed run: an 'advice' entity (a line from the UAV, a sphere at
    the target) in its scenes, valid against Foxglove's schema, and /advice messages with
    the predicted slot; another run's advice is neither."""
    from uavris_common.ingest import Advice, encode_ingest

    bridge, client, _ = served
    client.wait_channels("/scene", "/advice")
    client.subscribe("/scene")
    client.subscribe("/advice")
    time.sleep(0.3)
    bridge.handle(tel(run_id="run-a", step=1))  # follow run-a
    bridge.on_advice("uavris/advice/tw", encode_ingest(Advice(
        twin="tw", t_s=1.0, target_position_m=[15.0, 25.0, 100.0], run_id="run-b")))
    bridge.on_advice("uavris/advice/tw", encode_ingest(Advice(
        twin="tw", t_s=2.0, target_position_m=[12.0, 22.0, 100.0], run_id="run-a",
        predicted={"satisfied_fraction": 0.5, "sum_rate_mbps": 3.0, "energy_j": 150.0,
                   "propulsion_power_w": 150.0})))
    got = _collect(client, bridge, [tel(run_id="run-a", step=2)],
                   lambda g: any(t == "/scene" and any(e["id"] == "advice"
                                                       for e in m["entities"])
                                 for t, _, m in g) and any(t == "/advice" for t, _, _ in g))
    scene = next(m for t, _, m in got if t == "/scene"
                 and any(e["id"] == "advice" for e in m["entities"]))
    assert list(_validator().iter_errors(scene)) == []
    adv = next(e for e in scene["entities"] if e["id"] == "advice")
    assert adv["lines"][0]["points"] == [{"x": 10.0, "y": 20.0, "z": 100.0},
                                         {"x": 12.0, "y": 22.0, "z": 100.0}]
    logged = [m for t, _, m in got if t == "/advice"]
    assert [m["run_id"] for m in logged] == ["run-a"] and logged[0]["satisfied_fraction"] == 0.5
