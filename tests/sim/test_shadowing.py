"""Spatially correlated shadowing (Gudmundson's exp(-d / d_corr) along the paths)."""

import numpy as np
import pytest
from uavris_common.config import load_scenario
from uavris_sim import BatchedSim
from uavris_sim.physics.pathloss import pathloss_umi_av_db
from uavris_sim.physics.rng import BatchRng
from uavris_sim.physics.shadowing import correlated_shadow, shadow_correlation
from uavris_sim.world import WorldParams, draw_channels

MOVE_PLUS_X = 1  # layout.MOVE_NAMES index of "+x"


def _flight(b, slots, decorrelation_m, seed=3, **extra):
    """Shadowing state per slot (slots + 1, B, K): users standing, the UAV flying +x
    at 5 m per slot from the centre (250 -> 250 + 5 slots, never at the wall)."""
    sim = BatchedSim("paper-3gpp", b, **{
        "ris.mode": "none", "users.speed_mps": 0.0, "uav.start": "center",
        "channel.shadowing_decorrelation_m": decorrelation_m, **extra})
    sim.reset(seed)
    zs = [sim.state.shadow_normal.copy()]
    act = np.tile(np.asarray(sim.params.actions.noop), (b, 1))
    act[:, 0] = MOVE_PLUS_X
    for _ in range(slots):
        sim.step(act)
        zs.append(sim.state.shadow_normal.copy())
    return np.stack(zs), sim


def _corr(x, y):
    x, y = x.ravel(), y.ravel()
    return float(np.corrcoef(x, y)[0, 1])


def test_autocorrelation_at_lag_d_is_exp_minus_d_over_dcorr():
    # 3000 rows x 4 users = 12000 independent pairs per lag: the standard error of a
    # correlation estimate is <= 1/sqrt(12000) = 0.009; tolerance 0.04 (> 4 SE)
    d_corr, step_m = 10.0, 5.0
    zs, _ = _flight(3000, 6, d_corr)
    t0 = 1
    for lag in (1, 2, 3, 4):
        expected = np.exp(-lag * step_m / d_corr)
        assert _corr(zs[t0], zs[t0 + lag]) == pytest.approx(expected, abs=0.04), lag


def test_autocorrelation_follows_the_decorrelation_distance():
    # the same path with d_corr = 25 m: lag 2 (10 m) correlates exp(-0.4) = 0.67
    zs, _ = _flight(3000, 3, 25.0)
    assert _corr(zs[1], zs[3]) == pytest.approx(np.exp(-10.0 / 25.0), abs=0.04)


def test_marginal_is_unit_normal_at_every_slot():
    zs, _ = _flight(3000, 8, 10.0)
    for t in (0, 4, 8):  # N = 12000: SE of the std ~ 0.0065, of the mean ~ 0.009
        assert np.std(zs[t]) == pytest.approx(1.0, abs=0.03)
        assert np.mean(zs[t]) == pytest.approx(0.0, abs=0.04)


def test_zero_decorrelation_is_iid():
    zs, _ = _flight(3000, 2, 0.0)
    assert abs(_corr(zs[0], zs[1])) < 0.04
    assert abs(_corr(zs[1], zs[2])) < 0.04


def test_standing_still_keeps_the_shadowing():
    # hovering UAV, standing users: nothing moved, so rho = 1 and the shadow stays
    sim = BatchedSim("paper-3gpp", 16, **{"ris.mode": "none", "users.speed_mps": 0.0})
    sim.reset(1)
    z0 = sim.state.shadow_normal.copy()
    for _ in range(5):
        sim.step(np.tile(np.asarray(sim.params.actions.noop), (16, 1)))
    np.testing.assert_array_equal(sim.state.shadow_normal, z0)


def test_user_motion_decorrelates_too():
    # hovering UAV, users walking 1 m/s (speed x U(0.5, 1.5)): per-slot correlation
    # exp(-v / 10) lies in [exp(-0.15), exp(-0.05)] = [0.86, 0.95]
    sim = BatchedSim("paper-3gpp", 3000, **{"ris.mode": "none", "users.turn_std_rad": 0.0})
    sim.reset(2)
    z0 = sim.state.shadow_normal.copy()
    sim.step(np.tile(np.asarray(sim.params.actions.noop), (3000, 1)))
    v = sim.state.user_speed_mps
    expected = np.mean(np.exp(-v * 1.0 / 10.0))  # E[z0 z1] = E[rho]
    assert np.mean(z0 * sim.state.shadow_normal) == pytest.approx(expected, abs=0.04)


def test_rows_are_independent_and_deterministic():
    zs_a, _ = _flight(2000, 3, 10.0, seed=5)
    zs_b, _ = _flight(2000, 3, 10.0, seed=5)
    np.testing.assert_array_equal(zs_a, zs_b)
    # different rows are uncorrelated (the two halves of the batch, every slot)
    for t in range(4):
        assert abs(_corr(zs_a[t, :1000], zs_a[t, 1000:])) < 0.05
    # row i of the batch is the one-row run with seed + i
    for i in (0, 7, 1999):
        zs_i, _ = _flight(1, 3, 10.0, seed=5 + i)
        np.testing.assert_array_equal(zs_a[:, i], zs_i[:, 0])


def test_channel_uses_sigma_times_the_state():
    # all-LoS open area, Rician K -> infinity: |h_k|^2 / M = 10^(-(PL + sigma z) / 10)
    sc = load_scenario("paper-default", {
        "ris.mode": "none", "buildings.source": "none", "channel.direct_los_rician_k_db": 90.0,
        "channel.shadowing_decorrelation_m": 10.0})
    p = WorldParams.from_scenario(sc)
    b, k, m = 64, 4, sc.uav.num_antennas
    gen = np.random.default_rng(0)
    uav = gen.uniform(0, 500, (b, 2))
    users = gen.uniform(0, 500, (b, k, 2))
    z = gen.standard_normal((b, k))
    ch = draw_channels(uav, users, p, BatchRng.from_seeds(np.arange(b)), shadow_normal=z)
    gain_db = 10 * np.log10(np.sum(np.abs(ch.h_direct) ** 2, axis=2) / m)
    d3 = np.sqrt(np.sum((users - uav[:, None]) ** 2, axis=2)
                 + (sc.uav.altitude_m - sc.users.height_m) ** 2)
    pl = pathloss_umi_av_db(d3, sc.uav.altitude_m, sc.channel.carrier_ghz, True)
    sigma_los = max(5 * np.exp(-0.01 * 100.0), 2.0)  # TR 36.777 Table B-2 at h = 100 m
    np.testing.assert_allclose(-gain_db - pl, sigma_los * z, atol=0.01)


def test_ar1_step_closed_form():
    prev, n = np.array([1.0, -2.0]), np.array([0.5, 0.5])
    rho = np.exp(-np.array([3.0, 0.0]) / 6.0)
    out = correlated_shadow(prev, n, [3.0, 0.0], 6.0)
    np.testing.assert_allclose(out, rho * prev + np.sqrt(1 - rho**2) * n)
    np.testing.assert_array_equal(correlated_shadow(prev, n, [3.0, 0.0], 0.0), n)
    np.testing.assert_array_equal(correlated_shadow(None, n, [3.0, 0.0], 6.0), n)
    assert shadow_correlation(np.array([0.0]), 0.0)[0] == 0.0
    with pytest.raises(ValueError, match="decorrelation_m"):
        correlated_shadow(prev, n, [1.0, 1.0], -1.0)


def test_config_rejects_negative_decorrelation():
    from uavris_common.config import ScenarioError
    with pytest.raises(ScenarioError, match="channel.shadowing_decorrelation_m"):
        load_scenario("paper-default", {"channel.shadowing_decorrelation_m": -5})
