"""The practitioner's options of DQNAgent (ddqn-tuned), against closed forms.

n-step returns: Sutton & Barto, Reinforcement Learning (2nd ed., 2018), eq. (7.1),
G_{t:t+n} = r_{t+1} + gamma r_{t+2} + ... + gamma^{n-1} r_{t+n} + gamma^n V(s_{t+n}).
Double DQN: van Hasselt, Guez, Silver, AAAI 2016, eq. (4),
y = r + gamma Q_target(s', argmax_a Q_online(s', a)).
Dueling: Wang et al., ICML 2016, eq. (9), Q = V + A - mean_a A (so mean_a Q = V).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from uavris_agent.dqn import DQNAgent, DQNConfig, branching_td_target, joint_td_target
from uavris_agent.networks import JointQNetwork
from uavris_agent.replay import ReplayBuffer
from uavris_agent.schedules import linear_epsilon

GAMMA = 0.9


def _agent(**kw) -> DQNAgent:
    cfg = DQNConfig(gamma=GAMMA, learning_starts=1, batch_size=4, replay_capacity=100, **kw)
    return DQNAgent(2, [3], cfg)


def _feed(agent, rewards, dones=None, b=2):
    """Transitions s_t -> s_{t+1} with s_t = [t, row]; returns the observations."""
    dones = dones or [False] * len(rewards)
    obs = [np.array([[t, r] for r in range(b)], dtype=np.float32) for t in range(len(rewards) + 1)]
    for t, (rew, d) in enumerate(zip(rewards, dones)):
        agent.observe(obs[t], np.full((b, 1), t % 3), np.full(b, rew), obs[t + 1],
                      np.full(b, d))
    return obs


def test_n_step_return_and_bootstrap_state():
    agent = _agent(n_step=3)
    _feed(agent, [1.0, 2.0, 4.0, 8.0])
    c = agent.replay.contents()
    # windows [0,1,2] and [1,2,3] are complete; 2 rows each
    assert len(agent.replay) == 4
    np.testing.assert_allclose(c["rewards"][:2], 1 + GAMMA * 2 + GAMMA**2 * 4, rtol=1e-6)
    np.testing.assert_allclose(c["rewards"][2:], 2 + GAMMA * 4 + GAMMA**2 * 8, rtol=1e-6)
    assert c["horizons"].tolist() == [3, 3, 3, 3]
    assert c["obs"][:, 0].tolist() == [0, 0, 1, 1]
    assert c["next_obs"][:, 0].tolist() == [3, 3, 4, 4]  # s_{t+n}
    assert c["actions"][:, 0].tolist() == [0, 0, 1, 1]  # the first action of the window


def test_episode_end_flushes_shorter_windows_that_bootstrap():
    agent = _agent(n_step=3)
    _feed(agent, [1.0, 2.0, 4.0, 8.0])
    agent.on_episode_end(1)  # truncation: the open windows [2,3] and [3] are stored
    c = agent.replay.contents()
    assert len(agent.replay) == 8
    np.testing.assert_allclose(c["rewards"][4:6], 4 + GAMMA * 8, rtol=1e-6)
    np.testing.assert_allclose(c["rewards"][6:], 8, rtol=1e-6)
    assert c["horizons"][4:].tolist() == [2, 2, 1, 1]
    assert not c["dones"].any()
    assert c["next_obs"][4:, 0].tolist() == [4, 4, 4, 4]  # the episode's last state
    assert agent._pending == []


def test_terminal_step_cuts_the_window():
    agent = _agent(n_step=3)
    _feed(agent, [1.0, 2.0, 4.0], dones=[False, True, False])
    c = agent.replay.contents()
    np.testing.assert_allclose(c["rewards"][:2], 1 + GAMMA * 2, rtol=1e-6)
    assert c["horizons"][:2].tolist() == [2, 2]
    assert c["dones"][:2].all()
    assert c["next_obs"][:2, 0].tolist() == [2, 2]


def test_one_step_is_the_paper_transition():
    agent = _agent()
    _feed(agent, [1.0, 2.0])
    c = agent.replay.contents()
    assert c["rewards"].tolist() == [1, 1, 2, 2] and c["horizons"].tolist() == [1] * 4


def test_targets_discount_by_the_horizon():
    next_q = torch.tensor([[1.0, 5.0], [2.0, 0.0]])
    y = joint_td_target([1.0, 1.0], [False, True], next_q, GAMMA, horizons=[3, 1])
    np.testing.assert_allclose(y.numpy(), [1 + GAMMA**3 * 5, 1.0], rtol=1e-6)


def test_double_q_takes_the_online_argmax():
    next_q = torch.tensor([[1.0, 5.0, 3.0]])
    online = torch.tensor([[9.0, 0.0, 1.0]])  # online prefers action 0
    plain = joint_td_target([0.0], [False], next_q, GAMMA)
    double = joint_td_target([0.0], [False], next_q, GAMMA, next_online_q=online)
    assert plain.item() == pytest.approx(GAMMA * 5)
    assert double.item() == pytest.approx(GAMMA * 1)
    # branching: per branch argmax of the online net, mean over branches
    nq = torch.tensor([[[1.0, 4.0], [2.0, 6.0]]])
    on = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]])
    y = branching_td_target([0.0], [False], nq, GAMMA, next_online_q=on)
    assert y.item() == pytest.approx(GAMMA * (4.0 + 2.0) / 2)


def test_dueling_joint_head_mean_q_is_the_value():
    net = JointQNetwork(3, [2, 3], hidden=8, dueling=True, generator=torch.Generator().manual_seed(0))
    x = torch.randn(5, 3, generator=torch.Generator().manual_seed(1))
    q = net(x)
    v = net.value(net.trunk(x)).squeeze(-1)
    torch.testing.assert_close(q.mean(dim=-1), v)


def test_linear_epsilon_schedule():
    assert linear_epsilon(1.0, 0.1, 10, 0) == 1.0
    assert linear_epsilon(1.0, 0.1, 10, 5) == pytest.approx(0.55)
    assert linear_epsilon(1.0, 0.1, 10, 10) == pytest.approx(0.1)
    assert linear_epsilon(1.0, 0.1, 10, 999) == pytest.approx(0.1)
    assert linear_epsilon(1.0, 0.1, 0, 0) == pytest.approx(0.1)
    agent = _agent(epsilon=0.1, epsilon_start=1.0, epsilon_decay_episodes=4)
    assert agent.epsilon == 1.0
    agent.on_episode_end(2)
    assert agent.epsilon == pytest.approx(0.55)
    assert _agent(epsilon=0.1).epsilon == 0.1  # the paper: constant


def test_checkpoint_keeps_the_open_window():
    a = _agent(n_step=3, seed=3)
    _feed(a, [1.0, 2.0])  # window open, nothing stored yet
    b = DQNAgent.from_state_dict(a.state_dict())
    for agent in (a, b):
        agent.observe(np.zeros((2, 2), np.float32), np.zeros((2, 1), np.int64),
                      np.full(2, 4.0), np.ones((2, 2), np.float32), np.zeros(2, bool))
    for key in ("rewards", "horizons", "obs", "next_obs"):
        np.testing.assert_array_equal(a.replay.contents()[key], b.replay.contents()[key])
    assert len(a.replay) == 2


def test_replay_state_without_horizons_loads_as_one_step():
    buf = ReplayBuffer(10, 2, 1)
    buf.add_batch(np.zeros((3, 2)), np.zeros((3, 1), np.int64), np.ones(3), np.ones((3, 2)),
                  np.zeros(3, bool), horizons=[2, 2, 2])
    state = buf.state_dict()
    del state["horizons"]  # a checkpoint written before n-step returns existed
    other = ReplayBuffer(10, 2, 1)
    other.load_state_dict(state)
    assert other.contents()["horizons"].tolist() == [1, 1, 1]


def test_bad_horizons_are_refused():
    buf = ReplayBuffer(10, 2, 1)
    with pytest.raises(ValueError, match="horizons"):
        buf.add_batch(np.zeros((1, 2)), np.zeros((1, 1), np.int64), np.ones(1),
                      np.ones((1, 2)), np.zeros(1, bool), horizons=[0])
