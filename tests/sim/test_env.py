"""The environment shells: Gymnasium conformance, determinism, batch-row equivalence."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from uavris_common.config import load_scenario, packaged_scenarios
from uavris_sim import ENV_ID, BatchedSim, make_env, make_vector_env
from uavris_sim.layout import MOVE_STAY


@pytest.mark.parametrize("name", packaged_scenarios())
def test_every_packaged_scenario_passes_check_env(name):
    env = make_env(name)
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize(
    "overrides",
    [
        {"ris.mode": "none"},
        {"ris.mode": "random"},
        {"ris.mode": "aligned"},
        {"access.multiple_access": "oma"},
        {"access.decoding_order": "fixed"},
        {"access.power_allocation": "fixed"},
        {"uav.mobility": "static"},
        {"channel.mode": "3gpp"},
        {"reward.variant": "paper"},
        {"reward.variant": "energy_efficiency"},
        {"uav.propulsion.model": "paper_eq5", "uav.propulsion.acceleration_energy": "speed"},
        {"uav.propulsion.acceleration_energy": "vector"},
    ],
)
def test_comparison_switches_pass_check_env(overrides):
    check_env(make_env("paper-default", **nest(overrides)), skip_render_check=True)


def nest(overrides):
    return {k.replace(".", "__"): v for k, v in overrides.items()}


def test_gymnasium_make():
    env = gym.make(ENV_ID, scenario="small")
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)


def test_info_keys():
    env = make_env("paper-default")
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    k = 4
    for key in ("propulsion_power_w", "energy_j", "rate_min_bps", "tx_power_w"):
        assert np.ndim(info[key]) == 0
    assert info["rates_bps"].shape == (k,)
    assert info["satisfied"].shape == (k,) and info["satisfied"].dtype == bool
    assert info["uav_position_m"].shape == (3,)
    assert info["user_positions_m"].shape == (k, 2)
    assert info["decoding_order"].shape == (2,)
    assert info["los_uav_user"].shape == (k,)
    assert "num_satisfied" in info["reward_terms"]


def _rollout(env, seed, n_steps, actions_seed=123):
    rng = np.random.default_rng(actions_seed)
    obs, info = env.reset(seed=seed)
    out = [obs]
    nvec = env.action_space.nvec
    for _ in range(n_steps):
        a = rng.integers(0, nvec)
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, info["energy_j"], info["rates_bps"].copy(), trunc))
    return out


def _same(a, b):
    if isinstance(a, tuple):
        return all(_same(x, y) for x, y in zip(a, b))
    return np.array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("name", ["paper-default", "small", "paper-3gpp"])
def test_same_seed_same_episode(name):
    a = _rollout(make_env(name), 7, 25)
    b = _rollout(make_env(name), 7, 25)
    assert all(_same(x, y) for x, y in zip(a, b))
    c = _rollout(make_env(name), 8, 25)
    assert not all(_same(x, y) for x, y in zip(a, c))


@pytest.mark.parametrize("name", ["paper-default", "small", "paper-3gpp", "paper-oma", "three-clusters"])
def test_batch_row_equals_single_env(name):
    b = 8  # paper-default: 8 x 9 links x 121 buildings takes the precomputed LoS maps
    seed = 11
    vec = BatchedSim(name, b)
    single = [BatchedSim(name, 1) for _ in range(b)]
    obs_v, info_v = vec.reset(seed)
    obs_s = [s.reset([seed + i])[0] for i, s in enumerate(single)]
    for i in range(b):
        np.testing.assert_array_equal(obs_v[i], obs_s[i][0])
    rng = np.random.default_rng(0)
    nvec = np.asarray(vec.action_nvec)
    length = vec.scenario.episode.length_slots
    for t in range(length + 3):  # crosses an episode boundary
        acts = rng.integers(0, nvec, size=(b, len(nvec)))
        ov, rv, _, tv, iv = vec.step(acts)
        for i in range(b):
            os_, rs, _, ts, is_ = single[i].step(acts[i : i + 1])
            np.testing.assert_array_equal(ov[i], os_[0])
            np.testing.assert_array_equal(rv[i], rs[0])
            np.testing.assert_array_equal(iv["rates_bps"][i], is_["rates_bps"][0])
            np.testing.assert_array_equal(iv["energy_j"][i], is_["energy_j"][0])
            for key in ("los_uav_user", "los_uav_ris", "los_ris_user", "decoding_order"):
                if key in iv:
                    np.testing.assert_array_equal(iv[key][i], is_[key][0], err_msg=key)
        if tv.all():
            vec.reset(None)
            for s in single:
                s.reset(None)


def test_large_batch_rows_equal_single_envs():
    # B = 600: every batch-innermost array is long (SIMD loops, blocked hashing); rows are
    # still exactly the one-row runs
    b, seed, rows = 600, 5, (0, 257, 599)
    vec = BatchedSim("paper-default", b)
    single = {i: BatchedSim("paper-default", 1) for i in rows}
    vec.reset(seed)
    for i, s in single.items():
        s.reset([seed + i])
    rng = np.random.default_rng(3)
    nvec = np.asarray(vec.action_nvec)
    for _ in range(6):
        acts = rng.integers(0, nvec, size=(b, len(nvec)))
        ov, rv, _, _, iv = vec.step(acts)
        for i, s in single.items():
            os_, rs, _, _, is_ = s.step(acts[i : i + 1])
            np.testing.assert_array_equal(ov[i], os_[0])
            np.testing.assert_array_equal(rv[i], rs[0])
            for key in ("rates_bps", "los_uav_user", "los_uav_ris", "los_ris_user",
                        "decoding_order"):
                np.testing.assert_array_equal(iv[key][i], is_[key][0], err_msg=key)


def test_vector_env_autoreset_same_step():
    venv = make_vector_env("small", num_envs=3)
    obs, _ = venv.reset(seed=0)
    length = venv.sim.scenario.episode.length_slots
    noop = np.tile(np.asarray(venv.sim.params.actions.noop), (3, 1))
    for t in range(length):
        obs, r, term, trunc, info = venv.step(noop)
    assert trunc.all() and not term.any()
    assert "final_obs" in info and info["_final_obs"].all()
    # the returned observation starts a new episode: slot counter back at 0
    assert (venv.sim.state.slot == 0).all()


def test_bad_action_names_branch_and_range():
    env = make_env("small")
    env.reset(seed=0)
    a = np.asarray(env.sim.params.actions.noop).copy()
    a[1] = 3
    with pytest.raises(ValueError, match=r"branch 'phase_0' = 3 is outside \[0, 2\]"):
        env.step(a)
    with pytest.raises(ValueError, match="shape"):
        env.step(a[:-1])


def test_uav_stays_in_area_and_moves_5m():
    env = make_env("small", uav__start="center")
    env.reset(seed=0)
    a = np.asarray(env.sim.params.actions.noop).copy()
    a[0] = 1  # +x
    before = env.sim.state.uav_xy_m.copy()
    _, _, _, _, info = env.step(a)
    np.testing.assert_allclose(info["uav_position_m"][:2] - before[0], [5.0, 0.0])
    for _ in range(100):
        _, _, _, trunc, info = env.step(a)
        if trunc:
            break
    assert info["uav_position_m"][0] <= env.scenario.area.x_max_m


def test_power_budget_never_exceeded():
    env = make_env("paper-default")
    env.reset(seed=0)
    lay = env.sim.params.actions
    a = np.asarray(lay.noop).copy()
    a[lay.power_slice] = 2  # everyone asks for more, every slot
    p_max = env.scenario.access.max_tx_power_w
    for _ in range(30):
        _, _, _, _, info = env.step(a)
        assert info["tx_power_w"] <= p_max * (1 + 1e-12)
    assert info["tx_power_w"] == pytest.approx(p_max)


def test_static_uav_has_single_move_and_hover_energy():
    env = make_env("paper-default", uav__mobility="static")
    assert env.action_space.nvec[0] == 1
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.asarray(env.sim.params.actions.noop))
    # Zeng et al. 2019, Table I: hovering power P0 + Pi = 79.86 + 88.63 W
    assert info["propulsion_power_w"] == pytest.approx(168.49, abs=0.05)


def test_no_ris_observation_has_no_phases():
    with_ris = make_env("paper-default")
    without = make_env("paper-default", ris__mode="none")
    assert with_ris.observation_space.shape[0] - without.observation_space.shape[0] == 24


def test_stay_action_is_noop_move():
    env = make_env("paper-default")
    assert env.sim.params.actions.noop[0] == MOVE_STAY
