"""POST /runs checks the agent options against the algorithm's own config model."""

from __future__ import annotations

import pytest
from pydantic import Field

from uavris_agent.algorithms import ALGORITHMS, Algorithm
from uavris_agent.configs import DQNConfig

pytestmark = pytest.mark.timeout(60)


def _post(client, **body):
    return client.post("/runs", json={"scenario": "small", "episodes": 2, **body})


@pytest.mark.parametrize("algorithm, options, loc", [
    ("ddqn", {"hidden": 10_000_000}, ["body", "options", "hidden"]),
    ("ddqn", {"lr0": "abc"}, ["body", "options", "lr0"]),
    ("ddqn", {"replay_capacity": 10**9}, ["body", "options", "replay_capacity"]),
    ("dqn", {"batch_size": 10**6}, ["body", "options", "batch_size"]),
    ("ddqn", {"updates_per_step": 1000}, ["body", "options", "updates_per_step"]),
    ("ddqn", {"num_hidden_layers": 100}, ["body", "options", "num_hidden_layers"]),
    ("ddqn", {"bogus": 1}, ["body", "options", "bogus"]),
    ("qlearning", {"bins_per_dim": 10**6}, ["body", "options", "bins_per_dim"]),
    ("random", {"lr": 0.1}, ["body", "options", "lr"]),
])
def test_bad_options_are_422_naming_the_option_and_nothing_is_queued(client, algorithm,
                                                                     options, loc):
    r = _post(client, algorithm=algorithm, options=options)
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["loc"] == loc
    assert loc[-1] in err["msg"]
    assert client.get("/runs").json()["runs"] == []


def test_good_options_are_accepted(client):
    r = _post(client, options={"lr": 0.01, "hidden": 64, "learning_starts": 32})
    assert r.status_code == 201, r.text
    assert r.json()["options"] == {"lr": 0.01, "hidden": 64, "learning_starts": 32}


@pytest.fixture
def registry():
    """The shared registry, restored afterwards in its own order (monkeypatch would
    re-insert a replaced entry at the end, and other tests read the order)."""
    saved = dict(ALGORITHMS)
    try:
        yield ALGORITHMS
    finally:
        ALGORITHMS.clear()
        ALGORITHMS.update(saved)


def test_an_algorithm_added_to_the_registry_is_validated_by_the_gateway(client, registry):
    class TunedConfig(DQNConfig):
        warmup_episodes: int = Field(3, ge=0, le=50)

    registry["ddqn-tuned"] = Algorithm(
        "ddqn-tuned", "dqn", "test entry", TunedConfig, fixed={"lr_schedule": "decaying"})
    assert _post(client, algorithm="ddqn-tuned",
                 options={"warmup_episodes": 10}).status_code == 201
    r = _post(client, algorithm="ddqn-tuned", options={"warmup_episodes": 51})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == \
        ["body", "options", "warmup_episodes"]
    del registry["ddqn-tuned"]
    r = _post(client, algorithm="ddqn-tuned")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "algorithm"]


def test_a_shadow_run_is_one_env_and_a_valid_twin_id(client):
    ok = _post(client, shadow_twin="field1", num_envs=1)
    assert ok.status_code == 201 and ok.json()["knobs"]["shadow_twin"] == "field1"
    many = _post(client, shadow_twin="field1", num_envs=4)
    assert many.status_code == 422 and "num_envs must be 1" in many.text
    bad = _post(client, shadow_twin="a/b", num_envs=1)
    assert bad.status_code == 422
    assert any(d["loc"][-1] == "shadow_twin" for d in bad.json()["detail"])
