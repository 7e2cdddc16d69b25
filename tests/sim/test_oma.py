"""OMA rates under ZF (eqs. (8)-(11)): hand-computed cases and monotonicity."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavris_sim.physics.oma import oma_rates_bps


def test_orthogonal_two_users_by_hand():
    # rows (2, 0) and (0, 3j): orthogonal, so g = ||h||^2 = (4, 9)
    Hh = np.array([[[2, 0], [0, 3j]]], np.complex64)
    out = oma_rates_bps(Hh, np.array([[0.5, 0.1]]), noise_w=0.1, bandwidth_hz=1e6)
    np.testing.assert_allclose(out.gain, [[4.0, 9.0]], rtol=1e-6)
    # SINR = p g / sigma^2 = (0.5*4/0.1, 0.1*9/0.1) = (20, 9)
    np.testing.assert_allclose(out.sinr, [[20.0, 9.0]], rtol=1e-6)
    np.testing.assert_allclose(out.rate_bps, [[1e6 * np.log2(21), 1e6 * np.log2(10)]], rtol=1e-6)


def test_non_orthogonal_by_hand():
    # rows (1,0), (1,1): g = (1/2, 1) (see test_precoding); p = 1, sigma^2 = 0.5 -> SINR (1, 2)
    Hh = np.array([[[1, 0], [1, 1]]], np.complex64)
    out = oma_rates_bps(Hh, np.ones((1, 2)), noise_w=0.5, bandwidth_hz=np.array([[1.0, 2.0]]))
    np.testing.assert_allclose(out.sinr, [[1.0, 2.0]], rtol=1e-6)
    np.testing.assert_allclose(out.rate_bps, [[1.0, 2 * np.log2(3)]], rtol=1e-6)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), factor=st.floats(1.0, 100.0))
def test_rate_monotone_in_power(seed, factor):
    rng = np.random.default_rng(seed)
    B, K, M = 8, 4, 4
    Hh = (rng.standard_normal((B, K, M)) + 1j * rng.standard_normal((B, K, M))).astype(np.complex64)
    p = rng.uniform(0, 1, (B, K))
    lo = oma_rates_bps(Hh, p, 1e-3, 1e6).rate_bps
    hi = oma_rates_bps(Hh, p * factor, 1e-3, 1e6).rate_bps
    assert np.all(hi >= lo)


def test_bad_input():
    Hh = np.ones((1, 2, 2), np.complex64)
    with pytest.raises(ValueError, match="noise_w"):
        oma_rates_bps(Hh, np.ones((1, 2)), 0.0, 1.0)
    with pytest.raises(ValueError, match="power_w"):
        oma_rates_bps(Hh, -np.ones((1, 2)), 1.0, 1.0)
    with pytest.raises(ValueError, match="M=1, L=2"):
        oma_rates_bps(np.ones((1, 2, 1), np.complex64), np.ones((1, 2)), 1.0, 1.0)
