"""Scenario endpoints: built-ins read-only, user scenarios stored, validation messages."""

from __future__ import annotations

import pytest
from uavris_common.config import load_scenario, packaged_scenarios

from .conftest import client_for

pytestmark = pytest.mark.timeout(60)


def test_list_and_get_builtins(client):
    listed = {s["name"]: s for s in client.get("/scenarios").json()}
    assert set(packaged_scenarios()) <= set(listed)
    assert all(listed[n]["builtin"] for n in packaged_scenarios())
    body = client.get("/scenarios/small").json()
    assert body["builtin"] is True
    # The full validated config: what load_scenario gives, defaults filled in.
    assert body["config"] == load_scenario("small").model_dump(mode="json")
    assert body["hash"] == load_scenario("small").stable_hash()


def test_unknown_and_malformed_names(client):
    assert client.get("/scenarios/nope").status_code == 404
    for bad in ("a.b", "-x", "a" * 65):
        assert client.get(f"/scenarios/{bad}").status_code == 422


def test_create_from_config_and_from_base(client):
    r = client.post("/scenarios", json={"name": "tiny", "config": {
        "users": {"num_users": 2}, "uav": {"num_antennas": 2}, "episode": {"length_slots": 5}}})
    assert r.status_code == 201, r.text
    assert r.headers["location"] == "/scenarios/tiny"
    cfg = r.json()["config"]
    assert cfg["name"] == "tiny" and cfg["episode"]["length_slots"] == 5
    assert cfg["area"]["x_max_m"] == 500.0  # defaults filled in

    # Dotted and nested override keys, on a built-in base.
    r = client.post("/scenarios", json={"name": "small-oma", "base": "small", "overrides": {
        "access.multiple_access": "oma", "ris": {"mode": "none"}, "uav__altitude_m": 80}})
    assert r.status_code == 201, r.text
    cfg = r.json()["config"]
    assert (cfg["access"]["multiple_access"], cfg["ris"]["mode"], cfg["uav"]["altitude_m"]) == \
        ("oma", "none", 80.0)
    assert cfg["users"]["num_users"] == 2  # the rest is small's
    assert r.json()["builtin"] is False
    # A stored scenario can be the base of another.
    r = client.post("/scenarios", json={"name": "derived", "base": "small-oma",
                                        "overrides": {"episode.length_slots": 7}})
    assert r.status_code == 201 and r.json()["config"]["access"]["multiple_access"] == "oma"
    names = {s["name"]: s["builtin"] for s in client.get("/scenarios").json()}
    assert names["small-oma"] is False and names["derived"] is False


@pytest.mark.parametrize("body, loc, needle", [
    # Range errors name the field and the limit (pydantic's message of ScenarioConfig).
    ({"config": {"users": {"num_users": 99}}}, ["body", "config", "users", "num_users"],
     "less than or equal to 32"),
    ({"base": "small", "overrides": {"uav.speed_mps": 0}},
     ["body", "overrides", "uav", "speed_mps"], "greater than 0"),
    # Cross-field rule of ScenarioConfig (message states the allowed interval).
    ({"base": "small", "overrides": {"uav.altitude_m": 5}}, ["body", "overrides"],
     "(22.5, 300.0]"),
    # Strict types: neither bool nor a numeric string for an int.
    ({"config": {"users": {"num_users": True}}}, ["body", "config", "users", "num_users"],
     "valid integer"),
    ({"config": {"users": {"num_users": "4"}}}, ["body", "config", "users", "num_users"],
     "valid integer"),
    # Unknown keys in the config are errors, never ignored.
    ({"config": {"users": {"num_user": 4}}}, ["body", "config", "users", "num_user"],
     "Extra inputs"),
    ({"base": "small", "overrides": {"users": 3, "users.num_users": 2}}, ["body", "overrides"],
     "conflicts"),
])
def test_invalid_configs_are_422_with_field_and_range(client, body, loc, needle):
    r = client.post("/scenarios", json={"name": "bad", **body})
    assert r.status_code == 422, r.text
    errors = r.json()["detail"]
    assert any(e["loc"] == loc and needle in e["msg"] for e in errors), errors
    assert client.get("/scenarios/bad").status_code == 404  # nothing stored


@pytest.mark.parametrize("body", [
    {"name": "x", "config": {}, "base": "small"},  # both sources
    {"name": "x"},  # neither
    {"name": "x", "config": {}, "overrides": {"a": 1}},  # overrides without base
    {"name": "x", "config": {}, "colour": "red"},  # unknown request field
    {"name": "a/b", "config": {}},
    {"name": 5, "config": {}},
    {"name": "x", "config": []},
    {"name": "x", "config": None, "base": "small"},  # absent means absent, not null
    {"name": "x", "base": "small", "overrides": None},
])
def test_malformed_requests_are_422(client, body):
    assert client.post("/scenarios", json=body).status_code == 422


def test_unknown_base_is_404(client):
    r = client.post("/scenarios", json={"name": "x", "base": "nope"})
    assert r.status_code == 404 and "nope" in r.json()["detail"]
    assert client.put("/scenarios/x", json={"base": "nope"}).status_code == 404


def test_builtins_are_read_only(client):
    assert client.post("/scenarios", json={"name": "small", "config": {}}).status_code == 409
    assert client.put("/scenarios/small", json={"config": {}}).status_code == 409
    assert client.delete("/scenarios/small").status_code == 409
    assert client.get("/scenarios/small").json()["config"]["name"] == "small"


def test_put_delete_and_conflict(client):
    r = client.put("/scenarios/mine", json={"base": "small"})
    assert r.status_code == 201
    assert client.post("/scenarios", json={"name": "mine", "base": "small"}).status_code == 409
    r = client.put("/scenarios/mine", json={"base": "small",
                                            "overrides": {"episode.length_slots": 3}})
    assert r.status_code == 200 and r.json()["config"]["episode"]["length_slots"] == 3
    assert r.json()["created_at"] <= r.json()["updated_at"]
    assert client.delete("/scenarios/mine").status_code == 204
    assert client.delete("/scenarios/mine").status_code == 404
    assert client.get("/scenarios/mine").status_code == 404


def test_user_scenarios_survive_a_restart(settings):
    with client_for(settings) as c:
        assert c.post("/scenarios", json={"name": "kept", "base": "small"}).status_code == 201
    with client_for(settings) as c:
        assert c.get("/scenarios/kept").json()["config"]["name"] == "kept"
