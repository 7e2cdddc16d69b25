"""Optional observation feedback and the 'transfer' power action (both off by default)."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from uavris_common.config import ScenarioError, load_scenario
from uavris_sim import BatchedSim, make_env, make_vector_env
from uavris_sim.runner import SimRun
from uavris_common.messages import EnvSpec

FEEDBACK = {"observation.feedback": True}
TRANSFER = {"access.power_action": "transfer"}


def _random_run(sim, steps, seed=0):
    rng = np.random.default_rng(seed)
    nvec = np.asarray(sim.action_nvec)
    for _ in range(steps):
        a = rng.integers(0, nvec, size=(sim.num_envs, len(nvec)))
        before = sim.state
        obs, _, _, _, info = sim.step(a)
        yield a, before, obs, info


def test_defaults_are_the_papers_observation_and_action():
    sim = BatchedSim("paper-default", 1)
    assert sim.observation_dim == 24 + 2 + 3 * 4  # phases, UAV, users, powers
    assert sim.params.actions.names[-4:] == ("power_0", "power_1", "power_2", "power_3")
    assert sim.params.actions.power_action == "delta"


@pytest.mark.parametrize("overrides", [FEEDBACK, TRANSFER, {**FEEDBACK, **TRANSFER},
                                       {**FEEDBACK, "access.multiple_access": "oma"}])
def test_options_pass_check_env(overrides):
    check_env(make_env("paper-default", **{k.replace(".", "__"): v
                                            for k, v in overrides.items()}),
              skip_render_check=True)


def test_feedback_appends_to_the_papers_observation_without_changing_the_physics():
    plain, fb = BatchedSim("paper-default", 6), BatchedSim("paper-default", 6, **FEEDBACK)
    o_plain, _ = plain.reset(4)
    o_fb, _ = fb.reset(4)
    assert o_fb.shape == (6, 38 + 5 * 4)  # NOMA: rate, satisfied, role, partner, cluster
    np.testing.assert_array_equal(o_fb[:, :38], o_plain)
    for (a, _, op, ip), (_, _, of, inf) in zip(_random_run(plain, 5), _random_run(fb, 5)):
        np.testing.assert_array_equal(of[:, :38], op)
        np.testing.assert_array_equal(inf["rates_bps"], ip["rates_bps"])


def test_feedback_values_are_the_last_slots_cqi():
    sim = BatchedSim("paper-default", 16, **FEEDBACK)
    obs, info = sim.reset(9)
    k, cap = 4, 4.0
    for _, _, obs, info in [(None, None, obs, info), *_random_run(sim, 6, seed=2)]:
        assert obs.min() >= 0.0 and obs.max() <= 1.0
        fb = obs[:, 38:].reshape(16, 5, k)
        rate, sat, role, partner, cluster = fb.transpose(1, 0, 2)
        ratio = info["rates_bps"] / 1e6  # R_min = 1 Mbps
        np.testing.assert_allclose(rate, np.minimum(ratio, cap) / cap, rtol=1e-6)
        np.testing.assert_array_equal(sat, info["satisfied"].astype(np.float32))
        clusters = sim.state.clusters
        for b in range(16):
            for l_idx, (u, v) in enumerate(clusters[b]):
                strong = clusters[b, l_idx, info["decoding_order"][b, l_idx]]
                assert role[b, strong] == 1 and role[b, u + v - strong] == 0
                assert partner[b, u] == pytest.approx(v / 3) and partner[b, v] == pytest.approx(
                    u / 3)
                assert cluster[b, u] == cluster[b, v] == l_idx
        assert role.sum(axis=1).tolist() == [2.0] * 16  # one strong user per cluster


def test_feedback_for_oma_is_rate_and_satisfied_only():
    sim = BatchedSim("paper-oma", 3, **FEEDBACK)
    obs, info = sim.reset(1)
    assert obs.shape == (3, 38 + 2 * 4)
    np.testing.assert_array_equal(obs[:, 42:], info["satisfied"].astype(np.float32))


def test_transfer_spaces():
    sim = BatchedSim("paper-default", 1, **TRANSFER)
    lay = sim.params.actions
    assert lay.nvec == (5,) + (3,) * 24 + (3, 3)  # move, 24 phases, one branch per cluster
    assert lay.names[-2:] == ("transfer_0", "transfer_1") and lay.noop[-2:] == (1, 1)
    env = make_env("paper-default", access__power_action="transfer")
    assert env.action_space.nvec.tolist() == list(lay.nvec)
    venv = make_vector_env("small", 4, access__power_action="transfer",
                           observation__feedback=True)
    assert venv.action_space.shape == (4, 1 + 4 + 1)
    assert venv.observation_space.shape == (4, 4 + 2 + 3 * 2 + 5 * 2)
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)


def test_transfer_conserves_every_clusters_power_and_moves_one_step():
    sim = BatchedSim("paper-default", 32, **TRANSFER)
    sim.reset(5)
    step_w = sim.params.power_step_w
    total0 = sim.state.power_w.sum(axis=1)
    moved_any = False
    for a, before, _, _ in _random_run(sim, 40, seed=1):
        p0, p1 = before.power_w, sim.state.power_w
        assert np.all(p1 >= 0)
        np.testing.assert_allclose(p1.sum(axis=1), total0)  # the budget never changes
        rows = np.arange(32)[:, None]
        c = before.clusters
        np.testing.assert_allclose(p1[rows, c[..., 0]] + p1[rows, c[..., 1]],
                                   p0[rows, c[..., 0]] + p0[rows, c[..., 1]])
        strong = np.take_along_axis(c, before.last_strong_index[..., None], axis=2)[..., 0]
        weak = np.take_along_axis(c, 1 - before.last_strong_index[..., None], axis=2)[..., 0]
        shift = a[:, -2:] - 1
        d_weak = np.rint((p1[rows, weak] - p0[rows, weak]) / step_w)
        donor_has = np.where(shift > 0, p0[rows, strong], p0[rows, weak]) > step_w / 2
        np.testing.assert_array_equal(d_weak, np.where(donor_has, shift, 0))
        moved_any |= bool(np.any(d_weak != 0))
    assert moved_any


def test_transfer_moves_power_in_one_step_where_delta_cannot():
    # the initial split uses the whole budget: a lone +p~ is undone under 'delta'
    delta, transfer = BatchedSim("small", 1), BatchedSim("small", 1, **TRANSFER)
    delta.reset([0])
    transfer.reset([0])
    p0 = delta.state.power_w.copy()
    assert p0.sum() == pytest.approx(delta.params.max_tx_power_w)
    a = np.asarray(delta.params.actions.noop)[None].copy()
    a[0, -1] = 2  # +p~ to user 1
    delta.step(a)
    np.testing.assert_array_equal(delta.state.power_w, p0)
    t = np.asarray(transfer.params.actions.noop)[None].copy()
    t[0, -1] = 2  # one step strong -> weak
    before = transfer.state
    transfer.step(t)
    c, s = before.clusters[0, 0], before.last_strong_index[0, 0]
    step_w = transfer.params.power_step_w
    assert transfer.state.power_w[0, c[1 - s]] == pytest.approx(
        before.power_w[0, c[1 - s]] + step_w)
    assert transfer.state.power_w[0, c[s]] == pytest.approx(before.power_w[0, c[s]] - step_w)


def test_transfer_needs_noma():
    with pytest.raises(ScenarioError, match="power_action"):
        load_scenario("paper-oma", TRANSFER)


def test_spec_tells_the_agent_the_sizes():
    sc = load_scenario("paper-default", {**FEEDBACK, **TRANSFER})
    spec = SimRun(sc, num_envs=2, seed=0, episodes=1).spec()
    assert spec["observation_dim"] == 58
    assert spec["action_nvec"] == [5] + [3] * 26
    assert spec["action_branch_names"][-2:] == ["transfer_0", "transfer_1"]
    EnvSpec(run_id="r1", **spec)  # a valid message
