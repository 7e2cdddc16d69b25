"""3D radio map: buildings as boxes, LoS as segment-box intersection (seed Sec. II.C).

The seed models the city as cubes and calls a link NLoS when the segment
joining its two ends "penetrates" one of them (Remark 1). Here a building is
an axis-aligned box, and a segment is blocked iff it runs through the box
interior over a positive length: grazing a face, an edge or a corner, or
starting on a facade and leaving outward, is not blocked.

Synthetic cities follow ITU-R P.1410 (alpha = built-up land ratio, beta =
buildings per km^2, gamma = Rayleigh height scale; urban 0.3 / 500 / 15 m as
in Al-Hourani, Kandeepan, Lardner, IEEE WCL 2014), built on the usual regular
grid of square buildings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ITU-R P.1410 urban parameters (Al-Hourani et al. 2014).
URBAN_BUILT_UP_RATIO = 0.3
URBAN_BUILDINGS_PER_KM2 = 500.0
URBAN_HEIGHT_SCALE_M = 15.0

# Generated heights below this are raised to it so every box has volume
# (a Rayleigh draw is that small with probability ~2e-7 for gamma = 15 m).
_MIN_GENERATED_HEIGHT_M = 0.01

# Intersections shorter than this fraction of the segment are ignored, so that
# touching cases stay "not blocked" despite rounding (float32: 0.5 mm on a
# 500 m link; float64: 50 nm).
_T_TOLERANCE = {np.dtype(np.float32): 1e-6, np.dtype(np.float64): 1e-10}

_LIST_KEYS = ("x_min_m", "x_max_m", "y_min_m", "y_max_m", "height_m")


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class BuildingMap:
    """Axis-aligned boxes, one per building.

    lo_m, hi_m: (NB, 3) float64, the (x, y, z) minimum and maximum corners in
    m, lo < hi on every axis. Buildings from :meth:`from_list` or the
    generator stand on the ground (z from 0 to the height). Stored as
    read-only copies.
    """

    lo_m: np.ndarray
    hi_m: np.ndarray

    def __post_init__(self):
        lo = np.array(self.lo_m, dtype=np.float64)
        hi = np.array(self.hi_m, dtype=np.float64)
        if lo.size == 0:
            lo = lo.reshape(0, 3)
        if hi.size == 0:
            hi = hi.reshape(0, 3)
        if lo.ndim != 2 or lo.shape[1] != 3:
            raise ValueError(f"lo_m must have shape (NB, 3), got {lo.shape}")
        if hi.shape != lo.shape:
            raise ValueError(f"hi_m must have the shape of lo_m {lo.shape}, got {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("lo_m and hi_m must be finite")
        bad = np.nonzero(~np.all(lo < hi, axis=1))[0]
        if bad.size:
            raise ValueError(f"need lo_m < hi_m on every axis; building {int(bad[0])} violates it")
        object.__setattr__(self, "lo_m", _readonly(lo))
        object.__setattr__(self, "hi_m", _readonly(hi))
        # Derived acceleration tables for segments_blocked, built on first use.
        object.__setattr__(self, "_cache", {})

    @property
    def num_buildings(self) -> int:
        return int(self.lo_m.shape[0])

    def __eq__(self, other) -> bool:
        if not isinstance(other, BuildingMap):
            return NotImplemented
        return np.array_equal(self.lo_m, other.lo_m) and np.array_equal(self.hi_m, other.hi_m)

    __hash__ = None  # mutable-looking arrays inside; compare with ==

    @classmethod
    def empty(cls) -> "BuildingMap":
        return cls(np.zeros((0, 3)), np.zeros((0, 3)))

    @classmethod
    def from_list(cls, boxes) -> "BuildingMap":
        """From dicts ``{x_min_m, x_max_m, y_min_m, y_max_m, height_m}`` (ground boxes).

        An optional ``z_min_m`` (default 0) lifts a box off the ground. Missing
        keys raise ValueError naming the box index and the key.
        """
        boxes = list(boxes)
        lo = np.zeros((len(boxes), 3))
        hi = np.zeros((len(boxes), 3))
        for i, box in enumerate(boxes):
            try:
                lo[i] = (box["x_min_m"], box["y_min_m"], box.get("z_min_m", 0.0))
                hi[i] = (box["x_max_m"], box["y_max_m"], box["height_m"])
            except KeyError as err:
                raise ValueError(f"building {i}: missing key {err.args[0]!r}") from None
            except (TypeError, ValueError):
                raise ValueError(f"building {i}: values must be numbers") from None
        return cls(lo, hi)

    def to_list(self) -> list[dict]:
        """Inverse of :meth:`from_list`; ``z_min_m`` only for boxes off the ground."""
        out = []
        for lo, hi in zip(self.lo_m, self.hi_m):
            box = dict(zip(_LIST_KEYS, (lo[0], hi[0], lo[1], hi[1], hi[2])))
            box = {k: float(v) for k, v in box.items()}
            if lo[2] != 0.0:
                box["z_min_m"] = float(lo[2])
            out.append(box)
        return out


def generate_buildings_itu_p1410(
    area_x_m: float,
    area_y_m: float,
    built_up_ratio: float = URBAN_BUILT_UP_RATIO,
    buildings_per_km2: float = URBAN_BUILDINGS_PER_KM2,
    height_scale_m: float = URBAN_HEIGHT_SCALE_M,
    rng: np.random.Generator | None = None,
    keep_out_xy_m=None,
    max_height_m: float | None = None,
    origin_m=(0.0, 0.0),
) -> BuildingMap:
    """A city with ITU-R P.1410 statistics on a regular grid.

    Square buildings of side ``W = 1000 sqrt(alpha/beta)`` m, separated by
    streets of width ``S = 1000/sqrt(beta) - W`` m (grid pitch
    ``1000/sqrt(beta)``, so a full cell is built up to exactly alpha). As many
    whole cells as fit are laid out per axis, centred in the area; heights are
    i.i.d. Rayleigh with scale gamma, clipped to ``max_height_m``.

    area_x_m, area_y_m: area size in m (> 0); the area is
    ``[origin_x, origin_x + area_x] x [origin_y, origin_y + area_y]``.
    built_up_ratio: alpha in (0, 1). buildings_per_km2: beta > 0.
    height_scale_m: gamma > 0 in m.
    rng: numpy Generator for the heights (one draw per grid cell, taken before
    keep-out removal, so removing buildings does not change the others).
    keep_out_xy_m: optional (R, 4) rectangles ``(x_min, y_min, x_max, y_max)``
    in m; a building whose footprint overlaps one with positive area (or
    strictly contains a degenerate point rectangle) is removed.
    max_height_m: optional height cap in m (> 0).
    origin_m: (2,) south-west corner of the area in m.
    """
    for name, v in (("area_x_m", area_x_m), ("area_y_m", area_y_m)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    if not (0.0 < built_up_ratio < 1.0):
        raise ValueError(f"built_up_ratio must lie in (0, 1), got {built_up_ratio!r}")
    if not (np.isfinite(buildings_per_km2) and buildings_per_km2 > 0):
        raise ValueError(f"buildings_per_km2 must be > 0, got {buildings_per_km2!r}")
    if not (np.isfinite(height_scale_m) and height_scale_m > 0):
        raise ValueError(f"height_scale_m must be > 0, got {height_scale_m!r}")
    if max_height_m is not None and not (max_height_m > 0):
        raise ValueError(f"max_height_m must be > 0, got {max_height_m!r}")
    if rng is None:
        raise ValueError("rng (a numpy Generator) is required")
    origin = np.asarray(origin_m, dtype=np.float64)
    if origin.shape != (2,) or not np.all(np.isfinite(origin)):
        raise ValueError("origin_m must be 2 finite numbers")

    side = 1000.0 * np.sqrt(built_up_ratio / buildings_per_km2)
    pitch = 1000.0 / np.sqrt(buildings_per_km2)  # side + street width
    counts = [int(np.floor(a / pitch + 1e-9)) for a in (area_x_m, area_y_m)]
    centres = [
        origin[i] + 0.5 * (a - n * pitch) + (np.arange(n) + 0.5) * pitch
        for i, (a, n) in enumerate(zip((area_x_m, area_y_m), counts))
    ]
    cx, cy = (c.ravel() for c in np.meshgrid(centres[0], centres[1], indexing="ij"))
    heights = rng.rayleigh(scale=height_scale_m, size=cx.size)
    if max_height_m is not None:
        heights = np.minimum(heights, max_height_m)
    heights = np.maximum(heights, _MIN_GENERATED_HEIGHT_M)

    lo = np.stack([cx - side / 2, cy - side / 2, np.zeros_like(cx)], axis=1)
    hi = np.stack([cx + side / 2, cy + side / 2, heights], axis=1)
    if keep_out_xy_m is not None:
        rect = np.asarray(keep_out_xy_m, dtype=np.float64).reshape(-1, 4)
        if not np.all(np.isfinite(rect)) or np.any(rect[:, 2:] < rect[:, :2]):
            raise ValueError(
                "keep_out_xy_m rows must be finite (x_min, y_min, x_max, y_max) with max >= min"
            )
        overlap = (
            (lo[:, None, 0] < rect[None, :, 2])
            & (hi[:, None, 0] > rect[None, :, 0])
            & (lo[:, None, 1] < rect[None, :, 3])
            & (hi[:, None, 1] > rect[None, :, 1])
        ).any(axis=1)
        lo, hi = lo[~overlap], hi[~overlap]
    return BuildingMap(lo, hi)


# --- segment test ---------------------------------------------------------------------

# Below this many buildings the flat test is as fast as the two-level one.
_FLAT_MAX_BUILDINGS = 24
# Target buildings per tile of the two-level test (measured best for ~100-2000).
_BUILDINGS_PER_TILE = 12


def segments_blocked(start_m, end_m, buildings: BuildingMap, chunk: int = 32768, dtype=np.float32):
    """Whether each segment runs through the interior of any building (slab test).

    start_m, end_m: (..., 3) float, segment ends in m; broadcast together.
    buildings: the boxes.
    chunk: most (segment, box) pairs evaluated at once (bounds the
    temporaries to a few x chunk elements; the default fits in L2 cache).
    dtype: float32 (default, fast) or float64 for the per-pair arithmetic.
    Returns (...) bool, True = blocked (NLoS).

    Semantics: with P(t) = start + t (end - start), t in [0, 1], the segment
    is blocked iff ``{t : P(t) in the open box}`` has length above a small
    tolerance (1e-6 of the segment in float32, 1e-10 in float64). So grazing
    a face, an edge or a corner, and a segment that starts on a facade and
    leaves outward, are not blocked; a segment inside a box is. A degenerate
    segment (start == end) is blocked iff the point is strictly inside a box.

    Method: per axis, the open slab ``lo < P_a(t) < hi`` is the t-interval
    between ``(near - s)/d`` and ``(far - s)/d``, where near/far are the faces
    met first/last given the sign of d; the segment is blocked iff
    ``max(entries, 0) + tol < min(exits, 1)``. A zero direction component
    gives an infinite inverse: +-inf when the start is off the slab's planes
    (the slab then holds for all or no t), NaN when it lies on one, and NaN
    compares False (not blocked), which is exactly the in-plane grazing case.
    With more than 24 buildings the test is two-level: buildings are grouped
    into ~12-building tiles on an x/y quantile grid, segments are first tested
    against each tile's bounding box (grown by a margin, so no candidate is
    lost), and only candidate (segment, tile) pairs are tested exactly.
    """
    start = np.asarray(start_m, dtype=np.float64)
    end = np.asarray(end_m, dtype=np.float64)
    if start.shape[-1:] != (3,) or end.shape[-1:] != (3,):
        raise ValueError("start_m and end_m must have shape (..., 3)")
    start, end = np.broadcast_arrays(start, end)
    out_shape = start.shape[:-1]
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))):
        raise ValueError("start_m and end_m must be finite")
    if int(chunk) < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk!r}")
    chunk = int(chunk)
    dtype = np.dtype(dtype)
    if dtype not in _T_TOLERANCE:
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    nb = buildings.num_buildings
    s = start.reshape(-1, 3)
    if nb == 0 or s.shape[0] == 0:
        return np.zeros(out_shape, dtype=bool)
    seg = _Segments(s, end.reshape(-1, 3), dtype)
    tol = dtype.type(_T_TOLERANCE[dtype])
    if nb <= _FLAT_MAX_BUILDINGS:
        hit = _octant_slab(seg, buildings.lo_m, buildings.hi_m, tol, chunk, pairs=False)
    else:
        hit = _two_level(seg, buildings, tol, chunk)
    return hit.reshape(out_shape)


class _Segments:
    """Per-segment arrays shared by the stages (n segments)."""

    def __init__(self, s: np.ndarray, e: np.ndarray, dtype: np.dtype):
        self.s64, self.e64, self.dtype = s, e, dtype
        d = e - s
        d += 0.0  # -0.0 -> +0.0: a zero component then has inverse +inf and sign "+"
        with np.errstate(divide="ignore"):
            self.inv = (1.0 / d).astype(dtype)
        self.s = s.astype(dtype)
        self.flip = d < 0.0  # (n, 3): enter through hi, leave through lo
        self.n = s.shape[0]


def _skip_faces(flip_a: np.ndarray, s_a, e_a, lo_a, hi_a):
    """(skip_near, skip_far) for axis a over all given segments and boxes.

    A face can be dropped when its time is <= 0 (entry) or >= 1 (exit) for
    every pair, since the clamps to [0, 1] then decide. For ground boxes and
    segment ends above the ground this drops the floor: 3-4 of ~20 passes.
    Strict tests where d can be 0 keep the NaN (in-plane) cases.
    """
    if flip_a.all():  # d < 0: near = hi, far = lo
        return bool(hi_a.min() >= s_a.max()), bool(lo_a.max() <= e_a.min())
    if not flip_a.any():  # d >= 0: near = lo, far = hi
        return bool(lo_a.max() < s_a.min()), bool(hi_a.min() > e_a.max())
    return False, False


def _octant_slab(seg: _Segments, lo64, hi64, tol, chunk: int, pairs: bool):
    """Flat slab test of every segment against every box.

    lo64, hi64: (NB, 3) float64 box corners. tol: tolerance in t.
    Returns (n,) bool (any box) or, with pairs, (n, NB) bool per pair.
    Segments are grouped by the octant of their direction so the near and far
    faces are fixed per group: no per-pair min/max of the two slab times.
    Blocks are (boxes, segments): segments run along the contiguous axis, which
    stays long even for few boxes (numpy is slow on short inner loops).
    """
    dtype = seg.dtype
    nb = lo64.shape[0]
    lo_c = lo64.astype(dtype)[:, :, None]  # (NB, 3, 1): per-box columns
    hi_c = hi64.astype(dtype)[:, :, None]
    s_rows = np.ascontiguousarray(seg.s.T)  # (3, n)
    inv_rows = np.ascontiguousarray(seg.inv.T)
    f = seg.flip.view(np.uint8)
    octant = f[:, 0] | (f[:, 1] << 1) | (f[:, 2] << 2)  # uint8: radix argsort
    order = np.argsort(octant, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(octant, minlength=8))])
    out = np.zeros((seg.n, nb) if pairs else seg.n, dtype=bool)

    nb_block = min(nb, chunk)
    cols = max(1, chunk // nb_block)
    buf_in, buf_out, buf_tmp = (np.empty((nb_block, cols), dtype) for _ in range(3))
    buf_cmp = np.empty((nb_block, cols), bool)
    # Full-size constants: maximum/minimum against a scalar is ~2x slower.
    zeros, ones = np.zeros((nb_block, cols), dtype), np.ones((nb_block, cols), dtype)

    with np.errstate(invalid="ignore"):  # 0 * inf -> NaN is intended
        for g in range(8):
            g0, g1 = int(bounds[g]), int(bounds[g + 1])
            if g0 == g1:
                continue
            idx = order[g0:g1]
            flip = [(g >> a) & 1 for a in range(3)]
            g_s, g_inv = s_rows[:, idx], inv_rows[:, idx]
            g_s64, g_e64 = seg.s64[idx], seg.e64[idx]
            g_any = None if pairs else np.zeros(idx.size, dtype=bool)
            for b0 in range(0, nb, nb_block):
                b1 = min(nb, b0 + nb_block)
                nbk = b1 - b0
                near_terms, far_terms = [], []
                for a in range(3):
                    skip_near, skip_far = _skip_faces(
                        np.full(1, bool(flip[a])), g_s64[:, a], g_e64[:, a],
                        lo64[b0:b1, a], hi64[b0:b1, a],
                    )
                    near, far = (hi_c, lo_c) if flip[a] else (lo_c, hi_c)
                    if not skip_near:
                        near_terms.append((a, near[b0:b1, a]))
                    if not skip_far:
                        far_terms.append((a, far[b0:b1, a]))
                for c0 in range(0, idx.size, cols):
                    c1 = min(idx.size, c0 + cols)
                    k = c1 - c0
                    t_in, t_out = buf_in[:nbk, :k], buf_out[:nbk, :k]
                    tmp, cmp = buf_tmp[:nbk, :k], buf_cmp[:nbk, :k]
                    for terms, acc, reduce_ in (
                        (near_terms, t_in, np.maximum),
                        (far_terms, t_out, np.minimum),
                    ):
                        for j, (a, face) in enumerate(terms):
                            target = acc if j == 0 else tmp
                            np.subtract(face, g_s[a, c0:c1], out=target)
                            target *= g_inv[a, c0:c1]
                            if j:
                                reduce_(acc, tmp, out=acc)
                    if near_terms:
                        np.maximum(t_in, zeros[:nbk, :k], out=t_in)
                    else:
                        t_in.fill(0.0)
                    if far_terms:
                        np.minimum(t_out, ones[:nbk, :k], out=t_out)
                    else:
                        t_out.fill(1.0)
                    t_in += tol
                    np.greater(t_out, t_in, out=cmp)
                    if pairs:
                        out[idx[c0:c1], b0:b1] = cmp.T
                    else:
                        g_any[c0:c1] |= np.logical_or.reduce(cmp, axis=0)
            if not pairs:
                out[idx] = g_any
    return out


def _tiles(buildings: BuildingMap, dtype: np.dtype):
    """Tile tables of the two-level test, cached on the map per dtype.

    Returns (box_lo, box_hi, near, far): the tiles' grown bounding boxes
    (T, 3) float64, and per axis a (Tb, 2T) table whose column j (j + T) holds
    the lo (hi) faces of tile j's buildings, padded with NaN (a NaN box never
    blocks: every comparison with NaN is False).
    """
    key = ("tiles", dtype.str)
    cached = buildings._cache.get(key)
    if cached is not None:
        return cached
    lo, hi = buildings.lo_m, buildings.hi_m
    centre = 0.5 * (lo + hi)
    per_axis = max(1, int(round(np.sqrt(lo.shape[0] / _BUILDINGS_PER_TILE))))
    groups = []
    for column in np.array_split(np.argsort(centre[:, 0], kind="stable"), per_axis):
        by_y = column[np.argsort(centre[column, 1], kind="stable")]
        groups += [g for g in np.array_split(by_y, per_axis) if g.size]
    n_tiles, width = len(groups), max(g.size for g in groups)
    t_lo = np.full((n_tiles, width, 3), np.nan)
    t_hi = np.full((n_tiles, width, 3), np.nan)
    box_lo, box_hi = np.empty((n_tiles, 3)), np.empty((n_tiles, 3))
    for j, g in enumerate(groups):
        t_lo[j, : g.size], t_hi[j, : g.size] = lo[g], hi[g]
        box_lo[j], box_hi[j] = lo[g].min(axis=0), hi[g].max(axis=0)
    # Grow the tile boxes well past float32 rounding so the coarse test keeps
    # every segment that enters a building.
    margin = 1e-3 + 1e-5 * float(np.abs(np.concatenate([lo, hi])).max())
    near = [np.ascontiguousarray(np.concatenate([t_lo[:, :, a], t_hi[:, :, a]]).T, dtype=dtype)
            for a in range(3)]
    far = [np.ascontiguousarray(np.concatenate([t_hi[:, :, a], t_lo[:, :, a]]).T, dtype=dtype)
           for a in range(3)]
    cached = (box_lo - margin, box_hi + margin, near, far)
    buildings._cache[key] = cached
    return cached


def _two_level(seg: _Segments, buildings: BuildingMap, tol, chunk: int) -> np.ndarray:
    box_lo, box_hi, near_tab, far_tab = _tiles(buildings, seg.dtype)
    n_tiles = box_lo.shape[0]
    # Coarse: which tiles' grown boxes does each segment enter (tolerance 0)?
    cand = _octant_slab(seg, box_lo, box_hi, seg.dtype.type(0.0), chunk, pairs=True)
    seg_idx, tile_idx = np.nonzero(cand)
    out = np.zeros(seg.n, dtype=bool)
    if seg_idx.size == 0:
        return out
    dtype = seg.dtype
    width = near_tab[0].shape[0]
    lo64, hi64 = buildings.lo_m, buildings.hi_m
    # Fine: (Tb, pairs) layout, so the per-pair values are rows and every
    # operation runs along a long contiguous axis.
    terms = []
    for a in range(3):
        skip_near, skip_far = _skip_faces(
            seg.flip[:, a], seg.s64[:, a], seg.e64[:, a], lo64[:, a], hi64[:, a]
        )
        terms.append((a, not skip_near, not skip_far))
    cols = max(1, chunk // width)
    n_pairs = seg_idx.size
    zeros = np.zeros((width, min(cols, n_pairs)), dtype)
    ones = np.ones((width, min(cols, n_pairs)), dtype)
    with np.errstate(invalid="ignore"):
        for p0 in range(0, n_pairs, cols):
            p1 = min(n_pairs, p0 + cols)
            ii, jj = seg_idx[p0:p1], tile_idx[p0:p1]
            t_in = t_out = None
            for a, use_near, use_far in terms:
                col = jj + n_tiles * seg.flip[ii, a]  # picks lo or hi faces per pair
                s_a, inv_a = seg.s[ii, a], seg.inv[ii, a]
                if use_near:
                    t = np.take(near_tab[a], col, axis=1)
                    t -= s_a
                    t *= inv_a
                    t_in = t if t_in is None else np.maximum(t_in, t, out=t_in)
                if use_far:
                    t = np.take(far_tab[a], col, axis=1)
                    t -= s_a
                    t *= inv_a
                    t_out = t if t_out is None else np.minimum(t_out, t, out=t_out)
            k = p1 - p0
            if t_in is None:
                t_in = np.zeros((width, k), dtype)
            else:
                np.maximum(t_in, zeros[:, :k], out=t_in)
            if t_out is None:
                t_out = np.ones((width, k), dtype)
            else:
                np.minimum(t_out, ones[:, :k], out=t_out)
            t_in += tol
            hit = np.logical_or.reduce(t_out > t_in, axis=0)
            out[ii[hit]] = True
    return out
