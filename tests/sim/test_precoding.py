"""Zero-forcing precoding (eqs. (9)-(10), (15)-(16), (21f)); closed forms and invariants."""

import numpy as np
import pytest

from uavris_sim.physics.precoding import (
    gram_matrix,
    zf_cross_gain,
    zf_effective_gain,
    zf_from_gram,
    zf_precoder,
)


def _cn(rng, shape):
    return ((rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2)).astype(
        np.complex64
    )


def test_zf_property_and_gain():
    rng = np.random.default_rng(0)
    B, L, M = 32, 3, 5
    Hh = _cn(rng, (B, L, M))
    W = zf_precoder(Hh)
    g = zf_effective_gain(Hh)
    assert W.shape == (B, M, L) and W.dtype == np.complex64 and g.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(W, axis=1), 1.0, rtol=1e-5)
    R = (Hh.astype(np.complex128) @ W.astype(np.complex128))
    off = R * (1 - np.eye(L))
    assert np.max(np.abs(off)) < 1e-5
    np.testing.assert_allclose(np.abs(np.diagonal(R, axis1=1, axis2=2)) ** 2, g, rtol=1e-5)
    # g_l = 1/[(Hh Hh^H)^-1]_ll, inverse computed here independently
    H128 = Hh.astype(np.complex128)
    inv = np.linalg.inv(H128 @ np.conj(np.swapaxes(H128, 1, 2)))
    np.testing.assert_allclose(g, 1.0 / np.real(np.diagonal(inv, axis1=1, axis2=2)), rtol=1e-9)


def test_radiated_power_matches_paper_trace():
    # paper eq. (21f): radiated power tr(P' (H^H H)^-1) with p' = p g equals sum p
    rng = np.random.default_rng(1)
    B, L, M = 16, 4, 4
    Hh = _cn(rng, (B, L, M))
    p = rng.uniform(0.01, 1.0, (B, L))
    g = zf_effective_gain(Hh)
    H128 = Hh.astype(np.complex128)
    inv = np.linalg.inv(H128 @ np.conj(np.swapaxes(H128, 1, 2)))
    trace = np.real(np.einsum("bl,bll->b", p * g, inv))
    np.testing.assert_allclose(trace, p.sum(axis=1), rtol=1e-8)
    # and the transmit covariance of x = sum sqrt(p_l) w_l s_l has trace sum p
    W = zf_precoder(Hh).astype(np.complex128)
    radiated = np.sum(p[:, None, :] * np.abs(W) ** 2, axis=(1, 2))
    np.testing.assert_allclose(radiated, p.sum(1), rtol=1e-5)


def test_single_antenna_single_user():
    h = np.array([[[3 - 4j]]], np.complex64)
    np.testing.assert_allclose(zf_effective_gain(h), [[25.0]], rtol=1e-6)
    np.testing.assert_allclose(np.abs(zf_precoder(h)), [[[1.0]]], rtol=1e-6)


def test_hand_two_user():
    # rows (1,0) and (1,1): Gram [[1,1],[1,2]], inverse [[2,-1],[-1,1]] -> g = (1/2, 1)
    Hh = np.array([[[1, 0], [1, 1]]], np.complex64)
    np.testing.assert_allclose(zf_effective_gain(Hh), [[0.5, 1.0]], rtol=1e-6)


def test_rank_deficient_gives_zero_not_nan():
    h0 = np.array([1 + 1j, 2, 0, 1j])
    h2 = np.array([0, 1, 1, 0])
    Hh = np.stack([h0, h0, h2])[None].astype(np.complex64)  # users 0 and 1 identical
    g = zf_effective_gain(Hh)
    W = zf_precoder(Hh)
    assert np.all(np.isfinite(g)) and np.all(np.isfinite(W))
    np.testing.assert_array_equal(g[0, :2], 0.0)
    np.testing.assert_array_equal(W[0, :, :2], 0.0)
    # user 2 keeps the squared distance of h2 to span{h0}
    proj = h2 - (np.vdot(h0, h2) / np.vdot(h0, h0)) * h0
    np.testing.assert_allclose(g[0, 2], np.vdot(proj, proj).real, rtol=1e-6)
    # an all-zero row is unservable too
    g0 = zf_effective_gain(np.zeros((1, 2, 3), np.complex64))
    np.testing.assert_array_equal(g0, 0.0)


def test_needs_m_at_least_l():
    with pytest.raises(ValueError, match=r"M=2, L=3"):
        zf_precoder(np.ones((1, 3, 2), np.complex64))


def test_cross_gain_matches_explicit_beams():
    # the W-free path used by NOMA equals |Q @ W|^2 with the explicit unit-norm W
    rng = np.random.default_rng(2)
    B, L, P, M = 16, 2, 3, 4
    Hh, Q = _cn(rng, (B, L, M)), _cn(rng, (B, P, M))
    W = zf_precoder(Hh).astype(np.complex128)
    ref = np.abs(Q.astype(np.complex128) @ W) ** 2
    gram_inv, gain = zf_from_gram(gram_matrix(Hh))
    cross = gram_matrix(np.concatenate([Q, Hh], axis=1))[:, :P, P:]  # Q Hh^H
    np.testing.assert_allclose(zf_cross_gain(gram_inv, gain, cross), ref, rtol=1e-5, atol=1e-9)
