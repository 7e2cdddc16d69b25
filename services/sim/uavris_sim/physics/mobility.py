"""User mobility: a heading random walk, or recorded traces (seed Sec. II.C).

The seed moves users along social-network GPS traces but gives no data set;
the default is a random walk with a persistent heading (each slot the heading
turns by a Gaussian angle and the user walks ``speed * slot`` metres), and
:class:`TraceMobility` replays a CSV of ``t_s,user,x_m,y_m`` samples.

The walk is confined to a rectangle, its *region*: the whole area, or a hot-spot
square inside it (``users.region``). Users start uniformly in the region with uniform
headings (:func:`start_positions`); mirror reflection at the edges preserves that
uniform distribution (a billiard in a box keeps the uniform measure on position and
heading), so a hot-spot's users stay spread over it for the whole episode instead of
drifting.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .rng import RandomSource

TRACE_COLUMNS = ("t_s", "user", "x_m", "y_m")


def _reflect(x: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Fold x into [lo, hi] by mirror reflections; also whether the count is odd.

    The unfolded line maps to the area by a triangle wave of period 2L, which
    handles any number of bounces in one step (steps longer than the area).
    """
    span = hi - lo
    rel = x - lo
    k = np.floor(rel / span)
    u = rel - k * span  # in [0, span]
    odd = np.floor(0.5 * k) * 2.0 != k  # k is integral; cheaper than k % 2
    folded = np.where(odd, hi - u, lo + u)
    return np.minimum(np.maximum(folded, lo), hi), odd


def start_positions(uniform, region_min_m, region_max_m) -> np.ndarray:
    """Users' start positions, uniform over their region.

    uniform: (B, K, 2) float U[0, 1) draws (one per coordinate).
    region_min_m, region_max_m: (2,) float, the region's corners in m (the area, or
    a hot-spot square), max > min.
    Returns (B, K, 2) float64 ``region_min + uniform * (region_max - region_min)``.
    """
    u = np.asarray(uniform, dtype=np.float64)
    if u.ndim != 3 or u.shape[-1] != 2:
        raise ValueError(f"uniform must have shape (B, K, 2), got {u.shape}")
    if not np.all((u >= 0.0) & (u < 1.0)):
        raise ValueError("uniform must lie in [0, 1)")
    lo = np.asarray(region_min_m, dtype=np.float64)
    hi = np.asarray(region_max_m, dtype=np.float64)
    if lo.shape != (2,) or hi.shape != (2,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
        raise ValueError("region_min_m and region_max_m must be 2 finite numbers each")
    if not np.all(hi > lo):
        raise ValueError("region_max_m must exceed region_min_m on both axes")
    return start_unchecked(u, lo, hi)


def start_unchecked(uniform, region_min_m, region_max_m) -> np.ndarray:
    """:func:`start_positions` on trusted float64 arrays."""
    return region_min_m + uniform * (region_max_m - region_min_m)


def random_walk_step(
    position_m,
    heading_rad,
    speed_mps,
    slot_s: float,
    turn_std_rad: float,
    area_min_m,
    area_max_m,
    rng: RandomSource,
):
    """One slot of the heading random walk, reflected at the area bounds.

    position_m: (B, K, 2) float, user positions in m.
    heading_rad: (B, K) float, headings in rad (0 = +x, pi/2 = +y).
    speed_mps: (B, K) float (broadcastable), walking speeds in m/s, >= 0.
    slot_s: slot length in s, > 0. turn_std_rad: heading noise std in rad, >= 0.
    area_min_m, area_max_m: (2,) float, area corners in m, max > min.
    rng: RandomSource; exactly one ``normal((B, K))`` draw per call (also
    when turn_std_rad = 0, so streams stay aligned across settings).
    Returns (new_position_m (B, K, 2) float64 inside the area, new_heading_rad
    (B, K) float64 in (-pi, pi]). At a wall the position is mirrored and the
    heading's component normal to that wall flips (specular bounce).
    """
    pos = np.asarray(position_m, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise ValueError(f"position_m must have shape (B, K, 2), got {pos.shape}")
    bk = pos.shape[:2]
    heading = np.asarray(heading_rad, dtype=np.float64)
    if heading.shape != bk:
        raise ValueError(f"heading_rad must have shape {bk}, got {heading.shape}")
    try:
        speed = np.broadcast_to(np.asarray(speed_mps, dtype=np.float64), bk)
    except ValueError:
        raise ValueError(f"speed_mps must broadcast to {bk}") from None
    if not np.all(np.isfinite(speed) & (speed >= 0.0)):
        raise ValueError("speed_mps must be finite and >= 0 (m/s)")
    if not (np.isfinite(slot_s) and slot_s > 0):
        raise ValueError(f"slot_s must be finite and > 0 (s), got {slot_s!r}")
    if not (np.isfinite(turn_std_rad) and turn_std_rad >= 0):
        raise ValueError(f"turn_std_rad must be finite and >= 0 (rad), got {turn_std_rad!r}")
    lo = np.asarray(area_min_m, dtype=np.float64)
    hi = np.asarray(area_max_m, dtype=np.float64)
    if lo.shape != (2,) or hi.shape != (2,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
        raise ValueError("area_min_m and area_max_m must be 2 finite numbers each")
    if not np.all(hi > lo):
        raise ValueError("area_max_m must exceed area_min_m on both axes")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(heading))):
        raise ValueError("position_m and heading_rad must be finite")

    normal = np.asarray(rng.normal(bk), dtype=np.float64)
    return walk_unchecked(pos, heading, speed, slot_s, turn_std_rad, lo, hi, normal)


def walk_unchecked(position_m, heading_rad, speed_mps, slot_s, turn_std_rad, area_min_m,
                   area_max_m, normal):
    """:func:`random_walk_step` on trusted float64 arrays, with its N(0, 1) draw given.

    normal: (B, K) float64. Both axes are folded in one pass (same numbers as one
    call of :func:`_reflect` per axis).
    """
    heading = heading_rad + turn_std_rad * normal
    step = speed_mps * slot_s
    direction = np.empty(heading.shape + (2,))
    np.cos(heading, out=direction[..., 0])
    np.sin(heading, out=direction[..., 1])
    x = position_m + step[..., None] * direction
    rel = x - area_min_m
    k = rel / (area_max_m - area_min_m)
    # everyone as if nobody reached a wall (_reflect's k = 0 branch: the same numbers) ...
    position = np.minimum(np.maximum(area_min_m + rel, area_min_m), area_max_m)
    if not (k.min() >= 0.0 and k.max() < 1.0):
        # ... then _reflect on the few coordinates past a wall (elementwise: the same numbers
        # as on the whole array, for a fraction of the work)
        past = np.flatnonzero((k < 0.0) | (k >= 1.0))
        axis = past % 2
        folded, odd = _reflect(x.reshape(-1).take(past), area_min_m.take(axis),
                               area_max_m.take(axis))
        position.reshape(-1).put(past, folded)
        flip = past.compress(odd)  # specular bounce: flip that component
        direction.reshape(-1).put(flip, -direction.reshape(-1).take(flip))
    return position, np.arctan2(direction[..., 1], direction[..., 0])


class TraceMobility:
    """Users replayed from time-stamped position samples.

    Per user, positions are linearly interpolated in time and held at the
    first / last sample outside the recorded span.
    """

    def __init__(self, times_s: list[np.ndarray], xy_m: list[np.ndarray]):
        """times_s[k]: (T_k,) strictly increasing; xy_m[k]: (T_k, 2). Prefer the factories."""
        if len(times_s) != len(xy_m) or not times_s:
            raise ValueError("need one (times, positions) pair per user, at least one user")
        self._t = [np.asarray(t, dtype=np.float64) for t in times_s]
        self._xy = [np.asarray(p, dtype=np.float64) for p in xy_m]
        for k, (t, p) in enumerate(zip(self._t, self._xy)):
            if t.ndim != 1 or t.size == 0 or p.shape != (t.size, 2):
                raise ValueError(f"user {k}: need T >= 1 times and (T, 2) positions")
            if np.any(np.diff(t) <= 0):
                raise ValueError(f"user {k}: times must be strictly increasing")

    @property
    def num_users(self) -> int:
        return len(self._t)

    @property
    def time_span_s(self) -> tuple[float, float]:
        """(first, last) sample time over all users, in s."""
        return (min(t[0] for t in self._t), max(t[-1] for t in self._t))

    def positions_at(self, t_s) -> np.ndarray:
        """Positions at time(s) t_s (s): scalar -> (K, 2); array (...) -> (..., K, 2) float64."""
        t = np.asarray(t_s, dtype=np.float64)
        if not np.all(np.isfinite(t)):
            raise ValueError("t_s must be finite")
        out = np.empty(t.shape + (self.num_users, 2))
        for k, (tk, pk) in enumerate(zip(self._t, self._xy)):
            out[..., k, 0] = np.interp(t, tk, pk[:, 0])
            out[..., k, 1] = np.interp(t, tk, pk[:, 1])
        return out

    @classmethod
    def from_rows(cls, rows, labels=None) -> "TraceMobility":
        """From rows ``(t_s, user, x_m, y_m)`` (any order).

        labels: optional names of the rows for error messages (default
        ``"row i"``, 0-based). Raises ValueError naming the row for a
        non-numeric or non-finite value, a user id that is not a non-negative
        integer, or a repeated (user, t_s); and naming the user when ids
        0..K-1 are not all present.
        """
        rows = list(rows)
        if labels is None:
            labels = [f"row {i}" for i in range(len(rows))]
        if not rows:
            raise ValueError("trace has no samples")
        per_user: dict[int, list[tuple[float, float, float, str]]] = {}
        for row, label in zip(rows, labels):
            if len(row) != 4:
                raise ValueError(f"{label}: need 4 values (t_s, user, x_m, y_m), got {len(row)}")
            vals = []
            for name, v in zip(TRACE_COLUMNS, row):
                try:
                    f = float(v)
                except (TypeError, ValueError):
                    raise ValueError(f"{label}: {name} {v!r} is not a number") from None
                if not math.isfinite(f):
                    raise ValueError(f"{label}: {name} must be finite, got {v!r}")
                vals.append(f)
            t, user, x, y = vals
            if user != int(user) or user < 0:
                raise ValueError(f"{label}: user must be an integer >= 0, got {row[1]!r}")
            per_user.setdefault(int(user), []).append((t, x, y, label))
        k = max(per_user) + 1
        missing = [u for u in range(k) if u not in per_user]
        if missing:
            raise ValueError(
                f"users must be numbered 0..{k - 1} with at least one sample each; "
                f"user {missing[0]} has none"
            )
        times, xys = [], []
        for u in range(k):
            samples = sorted(per_user[u], key=lambda s: s[0])
            for a, b in zip(samples, samples[1:]):
                if a[0] == b[0]:
                    raise ValueError(f"{b[3]}: user {u} has a second sample at t_s = {b[0]}")
            times.append(np.array([s[0] for s in samples]))
            xys.append(np.array([(s[1], s[2]) for s in samples]))
        return cls(times, xys)

    @classmethod
    def from_csv(cls, path) -> "TraceMobility":
        """From a CSV with a header naming t_s, user, x_m, y_m (any order; other columns ignored).

        Errors name the file line (1 = header).
        """
        path = Path(path)
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise ValueError(f"{path}: empty file, expected header {','.join(TRACE_COLUMNS)}")
            header = [h.strip() for h in header]
            missing = [c for c in TRACE_COLUMNS if c not in header]
            if missing:
                raise ValueError(f"{path} line 1: missing column(s) {', '.join(missing)}")
            cols = [header.index(c) for c in TRACE_COLUMNS]
            rows, labels = [], []
            for rec in reader:
                line_no = reader.line_num
                if not rec or all(not f.strip() for f in rec):
                    continue  # blank line
                if len(rec) < len(header):
                    raise ValueError(
                        f"{path} line {line_no}: {len(rec)} fields, header has {len(header)}"
                    )
                rows.append([rec[c].strip() for c in cols])
                labels.append(f"{path} line {line_no}")
        return cls.from_rows(rows, labels)
