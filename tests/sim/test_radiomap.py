"""Tests of physics.radiomap: the slab test (closed-form cases, an exact rational
reference) and the ITU-R P.1410 city generator (statistics of the construction)."""

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavris_sim.physics.radiomap import (
    BuildingMap,
    blocked_unchecked,
    generate_buildings_itu_p1410,
    segments_blocked,
)

UNIT = BuildingMap(np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]]))
DTYPES = [np.float32, np.float64]


def blocked(start, end, bm=UNIT, **kw):
    outs = [segments_blocked(np.array(start, float), np.array(end, float), bm, dtype=dt, **kw)
            for dt in DTYPES]
    assert outs[0].shape == outs[1].shape
    np.testing.assert_array_equal(outs[0], outs[1])
    # every-pair and grid-culled evaluation must agree exactly, in both precisions
    s, e = np.broadcast_arrays(np.array(start, float), np.array(end, float))
    s, e = np.ascontiguousarray(s.reshape(-1, 3)), np.ascontiguousarray(e.reshape(-1, 3))
    for dt in DTYPES:
        for method in ("flat", "culled"):
            got = blocked_unchecked(s, e, bm, kw.get("chunk", 32768), dt, method=method)
            np.testing.assert_array_equal(got.reshape(outs[0].shape), outs[0], err_msg=method)
    return outs[0]


CASES = [
    # (start, end, blocked?, what)
    ((-5, 0.5, 0.5), (5, 0.5, 0.5), True, "straight through"),
    ((-5, -5, 0.5), (5, 5, 0.5), True, "diagonal through"),
    ((-5, 0.5, 2.0), (5, 0.5, 2.0), False, "over the roof"),
    ((-1, 0.5, 0.0), (1, 0.5, 2.0), False, "touches the west roof edge only"),
    ((-1, 0.5, -0.5), (1, 0.5, 1.5), True, "enters the west face, leaves through the roof"),
    ((-5, 1.5, 0.5), (5, 1.5, 0.5), False, "beside the box"),
    ((-5, 1.0, 0.5), (5, 1.0, 0.5), False, "grazes the north face in its plane"),
    ((-5, 0.0, 1.0), (5, 0.0, 1.0), False, "runs along the top south edge"),
    ((0.0, 2.0, 0.5), (2.0, 0.0, 0.5), False, "touches the vertical edge x=1,y=1"),
    ((-1, -1, -1), (2, 2, 2), True, "main diagonal through the corners"),
    ((-1, -1, 2), (0, 0, 1), False, "ends on the top corner"),
    ((1.0, 0.5, 0.5), (5, 0.5, 0.5), False, "starts on the east facade, leaves outward"),
    ((5, 0.5, 0.5), (1.0, 0.5, 0.5), False, "ends on the east facade from outside"),
    ((1.0, 0.5, 0.5), (-5, 0.5, 0.5), True, "starts on the facade, goes in"),
    ((1.0, 0.5, 0.5), (3, 0.5, 5), False, "starts on the facade, climbs away"),
    ((0.5, 0.5, 5), (0.5, 0.5, 0.5), True, "vertical, through the roof (dx = dy = 0)"),
    ((0.5, 0.5, 5), (0.5, 0.5, 1.0), False, "vertical, stops on the roof"),
    ((1.5, 0.5, 5), (1.5, 0.5, 0.0), False, "vertical, beside"),
    ((1.0, 0.5, 5), (1.0, 0.5, 0.0), False, "vertical, in the east face plane"),
    ((0.2, 0.3, 0.4), (0.8, 0.9, 0.6), True, "entirely inside"),
    ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5), True, "degenerate point strictly inside"),
    ((1.0, 0.5, 0.5), (1.0, 0.5, 0.5), False, "degenerate point on a face"),
    ((0.5, -5, 0.5), (0.5, 5, 0.5), True, "along y only (dx = dz = 0)"),
    ((0.5, 5, 0.5), (0.5, -5, 0.5), True, "along -y only"),
]


@pytest.mark.parametrize("start,end,expected,what", CASES, ids=[c[3] for c in CASES])
def test_closed_form_cases(start, end, expected, what):
    assert bool(blocked(start, end)) is expected
    # a segment is blocked in one direction iff in the other
    assert bool(blocked(end, start)) is expected


def test_negative_zero_direction():
    # d_x = -0.0 - 0.0 = -0.0: must behave like +0.0 (a zero component).
    bm = BuildingMap(np.array([[-1.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]]))
    assert blocked((0.0, 0.5, 5.0), (-0.0, 0.5, 0.5), bm)
    assert blocked((-0.0, 0.5, 5.0), (0.0, 0.5, 0.5), bm)


def test_shapes_broadcast_and_many_buildings():
    # three boxes along x, a vertical fan of segments from above
    lo = np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0]])
    bm = BuildingMap(lo, lo + [5.0, 5.0, 10.0])
    uav = np.array([12.5, 2.5, 100.0])
    users = np.array([[[2.5, 2.5, 1.5], [7.5, 2.5, 1.5]], [[12.5, 2.5, 1.5], [22.5, 7.5, 1.5]]])
    out = blocked(uav, users, bm)
    assert out.shape == (2, 2)
    np.testing.assert_array_equal(out, [[True, False], [True, False]])
    # chunking over buildings and rows gives the same answer
    for chunk in (1, 2, 5):
        np.testing.assert_array_equal(blocked(uav, users, bm, chunk=chunk), out)
    assert blocked(np.zeros((0, 3)), np.zeros((0, 3)), bm).shape == (0,)


def test_empty_map_blocks_nothing():
    assert not blocked((0, 0, 0), (1, 1, 1), BuildingMap.empty()).any()


def test_bad_inputs():
    with pytest.raises(ValueError, match="start_m"):
        segments_blocked(np.zeros(2), np.zeros(3), UNIT)
    with pytest.raises(ValueError, match="finite"):
        segments_blocked(np.array([np.nan, 0, 0]), np.zeros(3), UNIT)
    with pytest.raises(ValueError, match="chunk"):
        segments_blocked(np.zeros(3), np.ones(3), UNIT, chunk=0)
    with pytest.raises(ValueError, match="dtype"):
        segments_blocked(np.zeros(3), np.ones(3), UNIT, dtype=np.int32)


def _exact_blocked(s, e, lo, hi) -> bool:
    """Rational-arithmetic reference: open box, segment t in [0, 1], positive length."""
    t_in, t_out = Fraction(0), Fraction(1)
    for a in range(3):
        d = Fraction(e[a]) - Fraction(s[a])
        if d == 0:
            if not (lo[a] < s[a] < hi[a]):
                return False
            continue
        t1, t2 = (Fraction(lo[a]) - s[a]) / d, (Fraction(hi[a]) - s[a]) / d
        t_in, t_out = max(t_in, min(t1, t2)), min(t_out, max(t1, t2))
    return t_out > t_in


coord = st.integers(min_value=-6, max_value=6)
point = st.tuples(coord, coord, coord)


@st.composite
def box(draw):
    lo = draw(point)
    size = draw(st.tuples(*[st.integers(min_value=1, max_value=5)] * 3))
    return lo, tuple(a + b for a, b in zip(lo, size))


@settings(max_examples=150, deadline=None)
@given(boxes=st.lists(box(), min_size=1, max_size=4),
       segs=st.lists(st.tuples(point, point), min_size=1, max_size=6))
def test_matches_exact_rational_reference(boxes, segs):
    # Integer geometry: any positive overlap is >= 1/144 of the segment, far above the
    # tolerance, so the float answer must equal the exact one (touching cases included).
    bm = BuildingMap(np.array([b[0] for b in boxes], float), np.array([b[1] for b in boxes], float))
    start = np.array([s for s, _ in segs], float)
    end = np.array([e for _, e in segs], float)
    expected = [any(_exact_blocked(s, e, lo, hi) for lo, hi in boxes) for s, e in segs]
    np.testing.assert_array_equal(blocked(start, end, bm), expected)
    np.testing.assert_array_equal(blocked(start, end, bm, chunk=3), expected)


# --- BuildingMap -------------------------------------------------------------------------


def test_building_map_validation_and_roundtrip():
    boxes = [dict(x_min_m=0, x_max_m=10, y_min_m=5, y_max_m=8, height_m=20),
             dict(x_min_m=-3, x_max_m=-1, y_min_m=0, y_max_m=1, height_m=4.5)]
    bm = BuildingMap.from_list(boxes)
    assert bm.num_buildings == 2
    np.testing.assert_array_equal(bm.lo_m, [[0, 5, 0], [-3, 0, 0]])
    np.testing.assert_array_equal(bm.hi_m, [[10, 8, 20], [-1, 1, 4.5]])
    assert bm.to_list() == [{k: float(v) for k, v in b.items()} for b in boxes]
    assert BuildingMap.from_list(bm.to_list()) == bm
    with pytest.raises(ValueError, match="lo_m < hi_m"):
        BuildingMap(np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 1]]))
    with pytest.raises(ValueError, match="shape"):
        BuildingMap(np.zeros((2, 2)), np.ones((2, 2)))
    with pytest.raises(ValueError, match="height_m"):
        BuildingMap.from_list([dict(x_min_m=0, x_max_m=1, y_min_m=0, y_max_m=1)])
    with pytest.raises(ValueError):
        bm.lo_m[0, 0] = 5.0  # read-only


# --- ITU-R P.1410 generator -------------------------------------------------------------


def test_generator_statistics_large_area():
    # ITU-R P.1410 urban (Al-Hourani et al. 2014): alpha = 0.3, beta = 500 /km^2, gamma = 15 m.
    alpha, beta, gamma = 0.3, 500.0, 15.0
    side = 1000 * math.sqrt(alpha / beta)  # 24.49 m
    bm = generate_buildings_itu_p1410(2000.0, 2000.0, alpha, beta, gamma,
                                      np.random.default_rng(1))
    expected_count = beta * 4.0  # 2 km x 2 km
    # whole grid cells only: floor(2000 / 44.72) = 44 per axis -> 1936 (3.2 % under)
    assert abs(bm.num_buildings - expected_count) / expected_count < 0.05
    foot = (bm.hi_m[:, 0] - bm.lo_m[:, 0]) * (bm.hi_m[:, 1] - bm.lo_m[:, 1])
    np.testing.assert_allclose(foot, side**2)
    assert abs(foot.sum() / 4.0e6 - alpha) < 0.02
    h = bm.hi_m[:, 2]
    assert np.all(h > 0) and np.all(bm.lo_m[:, 2] == 0)
    # Rayleigh mean gamma sqrt(pi/2) = 18.80 m; std of the mean 15*0.655/44 = 0.22 m -> 1 m.
    assert abs(h.mean() - gamma * math.sqrt(math.pi / 2)) < 1.0
    # buildings inside the area and disjoint (street width S = 1000/sqrt(beta) - W = 20.2 m)
    assert bm.lo_m[:, :2].min() >= 0 and bm.hi_m[:, :2].max() <= 2000
    xs = np.unique(bm.lo_m[:, 0])
    np.testing.assert_allclose(np.diff(xs), 1000 / math.sqrt(beta))


def test_generator_keep_out_clip_and_origin():
    rng = np.random.default_rng(3)
    full = generate_buildings_itu_p1410(500.0, 500.0, rng=np.random.default_rng(3))
    assert full.num_buildings == 121  # floor(500 / 44.72) = 11 per axis
    cut = generate_buildings_itu_p1410(500.0, 500.0, rng=rng, keep_out_xy_m=[(240, 240, 260, 260)],
                                       max_height_m=30.0)
    assert cut.hi_m[:, 2].max() <= 30.0
    assert cut.num_buildings == 120  # the centre building is removed
    # the other buildings keep their heights (draws are taken before removal)
    keep = ~((full.lo_m[:, 0] < 260) & (full.hi_m[:, 0] > 240)
             & (full.lo_m[:, 1] < 260) & (full.hi_m[:, 1] > 240))
    np.testing.assert_allclose(cut.hi_m[:, 2], np.minimum(full.hi_m[keep, 2], 30.0))
    shifted = generate_buildings_itu_p1410(500.0, 500.0, rng=np.random.default_rng(3),
                                           origin_m=(-250.0, 100.0))
    np.testing.assert_allclose(shifted.lo_m, full.lo_m + [-250.0, 100.0, 0.0])


def test_generator_bad_inputs():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="built_up_ratio"):
        generate_buildings_itu_p1410(100, 100, 1.0, 500, 15, rng)
    with pytest.raises(ValueError, match="area_x_m"):
        generate_buildings_itu_p1410(0, 100, 0.3, 500, 15, rng)
    with pytest.raises(ValueError, match="keep_out_xy_m"):
        generate_buildings_itu_p1410(100, 100, 0.3, 500, 15, rng, keep_out_xy_m=[(5, 5, 0, 0)])


# --- the two-level path (more than 24 buildings) ------------------------------------------

# 40 far-away boxes push the map onto the tiled path without touching the unit box's cases.
_FAR_LO = np.array([[100.0 + 3 * i, 100.0 + 3 * j, 0.0] for i in range(8) for j in range(5)])
UNIT_PLUS_FAR = BuildingMap(np.vstack([[0.0, 0, 0], _FAR_LO]),
                            np.vstack([[1.0, 1, 1], _FAR_LO + 1]))


@pytest.mark.parametrize("start,end,expected,what", CASES, ids=[c[3] for c in CASES])
def test_closed_form_cases_on_tiled_path(start, end, expected, what):
    assert UNIT_PLUS_FAR.num_buildings > 24
    assert bool(blocked(start, end, UNIT_PLUS_FAR)) is expected
    assert bool(blocked(end, start, UNIT_PLUS_FAR)) is expected


@settings(max_examples=40, deadline=None)
@given(boxes=st.lists(box(), min_size=25, max_size=40),
       segs=st.lists(st.tuples(point, point), min_size=1, max_size=6))
def test_tiled_path_matches_exact_rational_reference(boxes, segs):
    bm = BuildingMap(np.array([b[0] for b in boxes], float), np.array([b[1] for b in boxes], float))
    start = np.array([s for s, _ in segs], float)
    end = np.array([e for _, e in segs], float)
    expected = [any(_exact_blocked(s, e, lo, hi) for lo, hi in boxes) for s, e in segs]
    np.testing.assert_array_equal(blocked(start, end, bm), expected)
    np.testing.assert_array_equal(blocked(start, end, bm, chunk=7), expected)


def test_city_matches_plain_slab_reference():
    # Generated city, UAV at 100 m to handsets at 1.5 m and back: compare with the textbook
    # slab test (Kay & Kajiya 1986 style min/max of the two slab times) in float64.
    rng = np.random.default_rng(7)
    bm = generate_buildings_itu_p1410(500.0, 500.0, rng=rng)
    uav = np.c_[rng.uniform(0, 500, (64, 2)), np.full(64, 100.0)]
    users = np.c_[rng.uniform(0, 500, (64, 5, 2)), np.full((64, 5, 1), 1.5)]
    s = np.broadcast_to(uav[:, None, :], users.shape).reshape(-1, 1, 3)
    d = users.reshape(-1, 1, 3) - s
    t1, t2 = (bm.lo_m - s) / d, (bm.hi_m - s) / d
    t_in = np.maximum(np.minimum(t1, t2).max(axis=-1), 0.0)
    t_out = np.minimum(np.maximum(t1, t2).min(axis=-1), 1.0)
    expected = (t_out > t_in).any(axis=-1).reshape(64, 5)
    assert 0.2 < expected.mean() < 0.95  # a real mix of LoS and NLoS
    np.testing.assert_array_equal(blocked(uav[:, None, :], users, bm), expected)
    np.testing.assert_array_equal(blocked(users, uav[:, None, :], bm), expected)


def test_grid_culling_on_cell_edges_and_axis_parallel_segments():
    # Invariant: the grid-culled test equals the every-pair test, also for segments that
    # run exactly along cell edges (the street centre lines of a regular city), through
    # cell corners, or are axis-parallel / vertical.
    rng = np.random.default_rng(11)
    bm = generate_buildings_itu_p1410(500.0, 500.0, rng=rng)
    pitch = 1000 / math.sqrt(500.0)
    edges = 0.5 * (500 - 11 * pitch) + pitch * np.arange(12)  # cell edges of the grid
    pts = []
    for x in edges[::2]:
        pts.append(((x, 0.0, 1.5), (x, 500.0, 60.0)))  # along a vertical cell edge
        pts.append(((0.0, x, 30.0), (500.0, x, 1.5)))  # along a horizontal one
        pts.append(((x, x, 100.0), (x, x, 0.5)))  # vertical, on a cell corner
    pts.append(((edges[0], edges[0], 50.0), (edges[-1], edges[-1], 1.5)))  # corner diagonal
    start = np.array([p[0] for p in pts] + list(rng.uniform(0, 500, (200, 3)) * [1, 1, 0.2]))
    end = np.array([p[1] for p in pts] + list(rng.uniform(0, 500, (200, 3)) * [1, 1, 0.2]))
    flat = blocked_unchecked(start, end, bm, method="flat")
    culled = blocked_unchecked(start, end, bm, method="culled")
    np.testing.assert_array_equal(culled, flat)
    assert 0.1 < flat.mean() < 0.9


# --- precomputed maps for links with one or two ends on a fixed plane ----------------------

from uavris_sim.physics.radiomap import FixedEndMap, TwoPlaneMap, blocked_rows  # noqa: E402


def _mixed_map():
    """A generated city plus list boxes: lifted off the ground, taller than the UAV plane,
    thin, and one with the fixed end on its facade."""
    city = generate_buildings_itu_p1410(500.0, 500.0, rng=np.random.default_rng(4),
                                        keep_out_xy_m=[(240, -10, 260, 10)])
    extra_lo = np.array([[100.0, 100.0, 30.0], [300.0, 60.0, 0.0], [200.0, 300.0, 0.0],
                         [262.0, 0.0, 0.0]])
    extra_hi = np.array([[110.0, 130.0, 60.0], [310.0, 70.0, 150.0], [200.5, 340.0, 40.0],
                         [270.0, 8.0, 35.0]])
    return BuildingMap(np.vstack([city.lo_m, extra_lo]), np.vstack([city.hi_m, extra_hi]))


def _grazing_points(bm, fixed, plane_z):
    """Plane points whose segment to ``fixed`` runs exactly through a roof corner or edge
    midpoint of some building, or lies on footprint faces and the grid lines."""
    pts = []
    for lo, hi in zip(bm.lo_m, bm.hi_m):
        for x in (lo[0], hi[0], 0.5 * (lo[0] + hi[0])):
            for y in (lo[1], hi[1], 0.5 * (lo[1] + hi[1])):
                for z in (lo[2], hi[2]):
                    if z == fixed[2]:
                        continue
                    s = (plane_z - fixed[2]) / (z - fixed[2])
                    if s > 0:
                        pts.append(fixed[:2] + s * (np.array([x, y]) - fixed[:2]))
                pts.append((x, y))  # on the footprint's faces and corners
    return np.array(pts)


def _lattice(n=128, size=500.0):
    e = size * np.arange(n + 1) / n
    return np.stack(np.meshgrid(e, e, indexing="ij"), axis=-1).reshape(-1, 2)


@pytest.mark.parametrize("fixed,plane_z,fixed_is_start", [
    ((250.0, 0.0, 20.0), 1.5, True),     # RIS -> users (the paper-default geometry)
    ((250.0, 0.0, 20.0), 100.0, False),  # UAV -> RIS
    ((0.0, 250.0, 1.5), 1.5, True),      # RIS at handset height: horizontal segments
    ((120.0, 200.0, 100.0), 100.0, False),  # RIS at UAV height
    ((262.0, 4.0, 20.0), 1.5, True),     # on a facade (x = 262 face of a list box)
    ((266.0, 4.0, 20.0), 1.5, True),     # inside a box: every segment starts inside
    ((105.0, 115.0, 45.0), 100.0, True),  # inside the lifted box
])
def test_fixed_end_map_equals_every_pair_test(fixed, plane_z, fixed_is_start):
    bm = _mixed_map()
    fixed = np.array(fixed)
    rng = np.random.default_rng(int(fixed.sum()))
    pts = np.vstack([rng.uniform(0, 500, (3000, 2)), _lattice(),
                     _grazing_points(bm, fixed, plane_z),
                     [(0, 0), (500, 500), (500, 0), (fixed[0], fixed[1]), (-3.0, 20.0),
                      (520.0, 250.0), (250.0, -1e-9)]])  # the last three: off the plane's bounds
    for dt in DTYPES:
        m = FixedEndMap.build(bm, fixed, plane_z, (0, 0), (500, 500), fixed_is_start, dt)
        assert (m.status != 2).mean() > 0.5  # most cells decided without any test
        got = m.blocked(pts)
        s, e = m._ends(pts)
        ref = blocked_unchecked(np.ascontiguousarray(s), np.ascontiguousarray(e), bm,
                                dtype=dt, method="flat")
        np.testing.assert_array_equal(got, ref)
        inside = np.any(np.all((bm.lo_m < fixed) & (fixed < bm.hi_m), axis=1))
        assert ref.all() if inside else 0.0 < ref.mean() < 1.0  # a real mix of cases


def test_fixed_end_map_on_integer_geometry_matches_the_rational_reference():
    # every overlap >= 1/144 of the segment: the exact answer is the float one
    boxes = [((1, 1, 0), (3, 4, 5)), ((5, 0, 0), (6, 6, 2)), ((2, 6, 1), (4, 7, 3))]
    bm = BuildingMap(np.array([b[0] for b in boxes], float), np.array([b[1] for b in boxes], float))
    fixed = np.array([0.0, 0.0, 3.0])
    pts = np.stack(np.meshgrid(np.arange(0, 9.0), np.arange(0, 9.0), indexing="ij"),
                   axis=-1).reshape(-1, 2)
    for plane_z in (0.0, 1.0, 5.0, 6.0):
        m = FixedEndMap.build(bm, fixed, plane_z, (0, 0), (8, 8), True)
        expected = [any(_exact_blocked(fixed, (x, y, plane_z), lo, hi) for lo, hi in boxes)
                    for x, y in pts]
        np.testing.assert_array_equal(m.blocked(pts), expected)


def test_fixed_end_map_is_cached_per_geometry():
    bm = _mixed_map()
    a = FixedEndMap.get(bm, (250.0, 0.0, 20.0), 1.5, (0, 0), (500, 500), True)
    assert FixedEndMap.get(bm, (250.0, 0.0, 20.0), 1.5, (0, 0), (500, 500), True) is a
    other = BuildingMap(bm.lo_m, bm.hi_m)  # an equal map: the tables are shared
    b = FixedEndMap.get(other, (250.0, 0.0, 20.0), 1.5, (0, 0), (500, 500), True)
    assert b.buildings is other and b.status is a.status


@pytest.mark.parametrize("z_lo,z_hi", [(1.5, 100.0), (0.0, 50.0), (1.5, 30.0)])
def test_two_plane_map_equals_every_pair_test(z_lo, z_hi):
    bm = _mixed_map()
    rng = np.random.default_rng(int(z_hi))
    n = 4000
    low = rng.uniform(0, 500, (n, 2))
    high = rng.uniform(-50, 550, (n, 2))  # the UAV end may be anywhere
    # adversarial: users on the cell lattice and on footprint faces, the UAV straight above
    # the user or placed so that the segment runs exactly through a roof corner / edge
    lat = _lattice(64)
    faces = _grazing_points(bm, np.array([0.0, 0.0, z_hi]), z_lo)
    faces = faces[(faces >= 0).all(axis=1) & (faces <= 500).all(axis=1)]
    extra_low = [lat, faces, low[:300]]
    extra_high = [lat[::-1], faces[::-1], low[:300]]  # the last: d_xy = 0
    g_low, g_high = [], []
    for lo_b, hi_b in zip(bm.lo_m[::7], bm.hi_m[::7]):
        for corner in ((lo_b[0], lo_b[1]), (hi_b[0], hi_b[1]), (lo_b[0], hi_b[1])):
            if hi_b[2] <= z_lo:
                continue
            p = rng.uniform(0, 500, 2)
            s = (z_hi - z_lo) / (hi_b[2] - z_lo)
            g_low.append(p)
            g_high.append(p + s * (np.array(corner) - p))
    low = np.vstack([low] + extra_low + [np.array(g_low)])
    high = np.vstack([high] + extra_high + [np.array(g_high)])
    start = np.vstack([high.T, np.full(len(high), z_hi)])
    end = np.vstack([low.T, np.full(len(low), z_lo)])
    for dt in DTYPES:
        m = TwoPlaneMap.build(bm, z_lo, z_hi, (0, 0), (500, 500), dt)
        ref = blocked_rows(start, end, bm, dtype=dt, method="flat")
        np.testing.assert_array_equal(m.blocked_rows(start, end), ref)
        np.testing.assert_array_equal(m.blocked_rows(end, start, low_is_end=False),
                                      blocked_rows(end, start, bm, dtype=dt, method="flat"))
        assert 0.1 < ref.mean() < 0.95
    # users off the plane's bounds take the full test
    off = end.copy()
    off[0, :5] = -10.0
    np.testing.assert_array_equal(m.blocked_rows(start, off),
                                  blocked_rows(start, off, bm, dtype=m.dtype, method="flat"))
