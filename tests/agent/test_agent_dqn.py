"""D-DQN agent (seed paper, Algorithm 1, eqs. (26)-(28), Table II)."""

import io

import numpy as np
import pytest
import torch

from uavris_agent.dqn import DQNAgent, DQNConfig, branching_td_target, joint_td_target

torch.set_num_threads(1)

GAMMA = 0.7  # Table II

# Hand-built batch: three transitions, the second one terminal.
REWARDS = np.array([1.0, -2.0, 0.5], dtype=np.float32)
DONES = np.array([False, True, False])


def test_defaults_follow_table_ii():
    cfg = DQNConfig()
    assert (cfg.gamma, cfg.batch_size, cfg.replay_capacity, cfg.epsilon) == (0.7, 128, 10000, 0.1)
    assert (cfg.lr0, cfg.lr_decay_eta, cfg.lr_floor) == (0.1, 0.001, 0.001)
    assert (cfg.optimizer, cfg.loss, cfg.head, cfg.hidden) == ("sgd", "mse", "branching", 50)
    with pytest.raises(ValueError):
        DQNConfig(gamma=1.5)
    with pytest.raises(ValueError):
        DQNConfig(unknown_field=1)


def test_joint_td_target_hand_batch():
    next_q = torch.tensor([[0.5, 2.0, -1.0], [10.0, 3.0, 4.0], [-3.0, -1.0, -2.0]])
    # y = r + gamma (1 - done) max_a Q(s', a)
    # row 0: 1 + 0.7 * 2 = 2.4; row 1 (done): -2; row 2: 0.5 + 0.7 * (-1) = -0.2
    y = joint_td_target(REWARDS, DONES, next_q, GAMMA)
    torch.testing.assert_close(y, torch.tensor([2.4, -2.0, -0.2]))


def _branching_next_q():
    inf = float("inf")
    # nvec = (3, 2): branch 1 has a padded third slot (-inf)
    return torch.tensor(
        [
            [[1.0, 4.0, 2.0], [0.0, -2.0, -inf]],
            [[9.0, 9.0, 9.0], [9.0, 9.0, -inf]],
            [[-1.0, -1.0, -3.0], [3.0, 5.0, -inf]],
        ]
    )


def test_branching_td_target_hand_batch():
    # y = r + gamma (1 - done) (1/2) (max_a1 Q_1 + max_a2 Q_2)
    # row 0: 1 + 0.7 * (4 + 0)/2 = 2.4; row 1 (done): -2; row 2: 0.5 + 0.7 * (-1 + 5)/2 = 1.9
    y = branching_td_target(REWARDS, DONES, _branching_next_q(), GAMMA)
    torch.testing.assert_close(y, torch.tensor([2.4, -2.0, 1.9]))


def _set_constant_output(net, layer, values):
    """Zero the last layer's weights so Q(s, .) equals its bias for every s."""
    with torch.no_grad():
        getattr(net, layer).weight.zero_()
        getattr(net, layer).bias.copy_(torch.as_tensor(values, dtype=torch.float32))


def test_agent_targets_and_loss_use_target_network():
    cfg = DQNConfig(head="branching", seed=0)
    agent = DQNAgent(4, [3, 2], cfg)
    # target network: Q_1 = [1, 4, 2], Q_2 = [0, -2] whatever s' is
    _set_constant_output(agent.target, "heads", [1.0, 4.0, 2.0, 0.0, -2.0])
    _set_constant_output(agent.online, "heads", [0.0] * 5)  # online Q = 0
    next_obs = np.random.default_rng(0).random((3, 4), dtype=np.float32)
    # row 0: 1 + 0.7*2 = 2.4, row 1 done: -2, row 2: 0.5 + 1.4 = 1.9
    y = agent.td_target(REWARDS, next_obs, DONES)
    torch.testing.assert_close(y, torch.tensor([2.4, -2.0, 1.9]))
    batch = dict(obs=next_obs, actions=np.array([[0, 1], [2, 0], [1, 1]]), rewards=REWARDS,
                 next_obs=next_obs, dones=DONES)
    # loss = 1/2 mean over rows and branches of (y - 0)^2 = 1/2 (2.4^2 + 2^2 + 1.9^2) / 3
    loss = agent.loss_on_batch(batch)
    assert loss.item() == pytest.approx(0.5 * (5.76 + 4.0 + 3.61) / 3, rel=1e-6)

    joint = DQNAgent(4, [3, 2], DQNConfig(head="joint", seed=0))
    _set_constant_output(joint.target, "head", [0.5, 2.0, -1.0, 0.0, 0.0, 0.0])
    torch.testing.assert_close(
        joint.td_target(REWARDS, next_obs, DONES), torch.tensor([2.4, -2.0, 0.5 + 0.7 * 2.0])
    )


def test_sgd_step_is_algorithm1_update():
    # Algorithm 1: theta <- theta + alpha (1/I) sum_i (y_i - Q(s_i, a_i)) grad Q(s_i, a_i).
    # With the output weights zero, the bias of the taken action is the only parameter
    # whose gradient is non-zero: b_a <- b_a + alpha (y - Q). Terminal: y = r = 1, Q = 0.
    cfg = DQNConfig(head="joint", batch_size=4, learning_starts=1, grad_clip_norm=None, seed=3)
    agent = DQNAgent(2, [3], cfg)
    for net in (agent.online, agent.target):
        _set_constant_output(net, "head", [0.0, 0.0, 0.0])
    obs = np.array([[0.3, 0.6]], dtype=np.float32)
    agent.observe(obs, np.array([[1]]), np.array([1.0]), obs, np.array([True]))
    loss = agent.update()
    assert loss == pytest.approx(0.5)  # 1/2 (1 - 0)^2
    torch.testing.assert_close(agent.online.head.bias, torch.tensor([0.0, 0.1, 0.0]))


@pytest.mark.parametrize("head", ["branching", "joint"])
def test_bandit_learns_best_arm(head):
    # One state, three arms with means (0.2, 1.0, 0.5) and N(0, 0.1^2) noise; every step
    # is terminal so Q(s, a) -> E[r | a].
    means = np.array([0.2, 1.0, 0.5])
    cfg = DQNConfig(head=head, batch_size=32, learning_starts=32, replay_capacity=1000,
                    lr_schedule="fixed", epsilon=0.3, target_update_every=10, seed=1)
    agent = DQNAgent(2, [3], cfg)
    rng = np.random.default_rng(0)
    obs = np.full((8, 2), 0.5, dtype=np.float32)
    for _ in range(200):
        a = agent.act(obs, explore=True)
        agent.observe(obs, a, means[a[:, 0]] + 0.1 * rng.standard_normal(8), obs,
                      np.ones(8, dtype=bool))
        agent.update()
    assert agent.act(obs[:1], explore=False).tolist() == [[1]]
    q = agent.q_values(obs[:1]).reshape(-1).numpy()
    np.testing.assert_allclose(q, means, atol=0.1)


def test_branching_bandit_two_branches():
    # Additive reward m1[a1] + m2[a2]; best joint arm (2, 0).
    m1, m2 = np.array([0.0, 0.3, 1.0]), np.array([0.8, 0.0, 0.2])
    cfg = DQNConfig(batch_size=32, learning_starts=32, replay_capacity=1000,
                    lr_schedule="fixed", epsilon=0.3, target_update_every=10, seed=2)
    agent = DQNAgent(2, [3, 3], cfg)
    rng = np.random.default_rng(1)
    obs = np.full((8, 2), 0.5, dtype=np.float32)
    for _ in range(250):
        a = agent.act(obs, explore=True)
        r = m1[a[:, 0]] + m2[a[:, 1]] + 0.1 * rng.standard_normal(8)
        agent.observe(obs, a, r, obs, np.ones(8, dtype=bool))
        agent.update()
    assert agent.act(obs[:1], explore=False).tolist() == [[2, 0]]


def test_learning_starts_target_sync_and_lr_schedule():
    cfg = DQNConfig(batch_size=4, learning_starts=6, target_update_every=3, seed=0)
    agent = DQNAgent(3, [5, 3], cfg)
    rng = np.random.default_rng(0)

    def feed(n):
        o = rng.random((n, 3), dtype=np.float32)
        agent.observe(o, np.zeros((n, 2), dtype=np.int64), rng.random(n), o, np.zeros(n, bool))

    feed(5)
    assert agent.update() is None
    feed(1)
    target0 = [p.clone() for p in agent.target.parameters()]
    for step in range(1, 4):
        assert agent.update() is not None
        same = all(torch.equal(a, b) for a, b in zip(target0, agent.target.parameters()))
        assert same == (step < 3)  # theta* <- theta after the 3rd gradient step
    for a, b in zip(agent.online.parameters(), agent.target.parameters()):
        assert torch.equal(a, b)

    agent.on_episode_end(1000)
    assert agent.learning_rate == pytest.approx(0.05)
    assert agent.optimizer.param_groups[0]["lr"] == pytest.approx(0.05)
    agent.on_episode_end(10**6)
    assert agent.learning_rate == pytest.approx(0.001)  # floor
    fixed = DQNAgent(3, [5, 3], DQNConfig(lr_schedule="fixed"))
    fixed.on_episode_end(1000)
    assert fixed.learning_rate == 0.1 and fixed.epsilon == 0.1


def test_reward_scale_and_validation():
    agent = DQNAgent(2, [3], DQNConfig(reward_scale=0.01))
    o = np.zeros((1, 2), dtype=np.float32)
    agent.observe(o, np.array([[2]]), np.array([-150.0]), o, np.array([False]))
    assert agent.replay.contents()["rewards"][0] == pytest.approx(-1.5)
    with pytest.raises(ValueError, match="actions"):
        agent.observe(o, np.array([[3]]), np.array([0.0]), o, np.array([False]))
    with pytest.raises(ValueError, match="obs"):
        agent.act(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="joint"):
        DQNAgent(4, [5] + [3] * 8, DQNConfig(head="joint"))


def _toy_env_step(t, actions, obs_dim):
    """Deterministic toy environment keyed by the step index t."""
    rng = np.random.default_rng([99, t])
    next_obs = rng.random((actions.shape[0], obs_dim), dtype=np.float32)
    rewards = -np.abs(actions - 1).sum(axis=1) + rng.standard_normal(actions.shape[0])
    dones = rng.random(actions.shape[0]) < 0.1
    return next_obs, rewards, dones


def _run(agent, t0, steps, obs, obs_dim=4):
    actions_log, losses = [], []
    for t in range(t0, t0 + steps):
        a = agent.act(obs, explore=True)
        next_obs, r, d = _toy_env_step(t, a, obs_dim)
        agent.observe(obs, a, r, next_obs, d)
        losses.append(agent.update())
        actions_log.append(a)
        obs = next_obs
        if t % 10 == 9:
            agent.on_episode_end(t // 10 + 1)
    return np.stack(actions_log), losses, obs


def _cfg(**kw):
    base = dict(batch_size=16, learning_starts=20, replay_capacity=64, target_update_every=5,
                seed=42)
    base.update(kw)
    return DQNConfig(**base)


@pytest.mark.parametrize("head,opt", [("branching", "sgd"), ("joint", "adam")])
def test_same_seed_same_actions_and_losses(head, opt):
    obs0 = np.random.default_rng(5).random((4, 4), dtype=np.float32)
    a1, l1, _ = _run(DQNAgent(4, [5, 3], _cfg(head=head, optimizer=opt)), 0, 30, obs0)
    a2, l2, _ = _run(DQNAgent(4, [5, 3], _cfg(head=head, optimizer=opt)), 0, 30, obs0)
    assert np.array_equal(a1, a2) and l1 == l2
    assert any(v is not None for v in l1)
    a3, _, _ = _run(DQNAgent(4, [5, 3], _cfg(head=head, optimizer=opt, seed=7)), 0, 30, obs0)
    assert not np.array_equal(a1, a3)


@pytest.mark.parametrize("head,opt", [("branching", "sgd"), ("joint", "adam")])
def test_resume_from_state_dict_is_bit_identical(head, opt):
    obs0 = np.random.default_rng(5).random((4, 4), dtype=np.float32)
    a = DQNAgent(4, [5, 3], _cfg(head=head, optimizer=opt))
    _, _, obs = _run(a, 0, 25, obs0)
    raw = io.BytesIO()
    torch.save(a.state_dict(), raw)
    acts_a, loss_a, _ = _run(a, 25, 40, obs)  # keeps training after the snapshot
    raw.seek(0)
    state = torch.load(raw, weights_only=True)
    b = DQNAgent.from_state_dict(state)
    acts_b, loss_b, _ = _run(b, 25, 40, obs)
    assert np.array_equal(acts_a, acts_b)
    assert loss_a == loss_b and all(v is not None for v in loss_a)
    c = DQNAgent(4, [5, 3], _cfg(head=head, optimizer=opt, seed=0))  # load into existing
    c.load_state_dict(state)
    acts_c, loss_c, _ = _run(c, 25, 40, obs)
    assert np.array_equal(acts_a, acts_c) and loss_a == loss_c
    with pytest.raises(ValueError, match="nvec"):
        DQNAgent(4, [5, 3, 3], _cfg(head=head)).load_state_dict(state)
