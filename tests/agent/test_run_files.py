"""Run-folder files shared by the trainer and the agent node (uavris_agent.run_files)."""

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from uavris_agent.learner import METRIC_COLUMNS
from uavris_agent.run_files import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    CheckpointError,
    TrainError,
    append_metrics,
    load_checkpoint,
    read_metrics,
    save_checkpoint,
    write_metrics,
)


def _payload(agent):
    return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "algo": "ddqn",
            "seed": 0, "num_envs": 2, "options": {}, "overrides": {}, "scenario": {},
            "agent": agent, "sim": None, "episodes_done": 0}


def test_checkpoint_round_trip_with_empty_and_scalar_arrays(tmp_path):
    path = tmp_path / "checkpoint.pt"
    agent = {"w": np.arange(6, dtype=np.float32).reshape(2, 3),
             "empty": np.zeros((0, 4), dtype=np.complex64),  # b"" would be refused
             "n": np.int64(7), "nested": [np.ones(2, dtype=bool), (np.float64(0.5),)]}
    save_checkpoint(path, _payload(agent))
    torch.load(path, weights_only=True)  # plain data
    got = load_checkpoint(tmp_path)["agent"]  # a run directory works too
    assert got["w"].dtype == np.float32 and np.array_equal(got["w"], agent["w"])
    assert got["empty"].shape == (0, 4) and got["empty"].dtype == np.complex64
    assert got["n"] == 7 and np.array_equal(got["nested"][0], [True, True])
    assert got["nested"][1] == (0.5,)
    assert not (tmp_path / "checkpoint.pt.tmp").exists()


def test_bad_checkpoints_raise_checkpoint_error(tmp_path):
    assert issubclass(CheckpointError, TrainError) and issubclass(TrainError, ValueError)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nothing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="damaged"):
        load_checkpoint(tmp_path / "junk.pt")
    payload = _payload({})
    del payload["sim"]
    save_checkpoint(tmp_path / "partial.pt", payload)
    with pytest.raises(CheckpointError, match="lacks sim"):
        load_checkpoint(tmp_path / "partial.pt")


def test_metrics_round_trip_exactly(tmp_path):
    row = {c: 0.1 * (i + 1) for i, c in enumerate(METRIC_COLUMNS)}
    row.update(episode=0, env_steps=40, loss=math.nan)
    path = tmp_path / "metrics.csv"
    write_metrics(path, [row])
    append_metrics(path, {**row, "episode": 1, "env_steps": 80})
    rows = read_metrics(path)
    assert list(rows[0]) == list(METRIC_COLUMNS)
    assert [r["episode"] for r in rows] == [0, 1] and rows[1]["env_steps"] == 80
    for c in METRIC_COLUMNS:
        if c not in ("episode", "env_steps", "loss"):
            assert rows[0][c] == row[c], c  # repr round trip: the same float
    assert math.isnan(rows[1]["loss"])


def test_agent_side_modules_do_not_import_the_simulator():
    code = ("import sys, uavris_agent.run_files, uavris_agent.node; "
            "print(sorted(m for m in sys.modules if m.startswith('uavris_sim')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip() == "[]"
