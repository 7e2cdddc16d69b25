"""The 'toward_user' move branch (uav.move_action: toward_user; the paper's compass is
the default)."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from uavris_sim import BatchedSim, make_env

TOWARD = {"uav.move_action": "toward_user"}


def test_spaces_and_default():
    assert BatchedSim("paper-default", 1).params.actions.names[0] == "move"
    sim = BatchedSim("paper-default", 1, **TOWARD)
    lay = sim.params.actions
    assert lay.names[0] == "move_to_user" and lay.nvec[0] == 5 and lay.noop[0] == 0
    assert BatchedSim("small", 1, **TOWARD).params.actions.nvec[0] == 3  # K = 2: stay + 2
    check_env(make_env("small", uav__move_action="toward_user"), skip_render_check=True)


def test_a_step_goes_straight_toward_the_chosen_users_observed_position():
    sim = BatchedSim("paper-default", 64, **TOWARD)
    sim.reset(2)
    rng = np.random.default_rng(0)
    step_m = 5.0  # V = 5 m/s, 1 s slots
    area = sim.scenario.area
    for _ in range(20):
        before = sim.state
        a = np.tile(np.asarray(sim.params.actions.noop), (64, 1))
        a[:, 0] = rng.integers(0, 5, size=64)
        sim.step(a)
        uav0, uav1 = before.uav_xy_m, sim.state.uav_xy_m
        moved = np.linalg.norm(uav1 - uav0, axis=1)
        stay = a[:, 0] == 0
        np.testing.assert_allclose(moved[stay], 0.0)
        rows = np.nonzero(~stay)[0]
        user = before.user_xy_m[rows, a[rows, 0] - 1]  # where the agent saw the user
        dist0 = np.linalg.norm(user - uav0[rows], axis=1)
        # the area is never left (eq. 21d), and users are inside it, so no clipping here
        assert np.all((uav1 >= [area.x_min_m, area.y_min_m]) & (uav1 <= [area.x_max_m,
                                                                        area.y_max_m]))
        np.testing.assert_allclose(moved[rows], np.minimum(dist0, step_m), atol=1e-9)
        dist1 = np.linalg.norm(user - uav1[rows], axis=1)
        np.testing.assert_allclose(dist1, np.maximum(dist0 - step_m, 0.0), atol=1e-9)
        np.testing.assert_allclose(sim.state.uav_speed_mps, moved)  # 1 s slots


def test_a_user_nearer_than_a_step_is_reached_not_overflown():
    sim = BatchedSim("small", 1, **TOWARD)
    sim.reset([4])
    for _ in range(200):  # long enough to reach user 0 from anywhere in 200 m x 200 m
        before = sim.state
        a = np.asarray(sim.params.actions.noop)[None].copy()
        a[0, 0] = 1
        sim.step(a)
        if sim.state.uav_speed_mps[0] < 5.0 - 1e-9:
            np.testing.assert_allclose(sim.state.uav_xy_m[0], before.user_xy_m[0, 0])
            return
    pytest.fail("never came within one step of the user")


def test_weakest_reference_uses_the_toward_user_branch():
    from uavris_agent.greedy import WeakestUserPolicy

    sim = BatchedSim("paper-default", 8, **TOWARD)
    obs, info = sim.reset(1)
    lay = sim.params.actions
    pol = WeakestUserPolicy(list(lay.names), list(lay.noop), list(lay.nvec))
    a = pol.act(obs, info=info)
    worst = np.argmin(info["rates_bps"], axis=1)  # one R_min for all users
    np.testing.assert_array_equal(a[:, 0], worst + 1)
