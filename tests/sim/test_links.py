"""The fused links of a slot (physics.links) against the link-by-link composition of the
physics functions they replace: TR 36.777 UMi-AV path loss (seed eq. (1)), C0 d^-alpha
RIS links (Wu & Zhang 2019), half-wavelength ULA/UPA responses, the Rician weights
sqrt(K/(K+1)), sqrt(1/(K+1)) (seed eq. (4)) and the radio-map slab test."""

import numpy as np
import pytest
from uavris_common.config import load_scenario

from uavris_sim.physics import arrays, links, pathloss, radiomap
from uavris_sim.world import SPEED_OF_LIGHT_MPS, WorldParams

B, K, M, N = 48, 4, 4, 24


def _params(**overrides):
    return WorldParams.from_scenario(load_scenario("paper-default", overrides or None))


def _reference(params, uav_xy, user_xy):
    """(h_direct, H_uav_ris, h_ris_user, los_uu, los_ur, los_ru) LoS parts, complex128."""
    s = params.scenario
    h, hu = params.altitude_m, s.users.height_m
    lam = SPEED_OF_LIGHT_MPS / (s.channel.carrier_ghz * 1e9)
    uav3 = np.c_[uav_xy, np.full(B, h)]
    users3 = np.concatenate([user_xy, np.full((B, K, 1), hu)], axis=2)
    ris3 = params.ris_position_m
    bm = params.buildings
    blocked = lambda a, b: radiomap.segments_blocked(a, b, bm)  # noqa: E731
    prop = lambda d: np.exp(-2j * np.pi * d / lam)  # noqa: E731
    w_los = lambda k_db: np.sqrt(10 ** (k_db / 10) / (10 ** (k_db / 10) + 1))  # noqa: E731

    rel = users3 - uav3[:, None, :]
    d = np.linalg.norm(rel, axis=2)
    los_uu = ~blocked(np.broadcast_to(uav3[:, None, :], users3.shape), users3)
    pl = pathloss.pathloss_umi_av_db(d, h, s.channel.carrier_ghz, los_uu)
    amp = 10 ** (-pl / 20) * np.where(los_uu, w_los(s.channel.direct_los_rician_k_db), 0.0)
    ula = arrays.ula_response(rel[..., 0] / d, M).astype(np.complex128)
    h_direct = amp[..., None] * np.conj(ula) * prop(d)[..., None]

    rel_ur = ris3 - uav3
    d_ur = np.linalg.norm(rel_ur, axis=1)
    los_ur = ~blocked(uav3, np.broadcast_to(ris3, uav3.shape))
    c0 = s.channel.ris_c0_db
    blk = s.channel.blocked_ris_link_loss_db
    pl_ur = pathloss.pathloss_exponent_db(d_ur, c0, s.channel.uav_ris_exponent) + np.where(
        los_ur, 0.0, blk)
    to_uav = -rel_ur / d_ur[:, None]
    a_ris = arrays.upa_response(to_uav @ params.ris_axis_h, to_uav @ params.ris_axis_v,
                                s.ris.num_elements_h, s.ris.num_elements_v)
    a_uav = arrays.ula_response(rel_ur[:, 0] / d_ur, M)
    H = (10 ** (-pl_ur / 20) * prop(d_ur))[:, None, None] * (
        a_ris.astype(np.complex128)[:, :, None] * np.conj(a_uav)[:, None, :])

    rel_ru = users3 - ris3
    d_ru = np.linalg.norm(rel_ru, axis=2)
    in_front = rel_ru @ params.ris_normal > 0
    los_ru = ~blocked(np.broadcast_to(ris3, users3.shape), users3)
    pl_ru = pathloss.pathloss_exponent_db(d_ru, c0, s.channel.ris_user_exponent) + np.where(
        los_ru, 0.0, blk)
    amp_ru = 10 ** (-pl_ru / 20) * np.where(los_ru, w_los(s.channel.ris_user_rician_k_db), 0.0)
    unit = rel_ru / d_ru[..., None]
    a_ru = arrays.upa_response(unit @ params.ris_axis_h, unit @ params.ris_axis_v,
                               s.ris.num_elements_h, s.ris.num_elements_v)
    h_ru = (amp_ru * in_front * prop(d_ru))[..., None] * np.conj(a_ru)
    return h_direct, H, h_ru, los_uu, los_ur, los_ru & in_front


@pytest.mark.parametrize("seed", [0, 1])
def test_los_parts_match_the_link_by_link_composition(seed):
    params = _params()
    plan = params.plan.links
    rng = np.random.default_rng(seed)
    uav, users = rng.uniform(0, 500, (B, 2)), rng.uniform(0, 500, (B, K, 2))
    zero = [tuple(np.zeros((B, n), np.float32) for _ in range(3)) for n in plan.scatter_sizes]
    out = links.draw_links(plan, uav, users, zero, np.zeros((B, K)), None)
    ref = _reference(params, uav, users)
    h_direct, H, h_ru = ref[:3]
    # complex64 channels; phases are reduced in float64 before the float32 sin/cos
    close = lambda got, want: np.testing.assert_allclose(  # noqa: E731
        got, want, rtol=2e-6, atol=1e-7 * np.abs(want).max())
    close(out.h_direct, h_direct)
    close(out.h_ris_user, h_ru)
    # the UAV-RIS link is pure LoS (K = inf): kept as its rank-one factors
    assert out.H_uav_ris is None
    close(out.ris_response[:, :, None] * out.uav_factor[:, None, :], H)
    np.testing.assert_array_equal(out.los_uav_user, ref[3])
    np.testing.assert_array_equal(out.los_uav_ris, ref[4])
    np.testing.assert_array_equal(out.los_ris_user, ref[5])
    assert 0.05 < out.los_uav_user.mean() < 0.95  # a real mix of LoS and blocked links


def test_scatter_is_scaled_by_the_rician_weight():
    # unit scatter (|z| = 1, arg 0) adds 10^(-PL/20) sqrt(1/(K+1)) to every entry: K = 0 for
    # a blocked link (Rayleigh), the LoS K-factor otherwise (seed eq. (4))
    params = _params()
    plan = params.plan.links
    rng = np.random.default_rng(5)
    uav, users = rng.uniform(0, 500, (B, 2)), rng.uniform(0, 500, (B, K, 2))
    zero = [tuple(np.zeros((B, n), np.float32) for _ in range(3)) for n in plan.scatter_sizes]
    unit = [(np.ones((B, n), np.float32), np.ones((B, n), np.float32),
             np.zeros((B, n), np.float32)) for n in plan.scatter_sizes]
    base = links.draw_links(plan, uav, users, zero, np.zeros((B, K)), None)
    plus = links.draw_links(plan, uav, users, unit, np.zeros((B, K)), None)
    s = params.scenario
    h = params.altitude_m
    rel = np.concatenate([users - uav[:, None], np.full((B, K, 1), s.users.height_m - h)], axis=2)
    d = np.linalg.norm(rel, axis=2)
    los = base.los_uav_user
    pl = pathloss.pathloss_umi_av_db(d, h, s.channel.carrier_ghz, los)
    k_lin = 10 ** (s.channel.direct_los_rician_k_db / 10)
    w = np.where(los, np.sqrt(1 / (k_lin + 1)), 1.0)
    np.testing.assert_allclose(plus.h_direct - base.h_direct,
                               np.broadcast_to((10 ** (-pl / 20) * w)[..., None], (B, K, M)),
                               rtol=2e-6)


def test_shadowing_shifts_the_direct_path_loss():
    # TR 36.777 Table B-2 shadow fading: sigma_LoS = max(5 exp(-0.01 h), 2) dB, NLoS 8 dB;
    # a +1 sigma draw lowers the amplitude by 10^(-sigma/20)
    params = _params()
    plan = params.plan.links
    rng = np.random.default_rng(6)
    uav, users = rng.uniform(0, 500, (B, 2)), rng.uniform(0, 500, (B, K, 2))
    zero = [tuple(np.zeros((B, n), np.float32) for _ in range(3)) for n in plan.scatter_sizes]
    base = links.draw_links(plan, uav, users, zero, np.zeros((B, K)), None)
    shifted = links.draw_links(plan, uav, users, zero, np.ones((B, K)), None)
    sigma = np.where(base.los_uav_user, max(5 * np.exp(-0.01 * params.altitude_m), 2.0), 8.0)
    ratio = np.abs(shifted.h_direct[..., 0]) / np.maximum(np.abs(base.h_direct[..., 0]), 1e-30)
    los = base.los_uav_user  # NLoS links have no LoS part (K = 0)
    np.testing.assert_allclose(ratio[los], 10 ** (-sigma[los] / 20), rtol=1e-5)


def test_finite_uav_ris_k_keeps_the_full_matrix():
    # K_UR = 10 dB: H_uav_ris = sqrt(K/(K+1)) (LoS outer product) + scatter; no factors
    params = _params(channel__uav_ris_rician_k_db=10.0)
    plan = params.plan.links
    assert plan.scatter_sizes == (K * M, N * M, K * N)
    rng = np.random.default_rng(7)
    uav, users = rng.uniform(0, 500, (B, 2)), rng.uniform(0, 500, (B, K, 2))
    zero = [tuple(np.zeros((B, n), np.float32) for _ in range(3)) for n in plan.scatter_sizes]
    out = links.draw_links(plan, uav, users, zero, np.zeros((B, K)), None)
    H = _reference(params, uav, users)[1] * np.sqrt(10.0 / 11.0)
    assert out.ris_response is None and out.uav_factor is None
    np.testing.assert_allclose(out.H_uav_ris, H, rtol=2e-6, atol=1e-7 * np.abs(H).max())


def test_rank_one_combined_channel_equals_the_matrix_product():
    # eq. (8): h_k^H = h_d^H + (h_S^H Theta) H_US; with H_US = a b^T the product is
    # ((h_S^H Theta) . a) b^T, which the world uses; check against the full matrix product
    from uavris_sim.physics import ris
    from uavris_sim.physics.rng import BatchRng
    from uavris_sim.world import combined, draw_channels

    params = _params()
    rng = np.random.default_rng(8)
    uav, users = rng.uniform(0, 500, (B, 2)), rng.uniform(0, 500, (B, K, 2))
    ch = draw_channels(uav, users, params, BatchRng.from_seeds(np.arange(B)))
    idx = rng.integers(0, params.scenario.ris.phase_levels, (B, N))
    phi = ris.reflection_coefficients(ris.phase_from_index(idx, params.scenario.ris.phase_levels))
    full = ris.combined_channel(ch.h_direct, ch.h_ris_user, ch.H_uav_ris, phi)
    got = combined(ch, idx, params)
    np.testing.assert_allclose(got, full, rtol=1e-5, atol=1e-6 * np.abs(full).max())


@pytest.mark.parametrize("b", [1, 9, 700])  # 700: every group takes the radio-map lookups
@pytest.mark.parametrize("overrides", [{}, {"channel": {"mode": "3gpp"}},
                                       {"channel": {"uav_ris_rician_k_db": 10.0}}])
def test_ris_user_links_drawn_ahead_give_the_same_channels(b, overrides):
    # The simulator draws the RIS->user links before the UAV's move is known
    # (draw_ris_user_t) and then the UAV's links alone: bit for bit what one pass gives.
    p = _params(**overrides).plan.links
    rng = np.random.default_rng(b)
    uav = rng.uniform(-200, 200, size=(2, b))
    user = rng.uniform(-200, 200, size=(2, p.num_users, b))
    scatter = [tuple(rng.random((n, b), dtype=np.float32) for _ in range(3))
               for n in p.scatter_sizes]
    k = p.num_users
    shadow = rng.normal(size=(k, b)) if p.shadow_std_db is not None else None
    los_u = rng.random((k, b)) if p.los_model == "3gpp" else None
    one = links.draw_links_t(p, uav, user, scatter, shadow, los_u)
    ahead = links.draw_ris_user_t(p, user, scatter[-1])
    two = links.draw_links_t(p, uav, user, scatter, shadow, los_u, ris_user=ahead)
    for name in one._fields:
        x, y = getattr(one, name), getattr(two, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)
    assert not one.los.all() or p.los_model != "radiomap"  # the buildings block something
