"""Tests of physics.mobility: reflected heading random walk and CSV traces."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavris_sim.physics.mobility import TraceMobility, random_walk_step, start_positions
from uavris_sim.physics.rng import BatchRng, GeneratorSource


class ZeroNormal:
    """A RandomSource whose normals are zero: deterministic headings."""

    def normal(self, shape):
        return np.zeros(shape)


def step(pos, heading, speed, slot=1.0, turn=0.0, lo=(0.0, 0.0), hi=(10.0, 10.0), rng=None):
    return random_walk_step(np.array(pos, float), np.array(heading, float),
                            np.array(speed, float), slot, turn, np.array(lo), np.array(hi),
                            rng or ZeroNormal())


def test_straight_step_without_wall():
    p, h = step([[[1.0, 2.0]]], [[math.pi / 2]], [[3.0]])
    np.testing.assert_allclose(p, [[[1.0, 5.0]]], atol=1e-12)
    np.testing.assert_allclose(h, [[math.pi / 2]])


def test_reflection_hand_computed():
    # x: 9 + 3 = 12 -> mirrored at 10 -> 8, heading 0 -> pi (x component flips).
    p, h = step([[[9.0, 5.0]]], [[0.0]], [[3.0]])
    np.testing.assert_allclose(p, [[[8.0, 5.0]]], atol=1e-12)
    np.testing.assert_allclose([np.cos(h[0, 0]), np.sin(h[0, 0])], [-1.0, 0.0], atol=1e-12)
    # 45 deg into the corner (9, 9) by sqrt(8): unfolded (11, 11) -> (9, 9), heading -135 deg
    p, h = step([[[9.0, 9.0]]], [[math.pi / 4]], [[math.sqrt(8.0)]])
    np.testing.assert_allclose(p, [[[9.0, 9.0]]], atol=1e-12)
    np.testing.assert_allclose(h, [[-3 * math.pi / 4]], atol=1e-12)
    # a step of 2.5 areas: 1 + 25 = 26 on [0, 10] -> 26 - 20 = 6 after two bounces, heading kept
    p, h = step([[[1.0, 5.0]]], [[0.0]], [[25.0]])
    np.testing.assert_allclose(p, [[[6.0, 5.0]]], atol=1e-9)
    np.testing.assert_allclose([np.cos(h[0, 0]), np.sin(h[0, 0])], [1.0, 0.0], atol=1e-12)
    # the lower wall, with an offset area
    p, h = step([[[-4.0, 1.0]]], [[-math.pi / 2]], [[3.0]], lo=(-5.0, 0.0), hi=(5.0, 10.0))
    np.testing.assert_allclose(p, [[[-4.0, 2.0]]], atol=1e-12)
    np.testing.assert_allclose(h, [[math.pi / 2]], atol=1e-12)


def test_heading_noise_uses_one_normal_draw():
    rng = BatchRng.from_seeds([1, 2])
    z = BatchRng.from_seeds([1, 2]).normal((2, 3))
    pos = np.full((2, 3, 2), 5.0)
    _, h = random_walk_step(pos, np.zeros((2, 3)), np.zeros((2, 3)), 1.0, 0.3,
                            np.zeros(2), np.full(2, 10.0), rng)
    np.testing.assert_allclose(h, 0.3 * z)  # speed 0: heading noise only, no wall
    assert np.all(rng.counters == 1)


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    b=st.integers(1, 4),
    k=st.integers(1, 5),
    speed=st.floats(0.0, 500.0),
    slot=st.floats(0.01, 10.0),
    turn=st.floats(0.0, math.pi),
    lo=st.tuples(st.floats(-1000, 1000), st.floats(-1000, 1000)),
    size=st.tuples(st.floats(0.5, 1000), st.floats(0.5, 1000)),
)
def test_users_always_stay_in_the_area(seed, b, k, speed, slot, turn, lo, size):
    g = np.random.default_rng(seed)
    lo, hi = np.array(lo), np.array(lo) + np.array(size)
    pos = lo + g.random((b, k, 2)) * (hi - lo)
    heading = g.uniform(-10, 10, (b, k))
    rng = GeneratorSource(g)
    for _ in range(3):
        pos, heading = random_walk_step(pos, heading, np.full((b, k), speed), slot, turn, lo, hi,
                                        rng)
        assert pos.shape == (b, k, 2) and heading.shape == (b, k)
        assert np.all(pos >= lo) and np.all(pos <= hi)
        assert np.all(np.abs(heading) <= math.pi)


def test_random_walk_bad_inputs():
    with pytest.raises(ValueError, match="position_m"):
        step([[1.0, 2.0]], [[0.0]], [[1.0]])
    with pytest.raises(ValueError, match="speed_mps"):
        step([[[1.0, 2.0]]], [[0.0]], [[-1.0]])
    with pytest.raises(ValueError, match="area_max_m"):
        step([[[1.0, 2.0]]], [[0.0]], [[1.0]], hi=(0.0, 10.0))
    with pytest.raises(ValueError, match="slot_s"):
        step([[[1.0, 2.0]]], [[0.0]], [[1.0]], slot=0.0)


# --- traces -----------------------------------------------------------------------------

TRACE = """t_s,user,x_m,y_m
0,0,0,0
10,0,100,50
0,1,5,5
20,1,5,25
5,2,7,8
"""


def write(tmp_path, text):
    p = tmp_path / "trace.csv"
    p.write_text(text)
    return p


def test_trace_interpolation(tmp_path):
    tr = TraceMobility.from_csv(write(tmp_path, TRACE))
    assert tr.num_users == 3
    # exact at the samples
    np.testing.assert_allclose(tr.positions_at(0.0), [[0, 0], [5, 5], [7, 8]])
    np.testing.assert_allclose(tr.positions_at(10.0)[0], [100, 50])
    # midpoints (linear)
    np.testing.assert_allclose(tr.positions_at(5.0), [[50, 25], [5, 10], [7, 8]])
    np.testing.assert_allclose(tr.positions_at(10.0)[1], [5, 15])
    # clamped outside the recorded span
    np.testing.assert_allclose(tr.positions_at(-3.0), [[0, 0], [5, 5], [7, 8]])
    np.testing.assert_allclose(tr.positions_at(99.0), [[100, 50], [5, 25], [7, 8]])
    assert tr.positions_at(np.array([0.0, 5.0])).shape == (2, 3, 2)


def test_trace_column_order_and_unsorted_rows(tmp_path):
    text = "user,y_m,x_m,t_s,extra\n0,50,100,10,a\n0,0,0,0,b\n"
    tr = TraceMobility.from_csv(write(tmp_path, text))
    np.testing.assert_allclose(tr.positions_at(2.5), [[25, 12.5]])


def test_trace_from_rows():
    tr = TraceMobility.from_rows([(0, 0, 1.0, 2.0), (2, 0, 3.0, 4.0), (1, 1, 0.0, 0.0)])
    np.testing.assert_allclose(tr.positions_at(1.0), [[2.0, 3.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match="row 1"):
        TraceMobility.from_rows([(0, 0, 1.0, 2.0), (2, "x", 3.0, 4.0)])


@pytest.mark.parametrize(
    "text,match",
    [
        ("t_s,user,x_m\n0,0,1\n", "line 1: missing column.*y_m"),
        ("", "empty file"),
        ("t_s,user,x_m,y_m\n0,0,1,2\n1,0,abc,2\n", "line 3: x_m 'abc' is not a number"),
        ("t_s,user,x_m,y_m\n0,0,1,2\n1,1.5,1,2\n", "line 3: user must be an integer"),
        ("t_s,user,x_m,y_m\n0,-1,1,2\n", "line 2: user must be an integer"),
        ("t_s,user,x_m,y_m\n0,0,1,2\n0,2,1,2\n", "user 1 has none"),
        ("t_s,user,x_m,y_m\n0,0,1,2\n\n0,0,3,4\n", "line 4: user 0 has a second sample"),
        ("t_s,user,x_m,y_m\n0,0,nan,2\n", "line 2: x_m must be finite"),
        ("t_s,user,x_m,y_m\n0,0,1\n", "line 2: 3 fields"),
        ("t_s,user,x_m,y_m\n", "no samples"),
    ],
)
def test_trace_bad_csv(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        TraceMobility.from_csv(write(tmp_path, text))


@settings(max_examples=50, deadline=None)
@given(times=st.lists(st.floats(-100, 100), min_size=2, max_size=8, unique=True),
       frac=st.floats(0.0, 1.0))
def test_trace_interpolates_linearly_between_samples(times, frac):
    times = sorted(times)
    xs = [3.0 * t + 1.0 for t in times]  # positions on a line: interpolation is exact
    tr = TraceMobility.from_rows([(t, 0, x, -x) for t, x in zip(times, xs)])
    t = times[0] + frac * (times[-1] - times[0])
    np.testing.assert_allclose(tr.positions_at(t), [[3.0 * t + 1.0, -(3.0 * t + 1.0)]],
                               rtol=1e-9, atol=1e-7)


def test_walk_folds_only_the_coordinates_past_a_wall_with_the_same_numbers():
    # walk_unchecked applies the reflection to the coordinates past a wall only; it must give
    # exactly the numbers of folding the whole array (the k = 0 branch elsewhere), also for
    # steps longer than the area (several bounces) and on the walls themselves
    from uavris_sim.physics.mobility import _reflect, walk_unchecked

    rng = np.random.default_rng(12)
    b, k = 300, 4
    lo, hi = np.array([-5.0, 10.0]), np.array([45.0, 30.0])
    pos = rng.uniform(lo, hi, (b, k, 2))
    pos[:20] = np.where(rng.random((20, k, 2)) < 0.5, lo, hi)  # on the walls
    heading = rng.uniform(-np.pi, np.pi, (b, k))
    speed = rng.choice([0.0, 1.0, 3.0, 70.0], (b, k))  # 70 m: several bounces
    normal = rng.standard_normal((b, k))
    got_pos, got_heading = walk_unchecked(pos, heading, speed, 1.0, 0.3, lo, hi, normal)
    h = heading + 0.3 * normal
    d = np.stack([np.cos(h), np.sin(h)], axis=-1)
    x = pos + speed[..., None] * d
    want_pos, odd = _reflect(x, lo, hi)
    d = np.where(odd, -d, d)
    np.testing.assert_array_equal(got_pos, want_pos)
    np.testing.assert_array_equal(got_heading, np.arctan2(d[..., 1], d[..., 0]))
    assert np.all((got_pos >= lo) & (got_pos <= hi))


# -- users' region: the area or a hot-spot square ---------------------------------------


def test_start_positions_map_the_unit_square_onto_the_region():
    u = np.array([[[0.0, 0.0], [0.5, 0.25], [0.999, 0.5]]])
    p = start_positions(u, [142.0, 4.0], [158.0, 20.0])
    np.testing.assert_allclose(p, [[[142.0, 4.0], [150.0, 8.0], [157.984, 12.0]]])


@pytest.mark.parametrize("kwargs, match", [
    ({"uniform": np.zeros((2, 2))}, "shape"),
    ({"uniform": np.full((1, 1, 2), 1.0)}, r"\[0, 1\)"),
    ({"region_max_m": [0.0, 5.0]}, "exceed"),
    ({"region_min_m": [np.nan, 0.0]}, "finite"),
])
def test_start_positions_bad_inputs(kwargs, match):
    args = {"uniform": np.zeros((1, 1, 2)), "region_min_m": [0.0, 0.0],
            "region_max_m": [1.0, 1.0]} | kwargs
    with pytest.raises(ValueError, match=match):
        start_positions(**args)


def test_hotspot_users_stay_uniform_over_the_square_for_a_whole_episode():
    # users start uniformly in [142, 158] x [4, 20] m with uniform headings; a
    # reflected walk keeps that distribution (billiard in a box), so at every slot they are
    # inside the square and, after 60 slots, still uniform on it: per axis mean 150 / 12 m
    # and variance 16^2 / 12 = 21.33 m^2 (1024 users: mean to 3 sigma = 0.43 m; sample
    # variance within 10 %, ~3.5 of its standard errors for a uniform law).
    from uavris_sim import BatchedSim

    sim = BatchedSim("paper-default", 256, ris__mode="none", users__region="hotspot",
                     users__hotspot_center_m=(150.0, 12.0), users__hotspot_half_size_m=8.0)
    sim.reset(0)
    xy0 = sim.state.user_xy_m.reshape(-1, 2).copy()
    lo, hi = np.array([142.0, 4.0]), np.array([158.0, 20.0])
    noop = np.tile([2] + [1] * 4, (256, 1))
    for _ in range(60):
        *_, info = sim.step(noop)
        xy = info["user_positions_m"].reshape(-1, 2)
        assert np.all(xy >= lo) and np.all(xy <= hi)
    np.testing.assert_allclose(xy.mean(axis=0), [150.0, 12.0], atol=0.43)
    np.testing.assert_allclose(xy.var(axis=0), [256.0 / 12.0] * 2, rtol=0.10)
    assert np.all(xy0 >= lo) and np.all(xy0 <= hi)
    # and they did walk (~60 m each): two independent uniform points of a 16 m square are
    # 0.52 x 16 = 8.3 m apart on average
    assert np.linalg.norm(xy - xy0, axis=1).mean() > 6.0
