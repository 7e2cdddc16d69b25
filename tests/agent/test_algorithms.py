"""The algorithm registry: options are checked against each algorithm's config model,
sizes have upper bounds, and the module stays importable without torch."""

from __future__ import annotations

import subprocess
import sys

import pytest
from pydantic import Field

from uavris_agent import algorithms, configs
from uavris_agent.algorithms import (
    ALGORITHMS,
    Algorithm,
    OptionsInvalid,
    agent_config,
    check_options,
)
from uavris_agent.configs import DQNConfig

# Every size an option can set, with its bound: one above it must be refused.
SIZES = [
    ("ddqn", "hidden", configs.MAX_HIDDEN),
    ("ddqn", "num_hidden_layers", configs.MAX_HIDDEN_LAYERS),
    ("ddqn", "replay_capacity", configs.MAX_REPLAY_CAPACITY),
    ("ddqn", "batch_size", configs.MAX_BATCH_SIZE),
    ("ddqn", "updates_per_step", configs.MAX_UPDATES_PER_STEP),
    ("ddqn", "max_joint_actions", configs.MAX_JOINT_ACTIONS),
    ("dqn", "hidden", configs.MAX_HIDDEN),
    ("qlearning", "max_joint_actions", configs.MAX_JOINT_ACTIONS),
    ("qlearning", "bins_per_dim", configs.MAX_BINS_PER_DIM),
]


@pytest.mark.parametrize("algo, option, bound", SIZES)
def test_every_size_has_an_upper_bound(algo, option, bound):
    check_options(algo, {option: bound})
    agent_config(algo, {option: bound})
    for bad in (bound + 1, 10_000_000):
        for check in (check_options, agent_config):
            with pytest.raises(OptionsInvalid) as err:
                check(algo, {option: bad})
            assert err.value.errors[0]["loc"][0] == option, err.value.errors
            assert option in str(err.value)


def test_the_reported_examples_are_refused_naming_the_option():
    with pytest.raises(OptionsInvalid, match="hidden") as err:
        check_options("ddqn", {"hidden": 10_000_000})
    assert err.value.errors[0]["type"] == "less_than_equal"
    with pytest.raises(OptionsInvalid, match="lr0") as err:
        check_options("ddqn", {"lr0": "abc"})
    assert err.value.errors[0]["loc"] == ("lr0",)


@pytest.mark.parametrize("options, loc", [
    ({"hidden": "64"}, "hidden"),  # strict at the door: a string is not an int
    ({"hidden": True}, "hidden"),
    ({"lr0": "0.1"}, "lr0"),
    ({"lr0": float("inf")}, "lr0"),
    ({"lr": float("nan")}, "lr0"),
    ({"gamma": 1.5}, "gamma"),
    ({"bogus": 1}, "bogus"),
    ({"seed": 3}, "seed"),
    ({"lr": 0.1, "lr0": 0.1}, "lr"),
    ({"lr_schedule": "fixed"}, "lr_schedule"),
])
def test_bad_options_name_the_option(options, loc):
    with pytest.raises(OptionsInvalid) as err:
        check_options("ddqn", options)
    assert err.value.errors[0]["loc"][0] == loc, err.value.errors


def test_the_baselines_take_no_options_and_unknown_algorithms_are_named():
    for algo in ("random", "static", "greedy", "weakest"):
        check_options(algo, {})
        with pytest.raises(OptionsInvalid, match="no options"):
            check_options(algo, {"lr": 0.1})
    with pytest.raises(ValueError, match="unknown algorithm 'alphazero'.*ddqn"):
        check_options("alphazero", {})


def test_good_options_pass_and_build_the_config_the_agent_uses():
    opts = {"lr": 0.01, "hidden": 64, "optimizer": "adam", "learning_starts": 32}
    check_options("ddqn", opts)
    cfg = agent_config("ddqn", opts, seed=5)
    assert (cfg.lr0, cfg.hidden, cfg.optimizer, cfg.seed) == (0.01, 64, "adam", 5)
    assert cfg.lr_schedule == "decaying"
    assert agent_config("dqn", {"lr": 0.005}).lr_schedule == "fixed"
    # a rate under the default floor takes the floor down with it
    assert agent_config("ddqn", {"lr": 1e-4}).lr_floor == 1e-4
    check_options("ddqn", {"lr": 1e-4})


def test_ddqn_tuned_presets_are_checked_and_can_be_overridden():
    cfg = agent_config("ddqn-tuned", {})
    assert (cfg.optimizer, cfg.double_q, cfg.n_step, cfg.hidden) == ("adam", True, 3, 128)
    assert agent_config("ddqn-tuned", {"hidden": 64, "lr": 1e-5}).lr_floor == 1e-5
    check_options("ddqn-tuned", {"n_step": 5})
    with pytest.raises(OptionsInvalid, match="n_step"):
        check_options("ddqn-tuned", {"n_step": 1000})
    with pytest.raises(OptionsInvalid, match="lr_schedule"):
        check_options("ddqn-tuned", {"lr_schedule": "fixed"})


def test_a_new_algorithm_and_field_are_validated_from_the_registry(monkeypatch):
    class TunedConfig(DQNConfig):
        warmup_episodes: int = Field(3, ge=0, le=50)

    tuned = Algorithm("ddqn-tuned", "dqn", "test entry", TunedConfig,
                      fixed={"lr_schedule": "decaying"}, defaults={"optimizer": "adam"})
    monkeypatch.setitem(ALGORITHMS, "ddqn-tuned", tuned)
    check_options("ddqn-tuned", {"warmup_episodes": 50})
    assert agent_config("ddqn-tuned", {}).optimizer == "adam"
    with pytest.raises(OptionsInvalid, match="warmup_episodes"):
        check_options("ddqn-tuned", {"warmup_episodes": 51})
    with pytest.raises(OptionsInvalid, match="hidden"):
        check_options("ddqn-tuned", {"hidden": 10**7})


def test_importing_the_registry_and_the_gateway_does_not_import_torch():
    code = ("import sys, uavris_agent.algorithms, uavris_api.main, uavris_api.schemas, "
            "uavris_common.launcher; from uavris_common.launcher import check_agent_options; "
            "check_agent_options('ddqn', {'hidden': 64}); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
    from uavris_common.algorithms import ALGORITHMS as SHARED

    assert algorithms.algorithm_names() == SHARED  # the shared list, in its order
