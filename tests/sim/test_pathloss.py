"""Tests of physics.pathloss against 3GPP TR 36.777 Annex B (UMi-AV) and Wu & Zhang 2019."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from uavris_sim.physics.pathloss import (
    los_probability_umi_av,
    pathloss_exponent_db,
    pathloss_umi_av_db,
    shadow_fading_std_db,
)

heights = st.floats(min_value=22.51, max_value=300.0)
distances = st.floats(min_value=1.0, max_value=4000.0)


def test_los_probability_hand_computed_100m():
    # TR 36.777 Table B-1, UMi-AV, h = 100 m:
    # d1 = max(294.05*log10(100) - 432.94, 18) = 155.16 m; p1 = 233.98*2 - 0.95 = 467.01 m.
    d1, p1 = 294.05 * 2 - 432.94, 233.98 * 2 - 0.95
    assert d1 == pytest.approx(155.16)
    d2d = 300.0
    # bracket outside the exponential (the seed's eq. (2) misplaces it)
    expected = d1 / d2d + math.exp(-d2d / p1) * (1 - d1 / d2d)
    assert los_probability_umi_av(d2d, 100.0) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(0.7712, abs=1e-4)


def test_los_probability_is_one_inside_d1_and_at_zero():
    # h = 50 m: 294.05*log10(50) - 432.94 = 66.65 m -> d1 = 66.65 m.
    d1 = 294.05 * math.log10(50) - 432.94
    p = los_probability_umi_av(np.array([0.0, 10.0, d1 - 1e-9]), 50.0)
    np.testing.assert_array_equal(p, 1.0)
    # low heights: d1 = 18 m floor (294.05 log10 25 - 432.94 < 18)
    assert los_probability_umi_av(17.9, 25.0) == 1.0
    assert los_probability_umi_av(18.1, 25.0) < 1.0


@given(d2d=st.floats(min_value=0.0, max_value=4000.0), h=heights)
def test_los_probability_in_unit_interval(d2d, h):
    p = los_probability_umi_av(d2d, h)
    assert 0.0 <= p <= 1.0


@given(d=distances, dd=st.floats(min_value=0.0, max_value=1000.0), h=heights)
def test_los_probability_non_increasing_in_distance(d, dd, h):
    assert los_probability_umi_av(d + dd, h) <= los_probability_umi_av(d, h) + 1e-12


def test_pathloss_hand_computed():
    # TR 36.777 Table B-2 UMi-AV at h = 100 m, d3D = 200 m, fc = 2 GHz.
    los = 30.9 + (22.25 - 0.5 * 2) * math.log10(200) + 20 * math.log10(2)
    nlos = max(los, 32.4 + (43.2 - 7.6 * 2) * math.log10(200) + 20 * math.log10(2))
    out = pathloss_umi_av_db(np.array([200.0, 200.0]), 100.0, 2.0, np.array([True, False]))
    np.testing.assert_allclose(out, [los, nlos], rtol=1e-12)
    assert los == pytest.approx(85.82, abs=0.01)
    assert nlos == pytest.approx(102.85, abs=0.01)


def test_pathloss_broadcasts():
    d = np.linspace(100, 500, 6).reshape(2, 3)
    out = pathloss_umi_av_db(d, np.array([[50.0], [150.0]]), 2.0, True)
    assert out.shape == (2, 3) and out.dtype == np.float64


@given(d=distances, dd=st.floats(min_value=0.0, max_value=1000.0), h=heights,
       fc=st.floats(min_value=0.5, max_value=100.0), los=st.booleans())
def test_pathloss_monotone_in_distance(d, dd, h, fc, los):
    assert pathloss_umi_av_db(d + dd, h, fc, los) >= pathloss_umi_av_db(d, h, fc, los) - 1e-9


@given(d=distances, h=heights, fc=st.floats(min_value=0.5, max_value=100.0))
def test_nlos_never_below_los(d, h, fc):
    assert pathloss_umi_av_db(d, h, fc, False) >= pathloss_umi_av_db(d, h, fc, True)


def test_shadow_fading_std():
    # TR 36.777 Table B-2: LoS max(5 exp(-0.01 h), 2) dB (5e^-1 = 1.84 < 2 at 100 m), NLoS 8 dB.
    out = shadow_fading_std_db(np.array([50.0, 100.0, 200.0, 100.0]),
                               np.array([True, True, True, False]))
    np.testing.assert_allclose(out, [5 * math.exp(-0.5), 2.0, 2.0, 8.0])


def test_exponent_model():
    # Wu & Zhang 2019: C0 = -30 dB at 1 m, so at 1 m the loss is 30 dB; alpha = 2.2 at 100 m
    # gives 30 + 22*2 = 74 dB.
    assert pathloss_exponent_db(1.0, -30.0, 2.8) == pytest.approx(30.0)
    assert pathloss_exponent_db(100.0, -30.0, 2.2) == pytest.approx(74.0)
    np.testing.assert_allclose(pathloss_exponent_db(np.array([10.0, 1000.0]), exponent=3.5),
                               [65.0, 135.0])


@pytest.mark.parametrize("h", [22.5, 20.0, 300.01, float("nan")])
def test_height_out_of_range(h):
    with pytest.raises(ValueError, match="height_m"):
        los_probability_umi_av(100.0, h)
    with pytest.raises(ValueError, match="height_m"):
        pathloss_umi_av_db(150.0, h, 2.0, True)
    with pytest.raises(ValueError, match="height_m"):
        shadow_fading_std_db(h, True)


def test_height_300_is_valid():
    assert np.isfinite(pathloss_umi_av_db(400.0, 300.0, 2.0, False))


@pytest.mark.parametrize("d", [0.0, -1.0, float("inf")])
def test_bad_distances(d):
    with pytest.raises(ValueError, match="d3d_m"):
        pathloss_umi_av_db(d, 100.0, 2.0, True)
    with pytest.raises(ValueError, match="distance_m"):
        pathloss_exponent_db(d, -30.0, 2.0)
    if d < 0:
        with pytest.raises(ValueError, match="d2d_m"):
            los_probability_umi_av(d, 100.0)


def test_bad_carrier_and_exponent():
    with pytest.raises(ValueError, match="carrier_ghz"):
        pathloss_umi_av_db(100.0, 100.0, 0.0, True)
    with pytest.raises(ValueError, match="exponent"):
        pathloss_exponent_db(100.0, -30.0, 0.0)
