"""Tabular Q-learning, eq. (22), on a discretised state."""

import io

import numpy as np
import pytest
import torch

from uavris_agent.qlearning import QLearningAgent, QLearningConfig, StateDiscretiser

GAMMA = 0.7  # Table II


def test_discretiser_bins():
    d = StateDiscretiser(2, [4, 2])
    idx = d(np.array([[0.0, 0.0], [0.24, 0.49], [0.25, 0.5], [0.999, 0.99], [1.0, 1.0]]))
    assert idx.tolist() == [[0, 0], [0, 0], [1, 1], [3, 1], [3, 1]]
    assert d(np.array([[-0.01, 1.01]])).tolist() == [[0, 1]]  # clipped to [0, 1]
    assert StateDiscretiser(3, 10)(np.array([[0.05, 0.55, 0.95]])).tolist() == [[0, 5, 9]]
    with pytest.raises(ValueError, match="bins_per_dim"):
        StateDiscretiser(2, [4])
    with pytest.raises(ValueError, match="obs"):
        d(np.zeros((1, 3)))


# Two-state chain, deterministic, never terminal, gamma = 0.7.
#   s0 (obs 0.25): a0 -> s0, r = 0;   a1 -> s1, r = 1
#   s1 (obs 0.75): a0 -> s0, r = 2;   a1 -> s1, r = 0
# Bellman optimality (eq. (23)), with V(s) = max_a Q*(s, a):
#   Q*(s0,a0) = 0 + 0.7 V0,  Q*(s0,a1) = 1 + 0.7 V1,
#   Q*(s1,a0) = 2 + 0.7 V0,  Q*(s1,a1) = 0 + 0.7 V1.
# Optimal policy cycles s0 -a1-> s1 -a0-> s0: V0 = 1 + 0.7 V1, V1 = 2 + 0.7 V0
#   => V0 = (1 + 1.4) / (1 - 0.49) = 2.4 / 0.51 = 4.705882..., V1 = 2 + 0.7 V0 = 5.294117...
# Check: Q*(s0,a0) = 3.294 < 4.706 and Q*(s1,a1) = 3.706 < 5.294, so the cycle is optimal.
V0 = 2.4 / 0.51
V1 = 2.0 + 0.7 * V0
Q_STAR = np.array([[0.7 * V0, 1 + 0.7 * V1], [2 + 0.7 * V0, 0.7 * V1]])
STATE_OBS = np.array([0.25, 0.75])


def _chain_step(state, move):
    next_state = move.copy()  # in both states a0 leads to s0 and a1 to s1
    reward = np.where(state == 0, move * 1.0, (1 - move) * 2.0)
    return next_state, reward


def _train_chain(agent, steps=3000, b=4):
    state = np.zeros(b, dtype=np.int64)
    for _ in range(steps):
        obs = STATE_OBS[state][:, None]
        a = agent.act(obs, explore=True)
        nxt, r = _chain_step(state, a[:, 0])
        agent.observe(obs, a, r, STATE_OBS[nxt][:, None], np.zeros(b, dtype=bool))
        state = nxt


def test_chain_converges_to_q_star_factored():
    cfg = QLearningConfig(gamma=GAMMA, epsilon=0.5, lr0=0.2, lr_schedule="fixed",
                          bins_per_dim=2, seed=0)
    agent = QLearningAgent(1, [2], cfg)
    _train_chain(agent)
    q = agent.q_values(STATE_OBS[:, None])[:, 0, :]
    np.testing.assert_allclose(q, Q_STAR, atol=1e-3)
    assert agent.act(STATE_OBS[:, None], explore=False).tolist() == [[1], [0]]
    assert agent.n_states == 2


def test_chain_converges_to_q_star_joint_with_irrelevant_branch():
    # A second branch of 2 actions that changes nothing: Q*(s, (a1, a2)) = Q*(s, a1).
    cfg = QLearningConfig(gamma=GAMMA, epsilon=0.5, lr0=0.2, lr_schedule="fixed",
                          table="joint", bins_per_dim=2, seed=1)
    agent = QLearningAgent(1, [2, 2], cfg)
    _train_chain(agent)
    q = agent.q_values(STATE_OBS[:, None])[:, 0, :]  # joint index = 2 a1 + a2
    np.testing.assert_allclose(q, np.repeat(Q_STAR, 2, axis=1), atol=1e-3)


def test_factored_common_target_single_update():
    # s' row: Q_1(s', .) = [1, 4, 2], Q_2(s', .) = [0, -2]; r = 1, alpha = 0.1
    # y = 1 + 0.7 * (4 + 0) / 2 = 2.4; Q_d(s, a_d) = 0.9 * 0 + 0.1 * 2.4 = 0.24 for both d
    cfg = QLearningConfig(gamma=GAMMA, lr0=0.1, bins_per_dim=2)
    agent = QLearningAgent(1, [3, 2], cfg)
    s, s_next = np.array([[0.1]]), np.array([[0.9]])
    key = agent.discretiser.keys(s_next)[0]
    agent.table[key] = np.array([[1.0, 4.0, 2.0], [0.0, -2.0, -np.inf]])
    agent.observe(s, np.array([[2, 0]]), np.array([1.0]), s_next, np.array([False]))
    row = agent.q_values(s)[0]
    np.testing.assert_allclose(row[0], [0.0, 0.0, 0.24])
    np.testing.assert_allclose(row[1, :2], [0.24, 0.0])
    # 1/2 mean over branches of TD^2 = 1/2 * 2.4^2
    assert agent.update() == pytest.approx(0.5 * 2.4**2)
    assert agent.update() is None
    # terminal: y = r
    agent.observe(s_next, np.array([[0, 0]]), np.array([-1.0]), s, np.array([True]))
    np.testing.assert_allclose(agent.q_values(s_next)[0, 0, 0], 0.9 * 1.0 + 0.1 * -1.0)


def test_lr_schedule_and_joint_limit():
    agent = QLearningAgent(2, [5, 3])
    agent.on_episode_end(1000)
    assert agent.learning_rate == pytest.approx(0.05) and agent.epsilon == 0.1
    with pytest.raises(ValueError, match="joint"):
        QLearningAgent(2, [5] + [3] * 8, QLearningConfig(table="joint"))


def test_state_dict_resume_identical():
    cfg = QLearningConfig(epsilon=0.3, bins_per_dim=3, seed=4)
    a = QLearningAgent(2, [5, 3], cfg)
    rng = np.random.default_rng(0)
    data = [(rng.random((3, 2)), rng.random(3), rng.random((3, 2))) for _ in range(40)]

    def run(agent, chunk):
        out = []
        for obs, r, nxt in chunk:
            act = agent.act(obs)
            agent.observe(obs, act, r, nxt, np.zeros(3, bool))
            out.append((act, agent.update()))
        return out

    run(a, data[:20])
    raw = io.BytesIO()
    torch.save(a.state_dict(), raw)
    tail_a = run(a, data[20:])
    raw.seek(0)
    b = QLearningAgent(2, [5, 3], QLearningConfig(bins_per_dim=3, seed=99))
    b.load_state_dict(torch.load(raw, weights_only=True))
    tail_b = run(b, data[20:])
    for (xa, la), (xb, lb) in zip(tail_a, tail_b):
        assert np.array_equal(xa, xb) and la == lb
    assert a.n_states == b.n_states
