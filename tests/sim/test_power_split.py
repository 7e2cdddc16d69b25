"""The absolute 'split' power action (access.power_action: split; off by default)."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from uavris_common.config import ScenarioError, load_scenario
from uavris_sim import BatchedSim, make_env

SPLIT = {"access.power_action": "split"}


def _roles(state):
    c = state.clusters
    strong = np.take_along_axis(c, state.last_strong_index[..., None], axis=2)[..., 0]
    weak = np.take_along_axis(c, 1 - state.last_strong_index[..., None], axis=2)[..., 0]
    return strong, weak


def test_split_spaces_and_noop():
    sim = BatchedSim("paper-default", 1, **SPLIT)
    lay = sim.params.actions
    # 16 power steps over L = 2 clusters: 8 per cluster, the weak user gets 0..8 of them
    assert lay.nvec == (5,) + (3,) * 24 + (9, 9)
    assert lay.names[-2:] == ("split_0", "split_1")
    # the no-op keeps the initial split: round(0.8 * 8) = 6 steps to the weak user
    assert lay.noop[-2:] == (6, 6)
    check_env(make_env("paper-default", access__power_action="split",
                       observation__feedback=True), skip_render_check=True)


def test_split_sets_the_powers_outright_from_any_previous_powers():
    sim = BatchedSim("paper-default", 32, **SPLIT)
    sim.reset(3)
    step_w = sim.params.power_step_w
    rng = np.random.default_rng(7)
    nvec = np.asarray(sim.action_nvec)
    rows = np.arange(32)[:, None]
    for _ in range(30):
        a = rng.integers(0, nvec, size=(32, len(nvec)))
        before = sim.state
        sim.step(a)
        p = sim.state.power_w
        strong, weak = _roles(before)
        np.testing.assert_allclose(p[rows, weak], a[:, -2:] * step_w)
        np.testing.assert_allclose(p[rows, strong], (8 - a[:, -2:]) * step_w)
        # every cluster keeps its 8 steps: the budget P_max (eq. 21f) is used and kept
        np.testing.assert_allclose(p.sum(axis=1), sim.params.max_tx_power_w)
        assert np.all(p >= 0)


def test_same_split_twice_gives_the_same_powers_for_fixed_roles():
    sim = BatchedSim("small", 1, **SPLIT)
    sim.reset([0])
    a = np.asarray(sim.params.actions.noop)[None].copy()
    a[0, -1] = 2
    before = sim.state
    sim.step(a)
    strong, weak = _roles(before)
    step_w = sim.params.power_step_w
    # small: 16 steps, one cluster; the weak user gets exactly 2 of them, whatever it had
    assert sim.state.power_w[0, weak[0, 0]] == pytest.approx(2 * step_w)
    assert sim.state.power_w[0, strong[0, 0]] == pytest.approx(14 * step_w)


def test_split_is_deterministic():
    def run():
        sim = BatchedSim("paper-default", 4, **SPLIT)
        sim.reset(11)
        rng = np.random.default_rng(1)
        out = []
        for _ in range(10):
            a = rng.integers(0, np.asarray(sim.action_nvec), size=(4, len(sim.action_nvec)))
            _, r, _, _, info = sim.step(a)
            out.append((r.copy(), info["rates_bps"].copy()))
        return out
    for (r1, q1), (r2, q2) in zip(run(), run()):
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(q1, q2)


def test_split_needs_noma():
    with pytest.raises(ScenarioError, match="power_action 'split'"):
        load_scenario("paper-oma", SPLIT)


def test_split_out_of_range_is_named():
    sim = BatchedSim("paper-default", 1, **SPLIT)
    sim.reset(0)
    a = np.asarray(sim.params.actions.noop)[None].copy()
    a[0, -1] = 9
    with pytest.raises(ValueError, match="split_1"):
        sim.step(a)
