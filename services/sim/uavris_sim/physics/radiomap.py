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
        lo = np.array(self.lo_m, dtype=np.float64).reshape(-1, 3) if np.size(self.lo_m) == 0 else (
            np.array(self.lo_m, dtype=np.float64)
        )
        hi = np.array(self.hi_m, dtype=np.float64).reshape(-1, 3) if np.size(self.hi_m) == 0 else (
            np.array(self.hi_m, dtype=np.float64)
        )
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


def segments_blocked(start_m, end_m, buildings: BuildingMap, chunk: int = 32768, dtype=np.float32):
    """Whether each segment runs through the interior of any building (slab test).

    start_m, end_m: (..., 3) float, segment ends in m; broadcast together.
    buildings: the boxes.
    chunk: most (segment, building) pairs evaluated at once (bounds the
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
    between ``(near - s)/d`` and ``(far - s)/d``; the segment is blocked iff
    ``max(entries, 0) < min(exits, 1)``. Segments are grouped by the octant of
    their direction, so near/far faces are fixed per group (no per-pair
    min/max). A zero direction component gives an infinite inverse: +-inf
    when the start is off the slab's planes (the slab then holds for all or
    no t), NaN when it lies on one, and NaN compares False (not blocked), which
    is exactly the grazing case.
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
    nb = buildings.num_buildings
    s = start.reshape(-1, 3)
    n_seg = s.shape[0]
    blocked = np.zeros(n_seg, dtype=bool)
    if nb == 0 or n_seg == 0:
        return blocked.reshape(out_shape)

    eps = dtype.type(_T_TOLERANCE[dtype])
    e = end.reshape(-1, 3)
    d = e - s
    d += 0.0  # -0.0 -> +0.0, so a zero component has inverse +inf in the d >= 0 group
    with np.errstate(divide="ignore"):
        inv = (1.0 / d).astype(dtype)
    s_t = s.astype(dtype)
    lo_t = np.ascontiguousarray(buildings.lo_m.T, dtype=dtype)  # (3, NB)
    hi_t = np.ascontiguousarray(buildings.hi_m.T, dtype=dtype)

    neg = d < 0.0
    octant = neg[:, 0] * 1 + neg[:, 1] * 2 + neg[:, 2] * 4
    order = np.argsort(octant, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(octant, minlength=8))])

    nb_block = min(nb, int(chunk))
    rows = max(1, int(chunk) // nb_block)
    buf_in = np.empty((rows, nb_block), dtype)
    buf_out = np.empty((rows, nb_block), dtype)
    buf_tmp = np.empty((rows, nb_block), dtype)
    buf_cmp = np.empty((rows, nb_block), bool)
    # Full-size constants: numpy's maximum/minimum against a scalar is ~2x
    # slower than against an array of the same shape.
    zeros = np.zeros((rows, nb_block), dtype)
    ones = np.ones((rows, nb_block), dtype)

    with np.errstate(invalid="ignore"):  # 0 * inf -> NaN is intended (see docstring)
        for g in range(8):
            g0, g1 = int(bounds[g]), int(bounds[g + 1])
            if g0 == g1:
                continue
            idx = order[g0:g1]
            flip = [(g >> a) & 1 for a in range(3)]
            g_s, g_inv = s_t[idx], inv[idx]
            g_s64, g_e64 = s[idx], e[idx]
            g_blocked = np.zeros(idx.size, dtype=bool)
            for b0 in range(0, nb, nb_block):
                b1 = min(nb, b0 + nb_block)
                nbk = b1 - b0
                lo_b, hi_b = buildings.lo_m[b0:b1], buildings.hi_m[b0:b1]
                # (axis, near faces, far faces) still needed: a face whose time is
                # <= 0 (entry) or >= 1 (exit) for every pair of this block cannot
                # change the result and is skipped. For ground boxes and ends above
                # the ground this drops one z face (the floor), 3 of ~18 passes.
                near_terms, far_terms = [], []
                for a in range(3):
                    if flip[a]:  # d < 0: enter through hi, leave through lo
                        if not hi_b[:, a].min() >= g_s64[:, a].max():
                            near_terms.append((a, hi_t[a, b0:b1]))
                        if not lo_b[:, a].max() <= g_e64[:, a].min():
                            far_terms.append((a, lo_t[a, b0:b1]))
                    else:  # d >= 0 (strict tests keep the d = 0 NaN cases)
                        if not lo_b[:, a].max() < g_s64[:, a].min():
                            near_terms.append((a, lo_t[a, b0:b1]))
                        if not hi_b[:, a].min() > g_e64[:, a].max():
                            far_terms.append((a, hi_t[a, b0:b1]))
                for r0 in range(0, idx.size, rows):
                    r1 = min(idx.size, r0 + rows)
                    k = r1 - r0
                    t_in, t_out = buf_in[:k, :nbk], buf_out[:k, :nbk]
                    tmp, cmp = buf_tmp[:k, :nbk], buf_cmp[:k, :nbk]
                    for terms, acc, reduce_ in (
                        (near_terms, t_in, np.maximum),
                        (far_terms, t_out, np.minimum),
                    ):
                        for j, (a, face) in enumerate(terms):
                            target = acc if j == 0 else tmp
                            np.subtract(face, g_s[r0:r1, a, None], out=target)
                            target *= g_inv[r0:r1, a, None]
                            if j:
                                reduce_(acc, tmp, out=acc)
                    if near_terms:
                        np.maximum(t_in, zeros[:k, :nbk], out=t_in)
                    else:
                        t_in.fill(0.0)
                    if far_terms:
                        np.minimum(t_out, ones[:k, :nbk], out=t_out)
                    else:
                        t_out.fill(1.0)
                    t_in += eps  # demand an overlap longer than the tolerance
                    np.greater(t_out, t_in, out=cmp)
                    g_blocked[r0:r1] |= cmp.any(axis=1)
            blocked[idx] = g_blocked
    return blocked.reshape(out_shape)
