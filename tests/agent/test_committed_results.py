"""The committed headline checkpoints reproduce the committed evaluation (issue #13):
``uavris eval --checkpoint docs/results/checkpoints/SCENARIO/ddqn-tuned-seed0 --episodes 4
--seed 12345`` gives the numbers in docs/results/learning/SCENARIO/eval/."""

import json
from pathlib import Path

import pytest
import torch
from uavris_agent.train import evaluate
from uavris_sim import kernels

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[2] / "docs" / "results"


@pytest.mark.parametrize("scenario", ["paper-default", "ris-compact"])
def test_committed_checkpoint_reproduces_its_evaluation(scenario, tmp_path):
    committed = json.loads((ROOT / "learning" / scenario / "eval" / "ddqn-tuned-seed0"
                            / "eval.json").read_text())
    ckpt = ROOT / "checkpoints" / scenario / "ddqn-tuned-seed0"
    # the committed numbers were made by the numpy reference: it gives them again exactly
    with kernels.use("numpy"):
        got = evaluate(ckpt, committed["episodes"], committed["seed"], out_dir=tmp_path).config
    for key in ("mean_return", "mean_energy_j", "satisfied_fraction"):
        # same seed, same weights: the same episodes (float summation order aside)
        assert got[key] == pytest.approx(committed[key], rel=1e-9), key
    assert json.loads((tmp_path / "eval.json").read_text())["mean_return"] == got["mean_return"]
    # the default backend (numba where it imports) differs in the last bits of the channels;
    # a greedy policy may then take another action somewhere: within the interval
    fast = evaluate(ckpt, committed["episodes"], committed["seed"]).config
    for key in ("mean_return", "mean_energy_j", "satisfied_fraction"):
        assert abs(fast[key] - committed[key]) <= committed[key + "_ci95"], key
