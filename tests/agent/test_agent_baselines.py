"""Random and static baselines and the common Policy protocol."""

import numpy as np
import pytest

from uavris_agent.baselines import Policy, RandomPolicy, StaticPolicy, default_noop_action
from uavris_agent.dqn import DQNAgent, DQNConfig
from uavris_agent.qlearning import QLearningAgent


def test_default_noop_action():
    # UAV order (-x, +x, stay, -y, +y): stay = 2; phase/power (-, 0, +): 1; fixed: 0
    assert default_noop_action([5, 3, 3, 3]).tolist() == [2, 1, 1, 1]
    assert default_noop_action([1, 3]).tolist() == [0, 1]
    with pytest.raises(ValueError, match="sizes"):
        default_noop_action([4])


def test_static_policy():
    p = StaticPolicy([2, 1, 1], nvec=[5, 3, 3])
    out = p.act(np.zeros((4, 7)), explore=True)
    assert out.tolist() == [[2, 1, 1]] * 4 and out.dtype == np.int64
    assert p.update() is None and p.learning_rate is None and p.epsilon is None
    with pytest.raises(ValueError, match="noop_action"):
        StaticPolicy([2, 3], nvec=[5, 3])


def test_random_policy_uniform_and_seeded():
    # 60000 draws: frequency standard error <= 0.002; tolerance 0.01
    p = RandomPolicy([5, 3, 1], seed=3)
    out = p.act(np.zeros((60000, 2)))
    np.testing.assert_allclose(np.bincount(out[:, 0], minlength=5) / 60000, [0.2] * 5, atol=0.01)
    np.testing.assert_allclose(np.bincount(out[:, 1], minlength=3) / 60000, [1 / 3] * 3, atol=0.01)
    assert np.all(out[:, 2] == 0)
    state = p.state_dict()
    nxt = p.act(np.zeros((5, 2)))
    q = RandomPolicy([5, 3, 1], seed=0)
    q.load_state_dict(state)
    assert np.array_equal(q.act(np.zeros((5, 2))), nxt)


def test_all_controllers_follow_policy_protocol():
    policies = [
        RandomPolicy([5, 3]),
        StaticPolicy([2, 1]),
        DQNAgent(4, [5, 3], DQNConfig()),
        QLearningAgent(4, [5, 3]),
    ]
    obs = np.full((2, 4), 0.5, dtype=np.float32)
    for p in policies:
        assert isinstance(p, Policy)
        a = p.act(obs, explore=False)
        assert a.shape == (2, 2) and a.dtype == np.int64
        p.observe(obs, a, np.zeros(2), obs, np.zeros(2, dtype=bool))
        p.update()
        p.on_episode_end(1)
        p.load_state_dict(p.state_dict())
