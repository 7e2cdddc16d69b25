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

# Up to this many (segment, box) pairs every pair is tested (culling would cost more).
_FLAT_MAX_PAIRS = 6000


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
    between ``(lo - s)/d`` and ``(hi - s)/d`` (entry the smaller, exit the larger);
    the segment is blocked iff ``max(entries, 0) + tol < min(exits, 1)``. A zero
    direction component gives an infinite inverse: +-inf when the start is off the
    slab's planes (the slab then holds for all or no t), NaN when it lies on one,
    and NaN compares False (not blocked), which is exactly the in-plane grazing case.
    Many segments are first culled on a uniform grid of cells (see :func:`_grid`):
    only the buildings registered in the cells a segment's shadow on the ground
    crosses, below the tallest roof, are tested, with the same arithmetic, so the
    answer does not depend on the batch.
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
    dtype = np.dtype(dtype)
    if dtype not in _T_TOLERANCE:
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    return blocked_unchecked(start.reshape(-1, 3), end.reshape(-1, 3), buildings, int(chunk),
                             dtype).reshape(out_shape)


def blocked_unchecked(start_m, end_m, buildings: BuildingMap, chunk: int = 32768,
                      dtype=np.float32, method: str | None = None) -> np.ndarray:
    """:func:`segments_blocked` on trusted (n, 3) float64 arrays (no checks, no broadcast).

    method: None picks by size; ``"flat"`` (every pair) or ``"culled"`` (grid) force
    one, for tests. Both evaluate the same float expression on every pair they keep
    and the culling only drops pairs that cannot block, so they give the same answer.
    Returns (n,) bool.
    """
    dtype = np.dtype(dtype)
    nb = buildings.num_buildings
    n = start_m.shape[0]
    if nb == 0 or n == 0:
        return np.zeros(n, dtype=bool)
    seg = _Segments(start_m, end_m, dtype)
    tol = dtype.type(_T_TOLERANCE[dtype])
    if method is None:
        method = "flat" if n * nb <= _FLAT_MAX_PAIRS else "culled"
    if method == "flat":
        return _flat(seg, buildings, tol, chunk)
    if method == "culled":
        return _culled(seg, buildings, tol, chunk)
    raise ValueError(f"method must be None, 'flat' or 'culled', got {method!r}")


class _NoErrstate:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


_NO_ERRSTATE = _NoErrstate()


class _Segments:
    """Per-segment arrays shared by the stages, one contiguous row per axis: (3, n).

    (Whole-array operations on rows run several times faster than on the strided
    columns of an (n, 3) array.)
    """

    def __init__(self, s: np.ndarray, e: np.ndarray, dtype: np.dtype):
        s64 = np.ascontiguousarray(s.T)
        e64 = np.ascontiguousarray(e.T)
        self.s64, self.e64, self.dtype = s64, e64, dtype
        d = e64 - s64
        d += 0.0  # -0.0 -> +0.0: a zero component then has inverse +inf
        self.d = d
        # Per-axis extremes of d, s, e: [max d, max s, max e, -min d, -min s, -min e].
        both = np.concatenate([d, s64, e64])  # (9, n)
        if s64.shape[1] <= 64:  # one reduction beats two for small batches
            ext = np.concatenate([both, -both]).max(axis=1).tolist()
        else:
            ext = both.max(axis=1).tolist() + (-both.min(axis=1)).tolist()
        self.ext = [ext[3 * i : 3 * i + 3] for i in range(6)]
        # a zero direction component (then 1/d = inf and 0 * inf = NaN, both intended)
        self.has_zero = bool((d == 0.0).any())
        with self.quiet():
            self.inv = (1.0 / d).astype(dtype)
        self.s = s64.astype(dtype)
        self.n = s64.shape[1]

    def quiet(self):
        """np.errstate for the slab arithmetic: only needed when some d_a is 0."""
        return np.errstate(divide="ignore", invalid="ignore") if self.has_zero else _NO_ERRSTATE


def _map_extremes(buildings: BuildingMap):
    """Per axis (max lo, min hi, max |face|) of the boxes, cached on the map."""
    ext = buildings._cache.get("extremes")
    if ext is None:
        lo, hi = buildings.lo_m, buildings.hi_m
        ext = [(float(lo[:, a].max()), float(hi[:, a].min()),
                float(max(np.abs(lo[:, a]).max(), np.abs(hi[:, a]).max()))) for a in range(3)]
        buildings._cache["extremes"] = ext
    return ext


def _axis_plan(seg: _Segments, buildings: BuildingMap):
    """Per axis (sense, skip_near, skip_far) for all these segments and boxes.

    sense: +1 if every segment has d_a > 0 (entry face lo, exit face hi), -1 if every
    d_a < 0 (entry hi, exit lo), 0 otherwise (per-pair min/max). A face is skipped
    only when its computed time is provably <= 0 (entry) or >= 1 (exit) for every
    pair, so that the clamps to [0, 1] decide exactly as if it were evaluated: the
    entry test is exact by monotone rounding; the exit test keeps a margin of a few
    ulps of the coordinates. For ground boxes under elevated segments this drops the
    floor. The answer never depends on which faces were skipped.
    """
    eps16 = 16.0 * float(np.finfo(seg.dtype).eps)
    plan = []
    for a, (lo_max, hi_min, face_abs) in enumerate(_map_extremes(buildings)):
        d_max, s_max, e_max = seg.ext[0][a], seg.ext[1][a], seg.ext[2][a]
        d_min, s_min, e_min = -seg.ext[3][a], -seg.ext[4][a], -seg.ext[5][a]
        if d_max < 0:
            sense = -1
        elif d_min > 0:
            sense = 1
        else:
            plan.append((0, False, False))
            continue
        margin = eps16 * (max(d_max, -d_min) + face_abs + max(s_max, -s_min))
        if sense < 0:  # near = hi, far = lo
            plan.append((sense, hi_min >= s_max, e_min - lo_max > margin))
        else:  # near = lo, far = hi
            plan.append((sense, lo_max <= s_min, hi_min - e_max > margin))
    return plan


def _box_faces(buildings: BuildingMap, dtype: np.dtype):
    """(lo, hi) as (3, NB + 1) rows in dtype; column NB is a NaN box that never blocks."""
    key = ("faces", dtype.str)
    cached = buildings._cache.get(key)
    if cached is None:
        nan = np.full((1, 3), np.nan)
        cached = (np.ascontiguousarray(np.vstack([buildings.lo_m, nan]).T, dtype=dtype),
                  np.ascontiguousarray(np.vstack([buildings.hi_m, nan]).T, dtype=dtype))
        buildings._cache[key] = cached
    return cached


def _hits(s, inv, lo, hi, plan, tol, dtype) -> np.ndarray:
    """The slab predicate on broadcast (segment, box) pairs.

    s, inv: per axis a column (r, 1) of segment starts and inverse directions;
    lo, hi: per axis box faces broadcasting against them (e.g. (NB,) or (r, W)).
    Returns (r, W) bool. The same expression on the same numbers in every caller.
    """
    near_t, far_t = [], []
    for a, (sense, skip_near, skip_far) in enumerate(plan):
        s_a, inv_a = s[a], inv[a]
        if sense == 0:
            t1 = lo[a] - s_a
            t1 *= inv_a
            t2 = hi[a] - s_a
            t2 *= inv_a
            near_t.append(np.minimum(t1, t2))
            far_t.append(np.maximum(t1, t2, out=t2))
            continue
        near, far = (lo[a], hi[a]) if sense > 0 else (hi[a], lo[a])
        for face, skip, acc in ((near, skip_near, near_t), (far, skip_far, far_t)):
            if not skip:
                t = face - s_a
                t *= inv_a
                acc.append(t)
    shape = None if near_t and far_t else np.broadcast_shapes(s[0].shape, lo[0].shape)
    t_in = _fold(np.maximum, near_t, 0.0, shape, dtype)
    t_out = _fold(np.minimum, far_t, 1.0, shape, dtype)
    t_in += tol
    return t_out > t_in


def _fold(fn, terms, bound, shape, dtype):
    """fn over the terms and the scalar bound, into the first term (in place)."""
    if not terms:
        return np.full(shape, bound, dtype)
    acc = terms[0]
    for t in terms[1:]:
        fn(acc, t, out=acc)
    return fn(acc, dtype.type(bound), out=acc)


def _flat(seg: _Segments, buildings: BuildingMap, tol, chunk: int) -> np.ndarray:
    """Every segment against every box, (segments, boxes) blocks of at most ``chunk`` pairs.

    Few whole-array operations: the small-batch path.
    """
    lo, hi = _box_faces(buildings, seg.dtype)
    nb = buildings.num_buildings
    plan = _axis_plan(seg, buildings)
    nb_block = min(nb, chunk)
    rows = max(1, chunk // nb_block)
    out = np.zeros(seg.n, dtype=bool)
    s_cols = seg.s[:, :, None]  # (3, n, 1)
    inv_cols = seg.inv[:, :, None]
    with seg.quiet():
        for r0 in range(0, seg.n, rows):
            r1 = min(seg.n, r0 + rows)
            s, inv = s_cols[:, r0:r1], inv_cols[:, r0:r1]
            for b0 in range(0, nb, nb_block):
                b1 = min(nb, b0 + nb_block)
                hit = _hits(s, inv, lo[:, b0:b1], hi[:, b0:b1], plan, tol, seg.dtype)
                out[r0:r1] |= hit.any(axis=1)
    return out


# --- grid culling --------------------------------------------------------------------


def _pitch(centres: np.ndarray) -> float:
    """Median spacing of the distinct centre coordinates (0 if fewer than two)."""
    u = np.unique(np.round(centres, 6))
    return float(np.median(np.diff(u))) if u.size > 1 else 0.0


@dataclass(frozen=True)
class _Grid:
    """Uniform cells over the buildings' ground footprints (cached per map).

    Each building is listed in every cell its footprint, grown by ``margin``, touches;
    table (cells + 1, W) holds building indices padded with NB (the NaN box); the
    last row is the empty cell. zlo/zhi: the buildings' height range, grown.
    """

    origin: np.ndarray  # (2,) m
    cell: np.ndarray  # (2,) m
    shape: tuple[int, int]
    table: np.ndarray
    lo: np.ndarray  # (3,) grown bounding box of all buildings
    hi: np.ndarray


def _grid(buildings: BuildingMap) -> _Grid:
    g = buildings._cache.get("grid")
    if g is not None:
        return g
    lo, hi = buildings.lo_m, buildings.hi_m
    nb = lo.shape[0]
    margin = 1e-2 + 1e-6 * float(np.abs(np.concatenate([lo, hi])).max())
    box_lo, box_hi = lo.min(axis=0) - margin, hi.max(axis=0) + margin
    ext = box_hi[:2] - box_lo[:2]
    base = float(np.sqrt(ext[0] * ext[1] / nb))
    options = [((base * f, base * f), box_lo[:2]) for f in (0.5, 0.7, 1.0, 1.4, 2.0)]
    centre = 0.5 * (lo + hi)
    pitch = (_pitch(centre[:, 0]), _pitch(centre[:, 1]))
    if min(pitch) > 0:
        # cell edges in the streets of a regular layout: one building per cell
        options.append((pitch, centre[:, :2].min(axis=0) - 0.5 * np.asarray(pitch)))
    best = None
    for cell, origin in options:
        cell = np.maximum(np.asarray(cell, dtype=np.float64), 1e-3 * max(ext.max(), 1.0))
        origin = np.asarray(origin, dtype=np.float64)
        origin = origin - np.ceil(np.maximum(origin - box_lo[:2], 0.0) / cell) * cell
        shape = np.ceil((box_hi[:2] - origin) / cell).astype(int)
        if shape.prod() > 1 << 20:
            continue
        i0 = np.clip(np.floor((lo[:, :2] - margin - origin) / cell), 0, shape - 1).astype(int)
        i1 = np.clip(np.floor((hi[:, :2] + margin - origin) / cell), 0, shape - 1).astype(int)
        count = np.zeros(shape, dtype=int)
        for b in range(nb):
            count[i0[b, 0] : i1[b, 0] + 1, i0[b, 1] : i1[b, 1] + 1] += 1
        width = int(count.max())
        cost = width * float(np.sum(1.0 / cell))  # pairs per metre of segment
        if best is None or cost < best[0]:
            best = (cost, cell, origin, tuple(int(v) for v in shape), i0, i1, width)
    _, cell, origin, shape, i0, i1, width = best
    table = np.full((shape[0] * shape[1] + 1, width), nb, dtype=np.intp)
    fill = np.zeros(shape[0] * shape[1] + 1, dtype=int)
    for b in range(nb):
        for ix in range(i0[b, 0], i1[b, 0] + 1):
            for iy in range(i0[b, 1], i1[b, 1] + 1):
                c = ix * shape[1] + iy
                table[c, fill[c]] = b
                fill[c] += 1
    table.setflags(write=False)
    g = _Grid(origin, cell, shape, table, box_lo, box_hi)
    buildings._cache["grid"] = g
    return g


def _cell_faces(buildings: BuildingMap, g: _Grid, dtype: np.dtype):
    """(6 W, cells + 1) dtype: rows a*W.. the lo faces of axis a, (3+a)*W.. the hi faces,
    per cell slot (NaN = no box), cached. One gather fetches every face of a pair."""
    key = ("cell_faces", dtype.str)
    cached = buildings._cache.get(key)
    if cached is None:
        lo_f, hi_f = _box_faces(buildings, dtype)
        table_t = g.table.T  # (W, cells + 1)
        cached = np.ascontiguousarray(np.concatenate([lo_f[:, table_t], hi_f[:, table_t]])
                                      .reshape(-1, table_t.shape[1]))
        buildings._cache[key] = cached
    return cached


def _culled(seg: _Segments, buildings: BuildingMap, tol, chunk: int) -> np.ndarray:
    """Grid-culled slab test: each segment against the buildings of the cells it crosses.

    Each segment is clipped to the buildings' grown bounding box. Stage 1 tests the
    buildings of the cell holding its lower end (a handset in a street or a RIS on a
    facade is most often blocked right there); stage 2 walks the remaining segments'
    cells (:func:`_cells`). Pairs are laid out (slots, segments), segments innermost.
    """
    g = _grid(buildings)
    out = np.zeros(seg.n, dtype=bool)
    # Clip to the grown bounding box, per axis on contiguous rows (float64; a NaN from
    # a segment in a face plane is ignored, which only keeps more).
    s_t, d_t = seg.s64, seg.d
    t_lo, t_hi = np.zeros(seg.n), np.ones(seg.n)
    with np.errstate(divide="ignore", invalid="ignore"):
        for ax in range(3):
            inv = 1.0 / d_t[ax]
            t1 = (g.lo[ax] - s_t[ax]) * inv
            t2 = (g.hi[ax] - s_t[ax]) * inv
            np.fmax(t_lo, np.fmin(t1, t2), out=t_lo)
            np.fmin(t_hi, np.fmax(t1, t2), out=t_hi)
    keep = t_lo <= t_hi
    if keep.all():
        idx = np.arange(seg.n)
    else:
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            return out
        t_lo, t_hi = np.take(t_lo, idx), np.take(t_hi, idx)
        s_t, d_t = np.take(s_t, idx, axis=1), np.take(d_t, idx, axis=1)
    # clipped ends in cell units, (2, m) rows: a at t_lo, b at t_hi
    a = (s_t[:2] + t_lo * d_t[:2] - g.origin[:, None]) / g.cell[:, None]
    b = (s_t[:2] + t_hi * d_t[:2] - g.origin[:, None]) / g.cell[:, None]
    nx, ny = g.shape
    faces = _cell_faces(buildings, g, seg.dtype)  # (6 W, cells + 1)
    width = faces.shape[0] // 6
    plan = _axis_plan(seg, buildings)
    seg_rows = np.concatenate([seg.s, seg.inv])  # (6, n)

    def test(rows, cells):
        """rows (m,) segments; cells (..., m) cell ids -> (m,) bool, any building hit."""
        m = rows.shape[0]
        sv = np.take(seg_rows, rows, axis=1)
        fv = np.take(faces, cells.reshape(-1), axis=1).reshape(6, -1, m)
        return _hits(sv[:3], sv[3:], fv[:3], fv[3:], plan, tol, seg.dtype).any(axis=0)

    with np.errstate(invalid="ignore"):
        # stage 1: the cell of the lower end, and the cell one cell-length further along
        # the segment (toward the higher end)
        desc = d_t[2] < 0
        low, high = np.where(desc, b, a), np.where(desc, a, b)
        step = high - low
        step /= np.maximum(np.abs(step).max(axis=0), 1.0)  # at most one cell per axis
        step += low
        pts = np.stack([low, step], axis=1)  # (2 axes, 2 points, m)
        cx = np.minimum(np.maximum(np.floor(pts[0]), 0.0), nx - 1.0)
        cy = np.minimum(np.maximum(np.floor(pts[1]), 0.0), ny - 1.0)
        cx *= ny
        cx += cy
        hit = test(idx, cx.astype(np.intp))
        np.put(out, np.compress(hit, idx), True)
        miss = ~hit
        idx = np.compress(miss, idx)
        a, b = np.compress(miss, a, axis=1), np.compress(miss, b, axis=1)
        # stage 2: every cell crossed
        x_major = np.abs(b[0] - a[0]) >= np.abs(b[1] - a[1])
        for sel, p, q, n_p, n_q, st_p, st_q in ((x_major, 0, 1, nx, ny, ny, 1),
                                                (~x_major, 1, 0, ny, nx, 1, ny)):
            sub = np.flatnonzero(sel)
            if not sub.size:
                continue
            ends = [np.take(v[i], sub) for v, i in ((a, p), (b, p), (a, q), (b, q))]
            for rows, cells in _cells(*ends, n_p, n_q, st_p, st_q, nx * ny,
                                      max(1, chunk // width)):
                r = np.take(idx, np.take(sub, rows))
                np.put(out, np.compress(test(r, cells), r), True)
    return out


def _cells(pa, pb, qa, qb, n_p: int, n_q: int, stride_p: int, stride_q: int, empty: int,
           max_slots: int):
    """Cells crossed by 2D segments whose major axis (in cell units) is p.

    pa, pb, qa, qb: (m,) segment ends in cell units. A segment crosses columns
    floor(min p)..floor(max p); with |dq/dp| <= 1 it meets at most two rows in
    each (its q-range over a column is at most one cell long). Adjacent columns use
    the same q at their common edge, so rounding skips no cell; the buildings' grown
    footprints absorb the rest. Segments are grouped by column count (powers of two)
    so the padding stays below 2x, in blocks of at most ``max_slots`` cells.
    Yields (rows (mb,) indices into the inputs, cells (2, cmax, mb) ids, ``empty`` = none).
    """
    swap = pb < pa
    p0, p1 = np.where(swap, pb, pa), np.where(swap, pa, pb)
    q0, q1 = np.where(swap, qb, qa), np.where(swap, qa, qb)
    span = p1 - p0
    slope = np.divide(q1 - q0, span, out=np.zeros_like(span), where=span > 0)
    i0 = np.maximum(np.floor(p0), 0.0)
    i1 = np.minimum(np.floor(p1), n_p - 1.0)
    count = (i1 - i0).astype(np.intp) + 1
    packed = np.stack([p0, p1, q0, slope, i0, i1])  # (6, m)
    bucket = np.ceil(np.log2(count)).astype(np.intp)  # 1, 2, 3-4, 5-8, ...
    for bk in np.unique(bucket).tolist():
        members = np.flatnonzero(bucket == bk)
        cmax = int(np.take(count, members).max())
        step = max(1, max_slots // (2 * cmax))
        for start in range(0, members.shape[0], step):
            rows = members[start : start + step]
            p0r, p1r, q0r, slr, i0r, i1r = np.take(packed, rows, axis=1)
            # q at the column edges, clamped to the segment: cmax + 1 edges
            edge = i0r + np.arange(cmax + 1.0)[:, None]
            qe = np.minimum(np.maximum(edge, p0r), p1r)
            qe -= p0r
            qe *= slr
            qe += q0r
            fe = np.minimum(np.maximum(np.floor(qe), 0.0), n_q - 1.0)
            r_lo = np.minimum(fe[:-1], fe[1:])
            r_hi = np.maximum(fe[:-1], fe[1:])
            col = edge[:-1]
            cells = np.empty((2,) + col.shape)
            np.multiply(col, stride_p, out=cells[0])
            cells[0] += r_lo * stride_q
            cells[1] = np.where(r_hi > r_lo, cells[0] + stride_q, empty)
            invalid = col > i1r
            np.putmask(cells[0], invalid, empty)
            np.putmask(cells[1], invalid, empty)
            yield rows, cells.astype(np.intp)
