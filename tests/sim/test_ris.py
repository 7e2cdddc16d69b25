"""RIS reflection (eqs. (7)-(8)) and closed-form coherent alignment (Wu & Zhang, TWC 2019)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavris_sim.physics.ris import (
    coherent_phases,
    combined_channel,
    mrt_aligned_phases,
    phase_from_index,
    quantise_phase_index,
    reflection_coefficients,
)


def _cn(rng, shape):
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(np.complex64)


def test_phase_grid_pi_over_10():
    theta = phase_from_index(np.array([[0, 1, 10, 19]]), 20)
    np.testing.assert_allclose(theta, [[0, np.pi / 10, np.pi, 19 * np.pi / 10]])
    with pytest.raises(ValueError, match="index"):
        phase_from_index(np.array([[20]]), 20)
    with pytest.raises(ValueError, match="num_levels"):
        phase_from_index(np.array([[0]]), 0)


def test_reflection_coefficients():
    phi = reflection_coefficients(np.array([[0.0, np.pi / 2]]), 0.5)
    assert phi.dtype == np.complex64
    np.testing.assert_allclose(phi, [[0.5, 0.5j]], atol=1e-7)
    with pytest.raises(ValueError, match="amplitude"):
        reflection_coefficients(np.zeros((1, 2)), 1.5)


def test_combined_channel_matches_diag_formula():
    rng = np.random.default_rng(3)
    B, K, M, N = 5, 4, 3, 7
    hd, hs, H = _cn(rng, (B, K, M)), _cn(rng, (B, K, N)), _cn(rng, (B, N, M))
    phi = reflection_coefficients(rng.uniform(0, 2 * np.pi, (B, N)), 1.0)
    out = combined_channel(hd, hs, H, phi)
    assert out.shape == (B, K, M) and out.dtype == np.complex64
    for b in range(B):  # eq. (8) literally, with Theta = diag(phi)
        ref = hd[b] + hs[b] @ np.diag(phi[b]) @ H[b]
        np.testing.assert_allclose(out[b], ref, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="shape mismatch"):
        combined_channel(hd, hs, H, phi[:, :-1])


def test_coherent_phases_add_magnitudes():
    rng = np.random.default_rng(4)
    B, N = 64, 24
    d = rng.standard_normal(B) + 1j * rng.standard_normal(B)
    c = rng.standard_normal((B, N)) + 1j * rng.standard_normal((B, N))
    theta = coherent_phases(d, c)
    assert theta.shape == (B, N) and np.all((theta >= 0) & (theta < 2 * np.pi))
    total = np.abs(d + np.sum(c * np.exp(1j * theta), axis=1))
    np.testing.assert_allclose(total, np.abs(d) + np.abs(c).sum(axis=1), rtol=1e-12)


@pytest.mark.parametrize("n", [4, 8, 16, 32])
def test_received_power_grows_as_n_squared(n):
    # zero direct link, single antenna, unit-modulus cascade terms:
    # |sum_n e^{j(psi_n + theta_n)}|^2 = N^2 when aligned (Wu & Zhang 2019, Sec. III)
    rng = np.random.default_rng(n)

    def power(num):
        B = 8
        hs = np.exp(1j * rng.uniform(0, 2 * np.pi, (B, 1, num))).astype(np.complex64)
        H = np.exp(1j * rng.uniform(0, 2 * np.pi, (B, num, 1))).astype(np.complex64)
        hd = np.zeros((B, 1, 1), np.complex64)
        theta = coherent_phases(np.zeros(B), hs[:, 0, :] * H[:, :, 0])
        h = combined_channel(hd, hs, H, reflection_coefficients(theta, 1.0))
        return np.abs(h[:, 0, 0].astype(np.complex128)) ** 2

    np.testing.assert_allclose(power(n) / power(1), n**2, rtol=1e-5)


@settings(max_examples=100, deadline=None)
@given(theta=st.floats(-20.0, 20.0), levels=st.integers(1, 64))
def test_quantisation_error_bound(theta, levels):
    idx = quantise_phase_index(np.array([theta]), levels)
    assert 0 <= idx[0] < levels
    err = np.angle(np.exp(1j * (theta - 2 * np.pi * idx[0] / levels)))  # wrapped difference
    assert abs(err) <= np.pi / levels + 1e-9


def test_mrt_aligned_phases_reach_the_rank_one_closed_form_maximum():
    # H = a b^T (pure-LoS UAV-RIS link): ||h_d + s b||^2 with s = sum_n h_s,n a_n phi_n is
    # at most ||h_d||^2 + S^2 ||b||^2 + 2 S |b h_d^H|, S = sum_n |h_s,n a_n|, reached when
    # every term is co-phased and s is aligned with conj(b h_d^H); no phase set beats it.
    rng = np.random.default_rng(5)
    B, M, N = 64, 4, 6
    hd, hs, a, b = (_cn(rng, s).astype(np.complex128) for s in ((B, M), (B, N), (B, N), (B, M)))
    H = a[:, :, None] * b[:, None, :]
    theta = mrt_aligned_phases(hd, hs, H)
    assert theta.shape == (B, N) and np.all((theta >= 0) & (theta < 2 * np.pi))

    def gain(th):
        row = hd + np.einsum("bn,bnm->bm", hs * np.exp(1j * th), H)
        return np.sum(np.abs(row) ** 2, axis=1)

    S = np.sum(np.abs(hs * a), axis=1)
    bound = (np.sum(np.abs(hd) ** 2, axis=1) + S ** 2 * np.sum(np.abs(b) ** 2, axis=1)
             + 2 * S * np.abs(np.sum(b * np.conj(hd), axis=1)))
    np.testing.assert_allclose(gain(theta), bound, rtol=1e-9)
    for _ in range(200):
        assert np.all(gain(rng.uniform(0, 2 * np.pi, (B, N))) <= bound * (1 + 1e-12))


def test_mrt_aligned_phases_bad_shapes():
    with pytest.raises(ValueError, match="H_uav_ris"):
        mrt_aligned_phases(np.ones((2, 4)), np.ones((2, 3)), np.ones((2, 4, 3)))
