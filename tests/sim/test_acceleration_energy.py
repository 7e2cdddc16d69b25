"""The acceleration cost of changing the velocity vector (energy.velocity_change_work_j).

Expected values are worked by hand from m int_0^1 |dv . (v0 + tau dv)| dtau with
m = W / g = 20 / 9.81 kg (Zeng Table I weight), not taken from the code.
"""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from uavris_sim import BatchedSim
from uavris_sim.layout import MOVE_NAMES
from uavris_sim.physics.energy import (
    slot_energy_j,
    speed_change_work_j,
    velocity_change_work_j,
)

M_KG = 20 / 9.81
V = 5.0
MOVE = {name: i for i, name in enumerate(MOVE_NAMES)}


def test_reversal_costs_m_v_squared():
    # brake from V to 0 (1/2 m V^2), then speed up to V the other way (1/2 m V^2)
    e = velocity_change_work_j([-V, 0.0], [V, 0.0], M_KG)
    assert e == pytest.approx(M_KG * V**2)
    assert e == pytest.approx(51.0, abs=0.1)  # 2.04 kg x 25 m^2/s^2


def test_straight_line_at_constant_speed_costs_nothing():
    assert velocity_change_work_j([3.0, 4.0], [3.0, 4.0], M_KG) == 0.0


def test_right_angle_turn_costs_half_m_v_squared():
    # v(tau) = V (1 - tau, tau): a . v = V^2 (2 tau - 1); m int |.| = m V^2 / 2
    assert velocity_change_work_j([0.0, V], [V, 0.0], M_KG) == pytest.approx(0.5 * M_KG * V**2)


def test_start_and_stop_cost_the_kinetic_energy():
    half = 0.5 * M_KG * V**2
    assert velocity_change_work_j([V, 0.0], [0.0, 0.0], M_KG) == pytest.approx(half)
    assert velocity_change_work_j([0.0, 0.0], [0.0, V], M_KG) == pytest.approx(half)


def test_colinear_speed_change_is_the_speed_model():
    # no sign change of a . v: 1/2 m |v1^2 - v0^2| (Zeng's kinetic-energy term)
    assert velocity_change_work_j([2.0, 0.0], [5.0, 0.0], M_KG) == pytest.approx(
        0.5 * M_KG * (25 - 4))
    assert velocity_change_work_j([0.0, 7.0], [0.0, 1.0], M_KG) == pytest.approx(
        0.5 * M_KG * (49 - 1))


def test_general_turn_matches_numerical_integral():
    v0, v1 = np.array([4.0, 1.0]), np.array([-1.0, 3.0])
    tau = (np.arange(200000) + 0.5) / 200000
    dv = v1 - v0
    integrand = np.abs((v0[None] + tau[:, None] * dv) @ dv)
    assert velocity_change_work_j(v1, v0, M_KG) == pytest.approx(M_KG * integrand.mean(),
                                                                  rel=1e-6)


@given(st.lists(st.floats(-20, 20), min_size=4, max_size=4))
def test_vector_cost_is_at_least_the_speed_cost(xs):
    # |int f| <= int |f|: the vector model never charges less than the speed model
    v0, v1 = np.array(xs[:2]), np.array(xs[2:])
    e_vec = velocity_change_work_j(v1, v0, M_KG)
    e_speed = speed_change_work_j(np.linalg.norm(v1), np.linalg.norm(v0), M_KG)
    assert e_vec >= e_speed - 1e-9 * (1 + e_speed)


def test_batched_and_checked():
    v0 = np.array([[V, 0], [V, 0], [V, 0]])
    v1 = np.array([[-V, 0], [V, 0], [0, V]])
    np.testing.assert_allclose(velocity_change_work_j(v1, v0, M_KG),
                               [M_KG * V**2, 0.0, 0.5 * M_KG * V**2])
    with pytest.raises(ValueError, match="same shape"):
        velocity_change_work_j([1.0, 0.0], [1.0, 0.0, 0.0], M_KG)
    with pytest.raises(ValueError, match="finite"):
        velocity_change_work_j([np.nan, 0.0], [1.0, 0.0], M_KG)


def test_slot_energy_models():
    p5 = slot_energy_j(V, 1.0)
    rev = dict(velocity_mps=[-V, 0.0], previous_velocity_mps=[V, 0.0])
    assert slot_energy_j(V, 1.0, acceleration="vector", **rev) == pytest.approx(
        p5 + M_KG * V**2)
    # the speed model does not see the reversal, the steady model charges nothing extra
    assert slot_energy_j(V, 1.0, acceleration="speed", previous_speed_mps=V) == pytest.approx(p5)
    assert slot_energy_j(V, 1.0, acceleration="none", **rev) == pytest.approx(p5)
    with pytest.raises(ValueError, match="velocity_mps"):
        slot_energy_j(V, 1.0, acceleration="vector")
    with pytest.raises(ValueError, match="acceleration"):
        slot_energy_j(V, 1.0, acceleration="jerk")


def _energies(moves, model, start="center"):
    sim = BatchedSim("paper-3gpp", 1, **{"ris.mode": "none", "uav.start": start,
                                         "uav.propulsion.acceleration_energy": model})
    sim.reset([0])
    out = []
    for name in moves:
        a = np.asarray(sim.params.actions.noop)[None].copy()
        a[0, 0] = MOVE[name]
        out.append(float(sim.step(a)[4]["energy_j"][0]))
    return out


def test_world_charges_the_vector_model():
    p5, p0 = slot_energy_j(V, 1.0), slot_energy_j(0.0, 1.0)
    half = 0.5 * M_KG * V**2
    e = _energies(["+x", "+x", "-x", "+y", "stay"], "vector")
    np.testing.assert_allclose(e, [p5 + half,  # start from rest (reset: at rest)
                                   p5,  # straight on: nothing extra
                                   p5 + 2 * half,  # reversal: m V^2
                                   p5 + half,  # 90 degree turn
                                   p0 + half])  # stop
    # the old speed model: only the start and the stop cost
    e = _energies(["+x", "+x", "-x", "+y", "stay"], "speed")
    np.testing.assert_allclose(e, [p5 + half, p5, p5, p5, p0 + half])
    e = _energies(["+x", "-x"], "none")
    np.testing.assert_allclose(e, [p5, p5])


def test_oscillating_on_the_spot_costs_more_than_hovering_under_the_vector_model():
    # +x, -x, +x, ...: every slot after the first is a reversal
    p5, p0 = slot_energy_j(V, 1.0), slot_energy_j(0.0, 1.0)
    e = _energies(["+x", "-x"] * 5, "vector")
    assert np.mean(e[1:]) == pytest.approx(p5 + M_KG * V**2)
    assert p5 + M_KG * V**2 > p0  # 143.6 + 51.0 W > 168.5 W
    assert math.isclose(np.mean(_energies(["+x", "-x"] * 5, "speed")[1:]), p5)
