"""Steering vectors: closed forms of the half-wavelength ULA/UPA (Wu & Zhang, TWC 2019)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavris_sim.physics.arrays import direction_cosines, ula_response, upa_response


@settings(max_examples=50, deadline=None)
@given(cos=st.floats(-1.0, 1.0), m=st.integers(1, 64))
def test_ula_unit_modulus_and_norm(cos, m):
    a = ula_response(np.array([cos, -cos]), m)
    assert a.shape == (2, m) and a.dtype == np.complex64
    np.testing.assert_allclose(np.abs(a), 1.0, rtol=1e-6)
    # a^H a = M
    np.testing.assert_allclose(np.einsum("bm,bm->b", a.conj(), a).real, m, rtol=1e-5)


def test_ula_broadside_all_ones():
    np.testing.assert_array_equal(ula_response(np.zeros(3), 8), np.ones((3, 8), np.complex64))


def test_ula_closed_form():
    # cos = 1/2: phases 0, pi/2, pi -> 1, j, -1
    a = ula_response(np.array([0.5]), 3)[0]
    np.testing.assert_allclose(a, [1, 1j, -1], atol=1e-6)


def test_upa_row_major_kron():
    ch, cv = np.array([0.3, -0.8]), np.array([0.6, 0.1])
    a = upa_response(ch, cv, 3, 4)
    assert a.shape == (2, 12) and a.dtype == np.complex64
    ih, iv = 2, 1
    expected = np.exp(1j * np.pi * (ih * ch + iv * cv))
    np.testing.assert_allclose(a[:, ih * 4 + iv], expected, atol=1e-6)
    np.testing.assert_allclose(np.abs(a), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(upa_response(0.0 * ch, 0.0 * cv, 3, 4), np.ones((2, 12)))


def test_direction_cosines():
    from_m = np.zeros((2, 3))
    to_m = np.array([[5.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    ch, cv = direction_cosines(from_m, to_m, np.array([1.0, 0, 0]), np.array([0, 2.0, 0]))
    np.testing.assert_allclose(ch, [1.0, 2**-0.5])
    np.testing.assert_allclose(cv, [0.0, 2**-0.5])


def test_bad_input():
    with pytest.raises(ValueError, match="num_elements"):
        ula_response(np.zeros(2), 0)
    with pytest.raises(ValueError, match="cos_angle"):
        ula_response(np.array([1.5]), 4)
    with pytest.raises(ValueError, match="from_m"):
        direction_cosines(np.zeros((1, 3)), np.zeros((1, 3)), np.eye(3)[0], np.eye(3)[1])
    with pytest.raises(ValueError, match="axis_v"):
        direction_cosines(np.zeros((1, 3)), np.ones((1, 3)), np.eye(3)[0], np.zeros(3))
