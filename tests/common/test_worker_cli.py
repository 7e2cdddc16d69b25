"""``uavris worker`` and ``uavris router --connect``: arguments, labels, environment."""

from __future__ import annotations

import pytest

from uavris_common import worker
from uavris_common.bus import router_config
from uavris_common.launcher import router_main
from uavris_common.settings import Settings


@pytest.mark.parametrize("argv, needle", [
    (["--pairs", "0"], "--pairs must be >= 1"),
    (["--connect", "7447"], "--connect entries must look like"),
    (["--host", "bad/host"], "--host must match"),
])
def test_bad_worker_arguments_exit_2(argv, needle, capsys):
    assert worker.main(argv) == 2
    assert needle in capsys.readouterr().err


def test_default_host_is_a_valid_label(monkeypatch):
    monkeypatch.setattr(worker.socket, "gethostname", lambda: "node.example.org")
    assert worker.default_host() == "node-example-org"
    monkeypatch.setattr(worker.socket, "gethostname", lambda: "...")
    assert worker.default_host() == "host"


def test_pair_environment_names_and_labels_the_nodes():
    env = worker.pair_env({"UAVRIS_ZENOH_CONNECT": "tcp/10.0.0.1:7447"}, "sim", "h2", 1,
                          ship=True)
    assert env["UAVRIS_NODE_ID"] == "sim-h2-1" and env["UAVRIS_PAIR"] == "h2-1"
    assert env["UAVRIS_HOST"] == "h2" and env["UAVRIS_SHIP"] == "1"
    assert env["UAVRIS_ZENOH_MODE"] == "peer"  # a direct link to its agent on this host
    assert env["UAVRIS_ZENOH_LISTEN"].startswith("tcp/127.0.0.1:")
    s = Settings(**{k.removeprefix("UAVRIS_").lower(): v for k, v in env.items()
                    if k.startswith("UAVRIS_")})
    assert (s.host, s.pair, s.ship, s.node_id) == ("h2", "h2-1", True, "sim-h2-1")


def test_health_needs_every_node_fresh(tmp_path):
    import os
    import time

    assert not worker.healthy(tmp_path)  # nothing yet
    (tmp_path / "sim.health").write_text("1")
    (tmp_path / "agent.health").write_text("1")
    assert worker.healthy(tmp_path)
    old = time.time() - 60
    os.utime(tmp_path / "agent.health", (old, old))
    assert not worker.healthy(tmp_path)
    assert worker.health_main([str(tmp_path)]) == 1


def test_router_connects_to_the_mesh():
    cfg = router_config("tcp/127.0.0.1:7447", ["tcp/10.0.0.1:7447"])
    assert '"tcp/10.0.0.1:7447"' in cfg.get_json("connect/endpoints")
    with pytest.raises(SystemExit) as exc:
        router_main(["--connect", "nope"])
    assert exc.value.code == 2


def test_bad_labels_are_refused():
    with pytest.raises(ValueError, match="host"):
        Settings(host="a/b")
