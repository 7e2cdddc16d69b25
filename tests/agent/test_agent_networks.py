"""Q-networks: MLP reading of the paper's "3-layer CNN, 50 hidden nodes" (Section V),
action branching (Tavakoli et al., AAAI 2018) and the joint head."""

import numpy as np
import pytest
import torch

from uavris_agent.networks import (
    BranchingQNetwork,
    JointQNetwork,
    branches_to_joint,
    joint_to_branches,
)

torch.set_num_threads(1)


def _n_params(net):
    return sum(p.numel() for p in net.parameters())


def test_branching_shape_padding_and_size():
    net = BranchingQNetwork(10, [5, 3, 3], generator=torch.Generator().manual_seed(0))
    q = net(torch.rand(4, 10))
    assert q.shape == (4, 3, 5)
    assert torch.all(torch.isfinite(q[:, 0, :]))
    assert torch.all(torch.isinf(q[:, 1:, 3:])) and torch.all(q[:, 1:, 3:] < 0)
    assert torch.all(torch.isfinite(q[:, 1:, :3]))
    # obs -> 50 -> 50 -> heads: (10*50+50) + (50*50+50) + (50*11+11) parameters
    assert _n_params(net) == 550 + 2550 + 561


def test_branching_single_action_branch():
    net = BranchingQNetwork(4, [1, 3])
    q = net(torch.rand(2, 4))
    assert q.shape == (2, 2, 3)
    assert torch.all(torch.isinf(q[:, 0, 1:])) and torch.all(torch.isfinite(q[:, 0, 0]))


def test_branching_heads_are_independent():
    # d Q_d / d (head parameters of branch e != d) must be zero
    net = BranchingQNetwork(3, [2, 3])
    q = net(torch.rand(1, 3))
    q[0, 0, 1].backward()
    g = net.heads.weight.grad
    assert torch.all(g[2:] == 0) and torch.any(g[1] != 0) and torch.all(g[0] == 0)


def test_dueling_branches_share_value_mean():
    # Q_d = V + A_d - mean(A_d): the mean over the valid actions of each branch is V(s)
    net = BranchingQNetwork(6, [5, 3, 1], dueling=True)
    q = net(torch.rand(3, 6))
    means = torch.stack([q[:, 0, :5].mean(-1), q[:, 1, :3].mean(-1), q[:, 2, 0]], dim=1)
    torch.testing.assert_close(means, means[:, :1].expand_as(means), atol=1e-5, rtol=0)


def test_joint_network_and_limit():
    net = JointQNetwork(8, [5, 3, 3])
    assert net(torch.rand(2, 8)).shape == (2, 45)
    # 5 * 3^8 = 32805 joint actions (N = 8 elements, no power branch)
    with pytest.raises(ValueError, match="32805"):
        JointQNetwork(8, [5] + [3] * 8)


def test_mixed_radix_matches_numpy_c_order():
    nvec = [5, 3, 1, 2]
    all_j = np.arange(30)
    br = joint_to_branches(all_j, nvec)
    assert br.shape == (30, 4)
    # numpy's C-order multi-index is the reference (first axis most significant)
    ref = np.stack(np.unravel_index(all_j, nvec), axis=1)
    assert np.array_equal(br, ref)
    assert np.array_equal(branches_to_joint(br, nvec), all_j)
    assert branches_to_joint([2, 1, 0, 1], nvec) == 2 * 6 + 1 * 2 + 0 + 1
    with pytest.raises(ValueError):
        branches_to_joint([5, 0, 0, 0], nvec)
    with pytest.raises(ValueError):
        joint_to_branches([30], nvec)


def test_init_uses_generator_not_global_rng():
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    a = BranchingQNetwork(4, [3, 3], generator=torch.Generator().manual_seed(9))
    assert torch.equal(before, torch.random.get_rng_state())
    b = BranchingQNetwork(4, [3, 3], generator=torch.Generator().manual_seed(9))
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
