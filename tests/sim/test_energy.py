"""Tests of physics.energy against Zeng, Xu, Zhang, IEEE TWC 18(4) 2019 (eq. (12), Table I)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from uavris_sim.physics.energy import (
    ZENG_TABLE_I,
    RotaryWingParams,
    hover_power_w,
    max_range_speed_mps,
    min_power_speed_mps,
    rotary_wing_power_w,
    slot_energy_j,
)

# Zeng Table I: W = 20 N, rho = 1.225, R = 0.4, A = 0.503, Omega = 300, Utip = 120,
# s = 0.05, d0 = 0.6, k = 0.1, delta = 0.012, v0 = 4.03.
# Zeng eq. (12): P0 = delta/8 rho s A Omega^3 R^3
P0 = 0.012 / 8 * 1.225 * 0.05 * 0.503 * 300**3 * 0.4**3
PI = 1.1 * 20**1.5 / math.sqrt(2 * 1.225 * 0.503)  # (1 + k) W^1.5 / sqrt(2 rho A)


def zeng_eq12(v):
    """Zeng eq. (12) written out by hand."""
    return (
        P0 * (1 + 3 * v**2 / 120**2)
        + PI * math.sqrt(math.sqrt(1 + v**4 / (4 * 4.03**4)) - v**2 / (2 * 4.03**2))
        + 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * v**3
    )


def seed_eq5(v):
    """The seed's eq. (5) as printed: no outer square root on the induced term."""
    return (
        P0 * (1 + 3 * v**2 / 120**2)
        + PI * (math.sqrt(1 + v**4 / (4 * 4.03**4)) - v**2 / (2 * 4.03**2))
        + 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * v**3
    )


def test_table_i_defaults():
    p = ZENG_TABLE_I
    assert (p.weight_n, p.air_density_kg_m3, p.rotor_radius_m, p.rotor_disc_area_m2) == (
        20.0, 1.225, 0.4, 0.503)
    assert (p.blade_angular_velocity_rad_s, p.tip_speed_mps, p.rotor_solidity) == (
        300.0, 120.0, 0.05)
    assert (p.fuselage_drag_ratio, p.induced_power_correction, p.profile_drag_coefficient) == (
        0.6, 0.1, 0.012)
    assert p.mean_induced_velocity_hover_mps == 4.03
    assert (p.num_blades, p.blade_chord_m, p.fuselage_flat_plate_area_m2) == (4, 0.0157, 0.0151)
    # Table I consistency: d0 = S_FP / (s A), s = b c / (pi R), v0 = sqrt(W / (2 rho A)).
    assert 0.0151 / (0.05 * 0.503) == pytest.approx(0.6, abs=0.005)
    assert 4 * 0.0157 / (math.pi * 0.4) == pytest.approx(0.05, abs=0.0005)
    assert math.sqrt(20 / (2 * 1.225 * 0.503)) == pytest.approx(4.03, abs=0.005)


def test_hover_powers_match_zeng_text():
    # Zeng Sec. II: P0 = 79.86 W, Pi = 88.63 W.
    assert ZENG_TABLE_I.blade_profile_power_w == pytest.approx(79.86, abs=0.005)
    assert ZENG_TABLE_I.induced_power_w == pytest.approx(88.63, abs=0.005)
    assert hover_power_w() == pytest.approx(168.49, abs=0.01)
    assert rotary_wing_power_w(0.0) == pytest.approx(P0 + PI, rel=1e-12)
    assert rotary_wing_power_w(0.0, variant="paper_eq5") == pytest.approx(P0 + PI, rel=1e-12)


@pytest.mark.parametrize("v", [1.0, 5.0, 10.2, 18.3, 30.0])
def test_power_matches_hand_formulas(v):
    assert rotary_wing_power_w(v) == pytest.approx(zeng_eq12(v), rel=1e-12)
    assert rotary_wing_power_w(v, variant="paper_eq5") == pytest.approx(seed_eq5(v), rel=1e-12)


def test_power_at_5mps():
    # PAPER_NOTES: Zeng's model gives 143.6 W at 5 m/s (below the 168.5 W hover power).
    assert rotary_wing_power_w(5.0) == pytest.approx(143.6, abs=0.05)
    assert rotary_wing_power_w(5.0) < hover_power_w()


def test_vectorised():
    v = np.array([[0.0, 5.0], [10.0, 20.0]])
    out = rotary_wing_power_w(v)
    assert out.shape == (2, 2) and out.dtype == np.float64
    np.testing.assert_allclose(out, [[zeng_eq12(0), zeng_eq12(5)], [zeng_eq12(10), zeng_eq12(20)]])


def test_optimal_speeds_match_zeng():
    # Zeng Sec. II (Fig. 3): minimum-power speed ~10.2 m/s, maximum-range speed ~18.3 m/s.
    assert min_power_speed_mps() == pytest.approx(10.2, abs=0.05)
    assert max_range_speed_mps() == pytest.approx(18.3, abs=0.05)
    # and they are optima of the hand-written formula
    vmp, vmr = min_power_speed_mps(), max_range_speed_mps()
    for dv in (-0.05, 0.05):
        assert zeng_eq12(vmp) <= zeng_eq12(vmp + dv)
        assert zeng_eq12(vmr) / vmr <= zeng_eq12(vmr + dv) / (vmr + dv)


def test_optimal_speeds_paper_variant_are_optima():
    vmp = min_power_speed_mps(variant="paper_eq5")
    vmr = max_range_speed_mps(variant="paper_eq5")
    for dv in (-0.02, 0.02):
        assert seed_eq5(vmp) <= seed_eq5(vmp + dv)
        assert seed_eq5(vmr) / vmr <= seed_eq5(vmr + dv) / (vmr + dv)


@given(v=st.floats(min_value=0.0, max_value=60.0))
def test_printed_eq5_never_above_zeng(v):
    # The bracket lies in (0, 1], so dropping its square root can only lower the induced term.
    assert rotary_wing_power_w(v, variant="paper_eq5") <= rotary_wing_power_w(v) + 1e-9


def test_unknown_variant():
    with pytest.raises(ValueError, match="zeng.*paper_eq5"):
        rotary_wing_power_w(1.0, variant="eq5")
    with pytest.raises(ValueError, match="variant"):
        min_power_speed_mps(variant="x")


def test_bad_speed_and_params():
    with pytest.raises(ValueError, match="speed_mps"):
        rotary_wing_power_w(-1.0)
    with pytest.raises(ValueError, match="weight_n"):
        RotaryWingParams(weight_n=0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ZENG_TABLE_I.weight_n = 1.0  # type: ignore[misc]


def test_slot_energy():
    assert slot_energy_j(5.0, 2.0) == pytest.approx(2.0 * zeng_eq12(5.0))
    # start/stop cost: 1/2 m |V^2 - V_prev^2| with m = W / g = 20 / 9.81 kg
    m = 20 / 9.81
    e = slot_energy_j(np.array([5.0, 0.0, 5.0]), 1.0, previous_speed_mps=np.array([0.0, 5.0, 5.0]),
                      include_acceleration=True)
    np.testing.assert_allclose(
        e, [zeng_eq12(5) + 0.5 * m * 25, zeng_eq12(0) + 0.5 * m * 25, zeng_eq12(5)])
    # ignored unless asked for
    assert slot_energy_j(5.0, 1.0, previous_speed_mps=0.0) == pytest.approx(zeng_eq12(5.0))
    with pytest.raises(ValueError, match="previous_speed_mps"):
        slot_energy_j(5.0, 1.0, include_acceleration=True)
    with pytest.raises(ValueError, match="slot_s"):
        slot_energy_j(5.0, 0.0)
