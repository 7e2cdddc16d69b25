"""The practitioner's agent (``ddqn-tuned``) learns on `small`: a statistical check that can
fail (issue #13), next to test_train's check of the paper's D-DQN."""

import numpy as np
import pytest
import torch
from uavris_agent.train import evaluate, train

torch.set_num_threads(1)

TRAIN_SEED, EVAL_SEED = 0, 1000  # the evaluation worlds are held out
ROUNDS = 40  # rounds of 16 environment episodes (20 slots each): 12,800 transitions
EVAL_ROUNDS = 4


def _round_returns(result) -> np.ndarray:
    return np.array([m["reward"] for m in result.metrics])


@pytest.mark.slow
def test_tuned_agent_beats_static_and_random_on_small(tmp_path):
    """ddqn-tuned as shipped (TUNED_OPTIONS, the absolute power split and the move toward a
    chosen user), with the exploration schedule shortened to the budget (eps 1 -> 0.05 over
    20 of the 40 rounds), evaluated greedily on held-out worlds against the hovering UAV
    with the initial 80/20 split (`static`) and the uniform random policy. The three see
    the same user walks and fading per (seed, round): the draws do not depend on the
    actions (counter-based streams), so the comparison is paired by round.

    Measured when written (training seeds 0 and 1, eval seed 1000, 4 rounds of 16):
    tuned -27.6 / -28.6, static -38.05, random -52.6; paired margins over static per round
    13.5 / 4.1 / 6.2 / 18.0 (seed 0). Asked for: a mean margin over static above 3 and
    above twice its standard error (about a 95 % one-sided test with 4 pairs is looser;
    the margin measured is ~3 standard errors), and over random above 10.
    """
    tuned = train("small", "ddqn-tuned", ROUNDS, TRAIN_SEED, tmp_path / "tuned",
                  options={"epsilon_decay_episodes": ROUNDS // 2}, progress=False)
    assert tuned.config["scenario"]["access"]["power_action"] == "split"
    assert tuned.config["scenario"]["uav"]["move_action"] == "toward_user"
    learned = _round_returns(evaluate(tmp_path / "tuned", EVAL_ROUNDS, EVAL_SEED))
    static = _round_returns(train("small", "static", EVAL_ROUNDS, EVAL_SEED,
                                  tmp_path / "static", progress=False))
    random = _round_returns(train("small", "random", EVAL_ROUNDS, EVAL_SEED,
                                  tmp_path / "random", progress=False))
    over_static = learned - static
    se = over_static.std(ddof=1) / np.sqrt(len(over_static))
    assert over_static.mean() > 3.0, (learned, static)
    assert over_static.mean() > 2.0 * se, (learned, static)
    assert (learned - random).mean() > 10.0, (learned, random)
