"""Key expressions, id validation, settings from the environment, data paths."""

import json
import os
from pathlib import Path

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from uavris_common import topics
from uavris_common.settings import (
    Settings,
    episode_path,
    episodes_dir,
    list_episodes,
    run_dir,
    zenoh_config,
)

BAD_IDS = ["", "../etc", "..", "a/b", "a b", "a\n", "\na", "-a", "_a", "a.b", "a*", "**",
           "é", "a" * 65, "a\x00", "a\\b", "$x", "a?b", "a#b", "ａ"]


@pytest.mark.parametrize("bad", BAD_IDS)
def test_bad_ids_rejected_everywhere(bad):
    for fn in (topics.state, topics.action, topics.telemetry, topics.status):
        with pytest.raises(ValueError, match="run_id"):
            fn(bad)
    with pytest.raises(ValueError):
        topics.node_token("sim", bad)
    with pytest.raises(ValueError):
        topics.control_node(bad, "n1")
    with pytest.raises(ValueError, match="run_id"):
        episode_path("/data", bad, 0)
    with pytest.raises(ValueError):
        run_dir("/data", bad)


@pytest.mark.parametrize("bad", [None, 1, b"run", ["r"]])
def test_non_string_ids_rejected(bad):
    with pytest.raises(ValueError):
        topics.validate_id(bad)


def test_key_layout():
    assert topics.state("r1") == "uavris/runs/r1/state"
    assert topics.action("r1") == "uavris/runs/r1/action"
    assert topics.telemetry("r1") == "uavris/runs/r1/telemetry"
    assert topics.status("r1") == "uavris/runs/r1/status"
    assert topics.control_node("sim", "node-1") == "uavris/control/sim/node-1"
    assert topics.node_token("agent", "a_2") == "uavris/nodes/agent/a_2"
    assert topics.RUNS_ALL_STATUS == "uavris/runs/*/status"
    assert topics.RUNS_ALL_TELEMETRY == "uavris/runs/*/telemetry"
    assert topics.CONTROL_ALL == "uavris/control/**"
    assert topics.NODES_ALL == "uavris/nodes/**"


def test_wildcards_match_the_keys_they_are_for():
    # zenoh's own key-expression algebra is the reference here.
    k = zenoh.KeyExpr
    assert k(topics.RUNS_ALL_STATUS).intersects(k(topics.status("run7")))
    assert not k(topics.RUNS_ALL_STATUS).intersects(k(topics.telemetry("run7")))
    assert k(topics.RUNS_ALL_TELEMETRY).intersects(k(topics.telemetry("run7")))
    assert k(topics.CONTROL_ALL).intersects(k(topics.control_node("sim", "s1")))
    assert k(topics.control_kind("sim")).intersects(k(topics.control_node("sim", "s1")))
    assert not k(topics.control_kind("agent")).intersects(k(topics.control_node("sim", "s1")))
    assert k(topics.NODES_ALL).intersects(k(topics.node_token("sim", "s1")))
    assert k(topics.nodes_of_kind("sim")).intersects(k(topics.node_token("sim", "s1")))


@given(kind=st.from_regex(topics.ID_PATTERN, fullmatch=True),
       node=st.from_regex(topics.ID_PATTERN, fullmatch=True))
def test_parse_node_token_inverts_node_token(kind, node):
    key = topics.node_token(kind, node)
    zenoh.KeyExpr(key)  # every generated id yields a valid zenoh key
    assert topics.parse_node_token(key) == (kind, node)


@pytest.mark.parametrize("key", ["uavris/nodes/sim", "uavris/nodes/sim/a/b", "other/nodes/s/a",
                                 "uavris/runs/sim/a", "uavris/nodes/../a", "", 5])
def test_parse_node_token_rejects(key):
    with pytest.raises(ValueError):
        topics.parse_node_token(key)


def test_parse_run_key():
    assert topics.parse_run_key(topics.status("r-1")) == ("r-1", "status")
    with pytest.raises(ValueError):
        topics.parse_run_key("uavris/runs/r1/bogus")


def test_settings_defaults(monkeypatch):
    for name in list(os.environ):
        if name.startswith("UAVRIS_"):
            monkeypatch.delenv(name)
    s = Settings()
    assert s.data_dir == Path("./data")
    assert s.zenoh_mode == "peer"
    assert s.zenoh_connect == ["tcp/127.0.0.1:7447"]
    assert s.zenoh_listen == []
    assert (s.api_host, s.api_port, s.api_token, s.node_id, s.log_level) == (
        "127.0.0.1", 8000, None, None, "INFO")


def test_settings_from_env(monkeypatch, tmp_path):
    monkeypatch.setenv("UAVRIS_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("UAVRIS_ZENOH_MODE", "client")
    monkeypatch.setenv("UAVRIS_ZENOH_CONNECT", "tcp/router:7447, tcp/10.0.0.2:7447")
    monkeypatch.setenv("UAVRIS_ZENOH_LISTEN", "")
    monkeypatch.setenv("UAVRIS_API_PORT", "9001")
    monkeypatch.setenv("UAVRIS_API_TOKEN", "s3cret")
    monkeypatch.setenv("UAVRIS_NODE_ID", "sim-1")
    monkeypatch.setenv("UAVRIS_LOG_LEVEL", "debug")
    s = Settings()
    assert s.data_dir == tmp_path
    assert s.zenoh_connect == ["tcp/router:7447", "tcp/10.0.0.2:7447"]
    assert s.zenoh_listen == []
    assert s.api_port == 9001
    assert s.api_token.get_secret_value() == "s3cret"
    assert "s3cret" not in repr(s)
    assert s.node_id == "sim-1"
    assert s.log_level == "DEBUG"


def test_settings_json_list_env(monkeypatch):
    monkeypatch.setenv("UAVRIS_ZENOH_LISTEN", '["tcp/0.0.0.0:7447"]')
    assert Settings().zenoh_listen == ["tcp/0.0.0.0:7447"]


@pytest.mark.parametrize("env,value", [("UAVRIS_ZENOH_MODE", "hub"),
                                       ("UAVRIS_ZENOH_CONNECT", "localhost:7447"),
                                       ("UAVRIS_API_PORT", "0"),
                                       ("UAVRIS_NODE_ID", "../x"),
                                       ("UAVRIS_LOG_LEVEL", "loud")])
def test_settings_reject_bad_env(monkeypatch, env, value):
    monkeypatch.setenv(env, value)
    with pytest.raises(ValueError):
        Settings()


def test_zenoh_config_has_scouting_off_and_endpoints():
    s = Settings(zenoh_mode="client", zenoh_connect="tcp/127.0.0.1:1,tcp/127.0.0.1:2",
                 zenoh_listen=[])
    cfg = zenoh_config(s)
    # get_json returns the value as JSON text
    assert json.loads(cfg.get_json("mode")) == "client"
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert json.loads(cfg.get_json("listen/endpoints")) == []


def test_zenoh_shared_memory_on_by_default_and_can_be_turned_off(monkeypatch):
    assert json.loads(zenoh_config(Settings()).get_json("transport/shared_memory/enabled")) \
        is True
    monkeypatch.setenv("UAVRIS_ZENOH_SHM", "0")
    cfg = zenoh_config(Settings())
    assert json.loads(cfg.get_json("transport/shared_memory/enabled")) is False
    monkeypatch.setenv("UAVRIS_ZENOH_SHM", "sometimes")
    with pytest.raises(ValueError, match="zenoh_shm"):
        Settings()


def test_paths(tmp_path):
    assert episode_path(tmp_path, "r1", 7) == tmp_path / "runs" / "r1" / "episodes" / "000007.mcap"
    assert episode_path("d", "r1", 999_999).name == "999999.mcap"
    for bad in (-1, 1_000_000, True, 1.0, "3"):
        with pytest.raises(ValueError, match="episode"):
            episode_path(tmp_path, "r1", bad)


def test_list_episodes_skips_part_and_foreign_files(tmp_path):
    folder = episodes_dir(tmp_path, "r1")
    assert list_episodes(tmp_path, "r1") == []
    folder.mkdir(parents=True)
    for name in ("000002.mcap", "000000.mcap", "000003.mcap.part", "notes.mcap", "12.mcap"):
        (folder / name).write_bytes(b"")
    assert list_episodes(tmp_path, "r1") == [0, 2]
