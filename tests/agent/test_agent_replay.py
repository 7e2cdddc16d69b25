"""Replay memory D (Algorithm 1): ring order, seeded sampling, exact state round trip."""

import io

import numpy as np
import pytest
import torch

from uavris_agent.replay import ReplayBuffer


def _batch(ids, obs_dim=2, nb=3):
    ids = np.asarray(ids)
    obs = np.repeat(ids[:, None], obs_dim, axis=1).astype(np.float32)
    actions = np.repeat(ids[:, None] % 5, nb, axis=1)
    return obs, actions, ids.astype(np.float32) * 10, obs + 0.5, ids % 2 == 0


def test_wraparound_keeps_newest_in_order():
    buf = ReplayBuffer(5, 2, 3)
    buf.add_batch(*_batch([0, 1, 2]))
    assert len(buf) == 3 and buf.position == 3
    buf.add_batch(*_batch([3, 4, 5, 6]))
    assert len(buf) == 5 and buf.position == 2
    c = buf.contents()
    assert c["obs"][:, 0].tolist() == [2, 3, 4, 5, 6]
    assert c["rewards"].tolist() == [20, 30, 40, 50, 60]
    assert c["next_obs"][:, 1].tolist() == [2.5, 3.5, 4.5, 5.5, 6.5]
    assert c["dones"].tolist() == [True, False, True, False, True]
    assert c["actions"][:, 0].tolist() == [2, 3, 4, 0, 1]
    assert c["obs"].dtype == np.float32 and c["actions"].dtype == np.int64
    assert c["rewards"].dtype == np.float32 and c["dones"].dtype == bool


def test_batch_larger_than_capacity():
    buf = ReplayBuffer(5, 2, 3)
    buf.add_batch(*_batch([100]))
    buf.add_batch(*_batch(np.arange(12)))
    assert buf.contents()["obs"][:, 0].tolist() == [7, 8, 9, 10, 11]
    buf.add_batch(*_batch([12]))
    assert buf.contents()["obs"][:, 0].tolist() == [8, 9, 10, 11, 12]


def test_seeded_sampling_reproducible_and_consistent():
    buf = ReplayBuffer(50, 2, 3)
    buf.add_batch(*_batch(np.arange(40)))
    s1 = buf.sample(16, np.random.default_rng(11))
    s2 = buf.sample(16, np.random.default_rng(11))
    s3 = buf.sample(16, np.random.default_rng(12))
    for k in s1:
        assert np.array_equal(s1[k], s2[k])
    assert not np.array_equal(s1["obs"], s3["obs"])
    # each sampled row is one stored transition (fields belong together)
    np.testing.assert_array_equal(s1["rewards"], s1["obs"][:, 0] * 10)
    assert s1["obs"].shape == (16, 2) and s1["actions"].shape == (16, 3)


def test_state_dict_roundtrip_exact():
    a = ReplayBuffer(7, 2, 3)
    a.add_batch(*_batch(np.arange(10)))
    raw = io.BytesIO()
    torch.save(a.state_dict(), raw)
    raw.seek(0)
    b = ReplayBuffer(7, 2, 3)
    b.load_state_dict(torch.load(raw, weights_only=True))
    assert len(b) == len(a) and b.position == a.position
    for k, v in a.contents().items():
        assert np.array_equal(v, b.contents()[k])
    for buf in (a, b):
        buf.add_batch(*_batch([20, 21]))
    for k, v in a.contents().items():
        assert np.array_equal(v, b.contents()[k])
    sa, sb = a.sample(9, np.random.default_rng(1)), b.sample(9, np.random.default_rng(1))
    for k in sa:
        assert np.array_equal(sa[k], sb[k])
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(8, 2, 3).load_state_dict(a.state_dict())


def test_bad_input():
    buf = ReplayBuffer(5, 2, 3)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(1, np.random.default_rng(0))
    obs, act, rew, nxt, done = _batch([1, 2])
    with pytest.raises(ValueError, match="obs"):
        buf.add_batch(obs[:, :1], act, rew, nxt, done)
    with pytest.raises(ValueError, match="actions"):
        buf.add_batch(obs, act[:, :2], rew, nxt, done)
    with pytest.raises(ValueError, match="actions"):
        buf.add_batch(obs, act.astype(float), rew, nxt, done)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, 2, 3)
