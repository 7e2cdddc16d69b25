"""NOMA with ZF across clusters (eqs. (12)-(21e), slips fixed): hand cases and invariants."""

import numpy as np
import pytest

from uavris_sim.physics.noma import noma_rates_bps, pair_strong_weak


def _one_cluster(h0, h1):
    return np.array([[[h0], [h1]]], np.complex64)


CL1 = np.array([[[0, 1]]])
P1 = np.array([[1.0, 4.0]])  # p_0 = 1, p_1 = 4; sigma^2 = 1, B_k = 1 Hz


def test_single_cluster_by_hand():
    # M = 1, so w = h_a^*/|h_a| and |h w|^2 = |h|^2. |h_0|^2 = 4, |h_1|^2 = 1.
    Hh = _one_cluster(2j, 1.0)
    # order 0: user 0 strong.
    #   gamma_a = p_0*4/1 = 4                     (eq. 19)
    #   gamma_b = p_1*1/(p_0*1 + 1) = 4/2 = 2     (eq. 20, fixed: p_a in the interference)
    #   gamma_{a->b} = p_1*4/(p_0*4 + 1) = 16/5 >= 2 -> SIC ok (eq. 21e)
    out = noma_rates_bps(Hh, P1, CL1, 1.0, 1.0, 0.0, strong_index=np.array([[0]]))
    np.testing.assert_allclose(out.sinr, [[4.0, 2.0]], rtol=1e-6)
    np.testing.assert_allclose(out.rate_bps, [[np.log2(5), np.log2(3)]], rtol=1e-6)
    assert out.sic_ok.tolist() == [[True]] and out.strong_index.tolist() == [[0]]
    # order 1: user 1 strong (the weaker channel).
    #   gamma_b (user 0) = p_0*4/(p_1*4 + 1) = 4/17
    #   gamma_{a->b} = p_0*1/(p_1*1 + 1) = 1/5 < 4/17 -> SIC fails
    #   so user 1 treats user 0 as noise: p_1*1/(p_0*1 + 1) = 2
    out = noma_rates_bps(Hh, P1, CL1, 1.0, 1.0, 0.0, strong_index=np.array([[1]]))
    np.testing.assert_allclose(out.sinr, [[4.0 / 17.0, 2.0]], rtol=1e-6)
    assert out.sic_ok.tolist() == [[False]]
    # dynamic: order 0 has more clusters with SIC ok
    out = noma_rates_bps(Hh, P1, CL1, 1.0, 1.0, 0.0)
    assert out.strong_index.tolist() == [[0]] and out.sic_ok.tolist() == [[True]]


def test_sic_condition_flips_when_channels_swap():
    Hh = np.concatenate([_one_cluster(2.0, 1.0), _one_cluster(1.0, 2.0)])
    cl = np.repeat(CL1, 2, axis=0)
    p = np.repeat(P1, 2, axis=0)
    fixed0 = noma_rates_bps(Hh, p, cl, 1.0, 1.0, 0.0, strong_index=np.zeros((2, 1), int))
    fixed1 = noma_rates_bps(Hh, p, cl, 1.0, 1.0, 0.0, strong_index=np.ones((2, 1), int))
    assert fixed0.sic_ok[:, 0].tolist() == [True, False]
    assert fixed1.sic_ok[:, 0].tolist() == [False, True]
    dyn = noma_rates_bps(Hh, p, cl, 1.0, 1.0, 0.0)
    assert dyn.strong_index[:, 0].tolist() == [0, 1]
    # swapped row, user 1 strong: gamma_a = p_1*4/1 = 16, gamma_b = p_0*1/(p_1*1 + 1) = 0.2
    np.testing.assert_allclose(dyn.sinr, [[4.0, 2.0], [0.2, 16.0]], rtol=1e-6)


def test_two_clusters_by_hand():
    # strong rows (1,0), (0,1) are orthogonal, so W = I and |h_b w_j|^2 = |h_b[j]|^2.
    Hh = np.array([[[1, 0], [0, 1], [0.5, 0.2], [0.1, 0.4]]], np.complex64)
    cl = np.array([[[0, 2], [1, 3]]])
    p = np.array([[1.0, 1.0, 3.0, 3.0]])  # cluster powers P_0 = P_1 = 4
    out = noma_rates_bps(Hh, p, cl, 0.1, 1.0, 0.0, strong_index=np.zeros((1, 2), int))
    # strong users: 1*1/0.1 = 10
    # user 2: 3*0.25/(1*0.25 + 4*0.04 + 0.1) = 0.75/0.51
    # user 3: 3*0.16/(1*0.16 + 4*0.01 + 0.1) = 0.48/0.30 = 1.6
    np.testing.assert_allclose(out.sinr, [[10.0, 10.0, 0.75 / 0.51, 1.6]], rtol=1e-5)
    # SIC: gamma_{a->b} = 3*1/(1*1 + 0.1) = 2.727 >= both weak SINRs
    assert out.sic_ok.tolist() == [[True, True]]


def _score(r, rmin):
    return (int(r.sic_ok.sum()), int((r.rate_bps >= rmin).sum()), float(r.rate_bps.sum()))


def test_dynamic_order_never_worse_than_fixed():
    rng = np.random.default_rng(5)
    B, K, M = 200, 4, 4
    Hh = (rng.standard_normal((B, K, M)) + 1j * rng.standard_normal((B, K, M))).astype(np.complex64)
    Hh *= rng.uniform(0.1, 3.0, (B, K, 1)).astype(np.float32)
    p = rng.uniform(0.0, 1.0, (B, K))
    cl = pair_strong_weak(np.sum(np.abs(Hh) ** 2, axis=2))
    rmin = 2.0
    dyn = noma_rates_bps(Hh, p, cl, 0.05, 1.0, rmin)
    fixed = [
        noma_rates_bps(Hh, p, cl, 0.05, 1.0, rmin, strong_index=np.tile([a, b], (B, 1)))
        for a in (0, 1)
        for b in (0, 1)
    ]
    for i in range(B):
        best = _score(type(dyn)(*(x[i] for x in dyn)), rmin)
        for f in fixed:
            s = _score(type(f)(*(x[i] for x in f)), rmin)
            assert best[:2] > s[:2] or (best[:2] == s[:2] and best[2] >= s[2] - 1e-9)
    # the dynamic result is one of the fixed ones, reproduced exactly
    # fixed[] is ordered (s0, s1) = (0,0), (0,1), (1,0), (1,1)
    for i in range(B):
        j = 2 * int(dyn.strong_index[i, 0]) + int(dyn.strong_index[i, 1])
        np.testing.assert_allclose(dyn.rate_bps[i], fixed[j].rate_bps[i])
        np.testing.assert_array_equal(dyn.sic_ok[i], fixed[j].sic_ok[i])


def test_ties_pick_lowest_combination():
    # identical users and powers: both orders score equally -> combination 0
    out = noma_rates_bps(_one_cluster(1.0, 1.0), np.ones((1, 2)), CL1, 1.0, 1.0, 0.0)
    assert out.strong_index.tolist() == [[0]]


def test_pair_strong_weak():
    cl = pair_strong_weak(np.array([[3.0, 1.0, 4.0, 2.0]]))
    assert cl.tolist() == [[[2, 1], [0, 3]]]
    with pytest.raises(ValueError, match="even"):
        pair_strong_weak(np.ones((1, 3)))


def test_bad_input():
    def call(Hh, clusters, **kw):
        K = Hh.shape[1]
        return noma_rates_bps(Hh, np.ones((1, K)), clusters, 1.0, 1.0, 0.0, **kw)

    with pytest.raises(ValueError, match="even"):
        call(np.ones((1, 3, 4), np.complex64), np.zeros((1, 1, 2), int))
    with pytest.raises(ValueError, match="M=1, L=2"):
        call(np.ones((1, 4, 1), np.complex64), np.array([[[0, 1], [2, 3]]]))
    with pytest.raises(ValueError, match="clusters"):
        call(np.ones((1, 2, 1), np.complex64), np.array([[[0, 0]]]))
    with pytest.raises(ValueError, match="strong_index"):
        call(_one_cluster(1, 1), CL1, strong_index=np.array([[2]]))


def test_two_clusters_match_explicit_zf_formulas():
    # non-orthogonal channels: eqs. (19)-(20) and (21e) evaluated with the explicit
    # unit-norm ZF beams on the strong rows (precoding.zf_precoder)
    from uavris_sim.physics.precoding import zf_precoder

    rng = np.random.default_rng(9)
    B, K, M = 64, 4, 3
    Hh = (rng.standard_normal((B, K, M)) + 1j * rng.standard_normal((B, K, M))).astype(np.complex64)
    p = rng.uniform(0.1, 1.0, (B, K))
    cl = np.tile([[0, 2], [1, 3]], (B, 1, 1))  # users 0, 1 strong
    s2 = 0.2
    out = noma_rates_bps(Hh, p, cl, s2, 1.0, 0.0, strong_index=np.zeros((B, 2), int))
    W = zf_precoder(Hh[:, :2]).astype(np.complex128)
    G = np.abs(Hh.astype(np.complex128) @ W) ** 2  # G[k, j] = |h_k w_j|^2
    P = p[:, :2] + p[:, 2:]
    for l, (a, b) in enumerate([(0, 2), (1, 3)]):
        j = 1 - l
        gamma_b = p[:, b] * G[:, b, l] / (p[:, a] * G[:, b, l] + P[:, j] * G[:, b, j] + s2)
        gamma_ab = p[:, b] * G[:, a, l] / (p[:, a] * G[:, a, l] + s2)
        ok = gamma_ab >= gamma_b
        sig_a = p[:, a] * G[:, a, l]
        gamma_a = np.where(ok, sig_a / s2, sig_a / (p[:, b] * G[:, a, l] + s2))
        np.testing.assert_allclose(out.sinr[:, b], gamma_b, rtol=1e-4)
        np.testing.assert_allclose(out.sinr[:, a], gamma_a, rtol=1e-4)
        np.testing.assert_array_equal(out.sic_ok[:, l], ok)
        np.testing.assert_allclose(G[:, a, j], 0.0, atol=1e-8)  # ZF: no inter-cluster leak at a


@pytest.mark.parametrize("K", [2, 4, 6])
@pytest.mark.parametrize("fixed", [False, True])
def test_rows_do_not_depend_on_the_batch(K, fixed):
    # Invariant: row i of a batch is computed exactly as a one-row call (the simulator's
    # batch-row == single-env guarantee rests on it), for every number of clusters.
    rng = np.random.default_rng(K + 10 * fixed)
    B, M = 9, 4
    Hh = (rng.standard_normal((B, K, M)) + 1j * rng.standard_normal((B, K, M))).astype(np.complex64)
    p = rng.uniform(0.0, 1.0, (B, K))
    cl = pair_strong_weak(np.sum(np.abs(Hh) ** 2, axis=2))
    s = rng.integers(0, 2, (B, K // 2)) if fixed else None
    whole = noma_rates_bps(Hh, p, cl, 0.05, 1.0, 1.0, strong_index=s)
    for i in range(B):
        one = noma_rates_bps(Hh[i : i + 1], p[i : i + 1], cl[i : i + 1], 0.05, 1.0, 1.0,
                             strong_index=None if s is None else s[i : i + 1])
        for a, b in zip(whole, one):
            np.testing.assert_array_equal(a[i], b[0])


def test_three_clusters_match_explicit_zf_formulas():
    # L = 3 (general path): eqs. (19)-(20) with explicit unit-norm ZF beams on the strong rows
    from uavris_sim.physics.precoding import zf_precoder

    rng = np.random.default_rng(4)
    B, K, M = 32, 6, 4
    Hh = (rng.standard_normal((B, K, M)) + 1j * rng.standard_normal((B, K, M))).astype(np.complex64)
    p = rng.uniform(0.1, 1.0, (B, K))
    cl = np.tile([[0, 3], [1, 4], [2, 5]], (B, 1, 1))  # users 0, 1, 2 strong
    s2 = 0.2
    out = noma_rates_bps(Hh, p, cl, s2, 1.0, 0.0, strong_index=np.zeros((B, 3), int))
    W = zf_precoder(Hh[:, :3]).astype(np.complex128)
    G = np.abs(Hh.astype(np.complex128) @ W) ** 2  # G[k, j] = |h_k w_j|^2
    P = p[:, :3] + p[:, 3:]
    for l in range(3):
        a, b = l, l + 3
        others = [j for j in range(3) if j != l]
        inter = sum(P[:, j] * G[:, b, j] for j in others)
        gamma_b = p[:, b] * G[:, b, l] / (p[:, a] * G[:, b, l] + inter + s2)
        np.testing.assert_allclose(out.sinr[:, b], gamma_b, rtol=1e-4)


@pytest.mark.parametrize("fixed", [False, True])
def test_batch_innermost_entry_matches_the_checked_kernel(fixed):
    # noma_rates_t forms the Gram matrix along the batch; same decoding orders and SIC flags
    # as noma_rates_bps, rates to complex64-input rounding
    from uavris_sim.physics.noma import noma_rates_t

    rng = np.random.default_rng(21)
    b, k, m = 257, 4, 4
    H = ((rng.standard_normal((b, k, m)) + 1j * rng.standard_normal((b, k, m))) * 1e-5).astype(
        np.complex64)
    H[3, 1] = H[3, 0]  # a rank-deficient row
    H[4] = 0.0  # an all-zero row
    p = rng.uniform(0, 1, (b, k))
    clusters = np.stack([pair_strong_weak(rng.uniform(0, 1, (1, k)))[0] for _ in range(b)])
    strong = rng.integers(0, 2, (b, 2)) if fixed else None
    want = noma_rates_bps(H, p, clusters, 1e-13, 1e6, 1e6, strong)
    got = noma_rates_t(np.ascontiguousarray(np.moveaxis(H, 0, -1)), p, clusters, 1e-13, 1e6, 1e6,
                       strong)
    assert np.isfinite(got.rate_bps).all() and np.isfinite(want.rate_bps).all()
    np.testing.assert_array_equal(got.rate_bps[4], 0.0)  # nothing to serve
    np.testing.assert_array_equal(got.strong_index, want.strong_index)
    np.testing.assert_array_equal(got.sic_ok, want.sic_ok)
    np.testing.assert_allclose(got.rate_bps, want.rate_bps, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(got.sinr, want.sinr, rtol=1e-5, atol=1e-12)
    # each row's numbers do not depend on the batch
    one = noma_rates_t(np.ascontiguousarray(np.moveaxis(H[7:8], 0, -1)), p[7:8], clusters[7:8],
                       1e-13, 1e6, 1e6, None if strong is None else strong[7:8])
    np.testing.assert_array_equal(one.rate_bps[0], got.rate_bps[7])
