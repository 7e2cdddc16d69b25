"""Argument handling of ``uavris run`` / ``uavris up`` (no processes)."""

import argparse
import json

import pytest

from uavris_common.cli_support import endpoint_port as _endpoint_port
from uavris_common.launcher import (
    UsageError,
    _saved_request,
    add_run_args,
    build_request,
    node_env,
    port_free,
    run_main,
)
from uavris_common.up import main as up_main
from uavris_common.settings import run_dir


def parse(*argv):
    parser = argparse.ArgumentParser()
    add_run_args(parser, defaults=False)
    return parser.parse_args(list(argv))


def test_request_from_arguments_applies_overrides_and_options():
    args = parse("--scenario", "small", "--algo", "ddqn", "--episodes", "3", "--seed", "5",
                 "--num-envs", "2", "--set", "episode.length_slots=7", "--set",
                 "ris.mode=none", "--opt", "lr=0.01", "--opt", "learning_starts=10",
                 "--no-log")
    req = build_request(args, "r1", resume=False)
    assert (req.run_id, req.algorithm, req.episodes, req.seed, req.num_envs) == \
        ("r1", "ddqn", 3, 5, 2)
    assert req.scenario["episode"]["length_slots"] == 7
    assert req.scenario["ris"]["mode"] == "none"
    assert req.options == {"lr": 0.01, "learning_starts": 10}
    assert req.overrides == {"episode.length_slots": 7, "ris.mode": "none"}
    assert req.log_episodes is False


def test_greedy_gets_the_aligned_ris_unless_told_otherwise():
    req = build_request(parse("--scenario", "small", "--algo", "greedy", "--episodes", "1"),
                        None, False)
    assert req.scenario["ris"]["mode"] == "aligned" and req.overrides == {}
    req = build_request(parse("--scenario", "small", "--algo", "greedy", "--episodes", "1",
                              "--set", "ris.mode=none"), None, False)
    assert req.scenario["ris"]["mode"] == "none"


@pytest.mark.parametrize("argv,match", [
    (("--algo", "ddqn", "--episodes", "1"), "required"),
    (("--scenario", "nope", "--algo", "ddqn", "--episodes", "1"), "scenario"),
    (("--scenario", "small", "--algo", "ddqn", "--episodes", "1", "--set", "x"),
     "key=value"),
    (("--scenario", "small", "--algo", "ddqn", "--episodes", "1", "--set",
      "uav.altitude_m=-5"), "scenario"),
])
def test_bad_arguments_exit_with_a_message(argv, match):
    with pytest.raises(SystemExit, match=match):
        build_request(parse(*argv), None, False)


def test_resume_reads_the_saved_request(tmp_path):
    req = build_request(parse("--scenario", "small", "--algo", "ddqn", "--episodes", "4"),
                        "r9", False)
    folder = run_dir(tmp_path, "r9")
    folder.mkdir(parents=True)
    (folder / "sim.json").write_text(json.dumps({"request": req.model_dump(mode="json")}))
    again = _saved_request(tmp_path, "r9", 6)
    assert again.resume and again.episodes == 6 and again.scenario == req.scenario
    with pytest.raises(SystemExit, match="not readable"):
        _saved_request(tmp_path, "other", None)


def test_endpoints():
    assert _endpoint_port("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    with pytest.raises(SystemExit):
        _endpoint_port("udp/127.0.0.1:7447")
    assert isinstance(port_free("127.0.0.1", 0), bool)


@pytest.mark.parametrize("env, needle", [
    ({"UAVRIS_MAX_RUNS": "0"}, "max_runs"),
    ({"UAVRIS_ZENOH_MODE": "hub"}, "zenoh_mode"),
])
def test_up_refuses_bad_settings_with_exit_2(monkeypatch, capsys, env, needle):
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    with pytest.raises(SystemExit) as exc:  # before any process is started
        up_main(["--no-run"])
    assert exc.value.code == 2 and needle in capsys.readouterr().err


def test_up_names_its_nodes_and_keeps_the_rest_of_the_environment():
    env = {"OTHER": "x"}
    sim, agent = node_env(env, "sim"), node_env(env, "agent")
    assert (sim["UAVRIS_NODE_ID"], agent["UAVRIS_NODE_ID"]) == ("sim-local", "agent-local")
    assert sim["OTHER"] == agent["OTHER"] == "x"
    assert env == {"OTHER": "x"}  # not changed in place


def test_up_starts_the_nodes_as_peers_on_their_own_loopback_port():
    env = {"UAVRIS_ZENOH_MODE": "client", "UAVRIS_ZENOH_LISTEN": "",
           "UAVRIS_ZENOH_CONNECT": "tcp/127.0.0.1:7447"}
    for kind in ("sim", "agent"):
        node = node_env(env, kind)
        assert node["UAVRIS_ZENOH_MODE"] == "peer"
        assert node["UAVRIS_ZENOH_LISTEN"] == "tcp/127.0.0.1:0"
        assert node["UAVRIS_ZENOH_CONNECT"] == "tcp/127.0.0.1:7447"  # still to the router


@pytest.mark.parametrize("opt, name", [("hidden=10000000", "hidden"), ("lr0=abc", "lr0"),
                                       ("bogus=1", "bogus")])
def test_agent_options_are_checked_before_anything_starts(opt, name, capsys):
    args = parse("--scenario", "small", "--algo", "ddqn", "--episodes", "1", "--opt", opt)
    with pytest.raises(UsageError, match=name) as err:
        build_request(args, None, False)
    assert err.value.code == 2
    # `uavris run` says so and exits 2 without looking for a router or nodes
    assert run_main(["--scenario", "small", "--algo", "ddqn", "--episodes", "1",
                     "--opt", opt, "--wait-nodes", "0"]) == 2
    assert name in capsys.readouterr().err
    with pytest.raises(UsageError, match="unknown algorithm 'alphazero'"):
        build_request(parse("--scenario", "small", "--algo", "alphazero", "--episodes", "1"),
                      None, False)


def test_shadow_needs_one_env():
    import argparse

    from uavris_common.launcher import UsageError, add_run_args, build_request

    parser = argparse.ArgumentParser()
    add_run_args(parser, defaults=True)
    args = parser.parse_args(["--shadow", "field1"])
    with pytest.raises(UsageError, match="--num-envs 1"):
        build_request(args, None, False)
    args = parser.parse_args(["--shadow", "field1", "--num-envs", "1"])
    assert build_request(args, None, False).shadow_twin == "field1"
