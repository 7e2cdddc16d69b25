"""eq. (28) learning-rate decay and eq. (27) epsilon-greedy (seed paper, Section III)."""

import numpy as np
import pytest

from uavris_agent.schedules import EpsilonGreedy, decaying_learning_rate, validate_nvec


def test_decaying_learning_rate_known_values():
    # Table II: alpha0 = 0.1, eta = 0.001; eq. (28) alpha = alpha0 / (1 + eta n_e)
    assert decaying_learning_rate(0.1, 0.001, 0) == pytest.approx(0.1, rel=1e-12)
    assert decaying_learning_rate(0.1, 0.001, 1) == pytest.approx(0.1 / 1.001, rel=1e-12)
    assert decaying_learning_rate(0.1, 0.001, 1) == pytest.approx(0.0999000999, rel=1e-9)
    assert decaying_learning_rate(0.1, 0.001, 1000) == pytest.approx(0.05, rel=1e-12)


def test_decaying_learning_rate_floor():
    # "decays from 0.1 to 0.001": 0.1/(1+0.001 n) = 0.001 at n = 99000
    assert decaying_learning_rate(0.1, 0.001, 99000, floor=0.001) == pytest.approx(0.001)
    assert decaying_learning_rate(0.1, 0.001, 10**6, floor=0.001) == 0.001
    assert decaying_learning_rate(0.1, 0.001, 10**6) == pytest.approx(0.1 / 1001.0)
    assert decaying_learning_rate(0.1, 0.0, 10**6) == 0.1  # eta = 0: fixed rate


@pytest.mark.parametrize(
    "args",
    [(0.0, 0.001, 0), (0.1, -1.0, 0), (0.1, 0.001, -1), (0.1, 0.001, 1.5), (float("nan"), 0, 0)],
)
def test_decaying_learning_rate_rejects_bad_input(args):
    with pytest.raises(ValueError):
        decaying_learning_rate(*args)
    with pytest.raises(ValueError, match="floor"):
        decaying_learning_rate(0.1, 0.001, 0, floor=-1.0)


def test_validate_nvec():
    assert validate_nvec([5, 3, 1]).tolist() == [5, 3, 1]
    for bad in ([], [0, 3], [[3, 3]], [2.5]):
        with pytest.raises(ValueError, match="nvec"):
            validate_nvec(bad)


def test_eq27_probabilities_per_branch_empirical():
    # eq. (27): greedy w.p. 1 - eps, each other action w.p. eps / (n_d - 1), per branch.
    # n = 200000 draws: the standard error of a frequency p is sqrt(p(1-p)/n) <= 0.0011,
    # tolerance 0.005 is > 4.5 standard errors for every cell.
    eps, n = 0.1, 200_000
    nvec = np.array([5, 3, 1])
    greedy = np.tile([3, 0, 0], (n, 1))
    out = EpsilonGreedy(eps).select(greedy, nvec, np.random.default_rng(7))
    expected = [
        [0.025, 0.025, 0.025, 0.9, 0.025],  # 0.1 / 4 for each non-greedy move
        [0.9, 0.05, 0.05],  # 0.1 / 2
        [1.0],  # a single action is always taken
    ]
    for d, exp in enumerate(expected):
        freq = np.bincount(out[:, d], minlength=nvec[d]) / n
        np.testing.assert_allclose(freq, exp, atol=0.005)
    # branches explore independently: P(both first two branches explore) = 0.1 * 0.1
    both = np.mean((out[:, 0] != 3) & (out[:, 1] != 0))
    assert both == pytest.approx(0.01, abs=0.002)
    np.testing.assert_allclose(EpsilonGreedy.probabilities(3, 5, eps), expected[0])


def test_eq27_joint_mode_empirical():
    # joint set of nvec (2, 3): 6 actions; greedy (1, 2) w.p. 0.9, the other 5 w.p. 0.02.
    # n = 200000, standard error <= 0.0007, tolerance 0.004.
    n = 200_000
    greedy = np.tile([1, 2], (n, 1))
    out = EpsilonGreedy(0.1, mode="joint").select(greedy, [2, 3], np.random.default_rng(3))
    freq = np.bincount(out[:, 0] * 3 + out[:, 1], minlength=6) / n
    np.testing.assert_allclose(freq, [0.02, 0.02, 0.02, 0.02, 0.02, 0.9], atol=0.004)


def test_epsilon_greedy_edge_cases_and_determinism():
    greedy = np.tile([1, 2], (1000, 1))
    no_explore = EpsilonGreedy(0.0).select(greedy, [2, 3], np.random.default_rng(0))
    assert np.array_equal(no_explore, greedy)
    all_other = EpsilonGreedy(1.0).select(greedy, [2, 3], np.random.default_rng(0))
    assert np.all(all_other != greedy)  # eps = 1: never the greedy action
    a = EpsilonGreedy(0.3).select(greedy, [2, 3], np.random.default_rng(5))
    b = EpsilonGreedy(0.3).select(greedy, [2, 3], np.random.default_rng(5))
    assert np.array_equal(a, b)
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="epsilon"):
            EpsilonGreedy(bad)
    with pytest.raises(ValueError, match="greedy"):
        EpsilonGreedy(0.1).select(np.array([[2, 0]]), [2, 3], np.random.default_rng(0))
