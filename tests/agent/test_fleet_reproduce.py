"""``uavris reproduce --gateway``: the training on a fleet (router, gateway, one worker
with its own data dir shipping to the gateway, all real processes on 127.0.0.1), the
evaluation here; the CSV and JSON equal the in-process reproduction's."""

from __future__ import annotations

import json
import os
import socket
import sys
import time

import httpx
import pytest
from uavris_common.launcher import Child, wait_port

from uavris_agent.reproduce import reproduce

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def gateway(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet-repro")
    router = f"tcp/127.0.0.1:{free_port()}"
    api_port = free_port()
    # the worker's agents train on one torch thread, as the in-process reproduction does
    # (ppo-batched would take every core, and float sums differ between thread counts)
    env = {**os.environ, "UAVRIS_ZENOH_MODE": "client", "UAVRIS_ZENOH_CONNECT": router,
           "UAVRIS_ZENOH_LISTEN": "", "PYTHONUNBUFFERED": "1", "UAVRIS_AGENT_THREADS": "1"}
    cli = [sys.executable, "-m", "uavris_common.cli"]
    children = []
    try:
        children.append(Child("router", [*cli, "router", "--listen", router], env,
                              root / "router.log"))
        wait_port("127.0.0.1", int(router.rsplit(":", 1)[1]), children[0], 15)
        children.append(Child("api", [*cli, "api"], {
            **env, "UAVRIS_DATA_DIR": str(root / "gw"), "UAVRIS_API_PORT": str(api_port)},
            root / "api.log"))
        children.append(Child("worker", [*cli, "worker", "--host", "w1"],
                              {**env, "UAVRIS_DATA_DIR": str(root / "w1")},
                              root / "worker.log"))
        url = f"http://127.0.0.1:{api_port}"
        deadline = time.monotonic() + 90
        while True:
            try:
                if len(httpx.get(f"{url}/nodes", timeout=2).json()["nodes"]) == 2:
                    break
            except (httpx.HTTPError, KeyError):
                pass
            assert time.monotonic() < deadline, children[1].tail(30)
            time.sleep(0.3)
        yield url
    finally:
        for c in reversed(children):
            c.kill()
            c.wait(5)


@pytest.mark.parametrize("figure", ["convergence", "ablation"])
def test_fleet_reproduction_equals_in_process(gateway, figure, tmp_path):
    args = dict(workers=1, progress=False, grid_limit=2, train_episodes=2)
    local = reproduce(figure, "quick", 1, tmp_path / "local", **args)
    fleet = reproduce(figure, "quick", 1, tmp_path / "fleet", gateway=gateway, **args)
    assert (tmp_path / "fleet" / f"{figure}.csv").read_text() == \
        (tmp_path / "local" / f"{figure}.csv").read_text()
    assert fleet["aggregates"] == local["aggregates"]
    assert json.loads((tmp_path / "fleet" / f"{figure}.json").read_text()) == \
        json.loads((tmp_path / "local" / f"{figure}.json").read_text())
    # the runs really went through the gateway
    runs = httpx.get(f"{gateway}/runs", timeout=5).json()["runs"]
    assert sum(r["status"] == "completed" for r in runs) >= 1


def test_a_later_sitting_reattaches_to_the_runs_it_submitted(gateway, tmp_path):
    """The runs a reproduction submitted are in OUT/fleet-runs.json: a sitting that lost
    its points and trainings (but kept that ledger) fetches the same runs again instead
    of training anew, and writes the same figure."""
    import shutil

    args = dict(workers=1, progress=False, grid_limit=3, train_episodes=2, gateway=gateway)
    out = tmp_path / "fleet"
    reproduce("ablation", "quick", 1, out, **args)
    ledger = json.loads((out / "fleet-runs.json").read_text())
    assert len(ledger) == 2  # D-DQN and PPO-batched; the best constant trains nothing
    before = len(httpx.get(f"{gateway}/runs", timeout=5).json()["runs"])
    first = (out / "ablation.csv").read_text()
    shutil.rmtree(out / "points")
    shutil.rmtree(out / "trained")
    reproduce("ablation", "quick", 1, out, **args)
    assert len(httpx.get(f"{gateway}/runs", timeout=5).json()["runs"]) == before
    assert json.loads((out / "fleet-runs.json").read_text()) == ledger
    assert (out / "ablation.csv").read_text() == first


def test_sweep_cli_submits_follows_and_writes_the_csv(gateway, tmp_path, capsys):
    from uavris_common.sweep_cli import main

    spec = tmp_path / "sweep.yaml"
    spec.write_text("scenario: small\nalgorithms: [random, static]\nseeds: [0]\n"
                    "episodes: 1\nnum_envs: 2\ngrid: {access.multiple_access: [oma]}\n")
    out = tmp_path / "results.csv"
    assert main([str(spec), "--gateway", gateway, "--out", str(out), "--no-progress"]) == 0
    lines = out.read_text().splitlines()
    assert lines[0].startswith("cell,access.multiple_access,algorithm,seed,run_id,status")
    assert len(lines) == 3 and all(",completed," in line for line in lines[1:])
    assert "completed" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario: small\nalgorithms: [random]\nseeds: [0]\nepisodes: 1\n"
                   "grid: {access.multiple_access: [fdma]}\n")
    assert main([str(bad), "--gateway", gateway, "--no-progress"]) == 2
    assert "grid.access.multiple_access.0" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.yaml"), "--gateway", gateway]) == 2
    assert main([str(spec), "--gateway", "http://127.0.0.1:1", "--no-progress"]) == 3
