"""Compiled link channels of one slot: the numba form of :mod:`..physics.links`.

The same physics and the same float32/float64 split as the numpy reference
(``links._rows_t``, ``links._scatter_into``, ``links.draw_links_t``), one row of the
batch innermost: :func:`rows_kernel` (geometry, LoS, path loss, amplitudes, steering
entries), then :func:`direct_kernel` and :func:`ris_kernel` (UPA and UAV-RIS outer
products, the Rician scatter). Results equal the reference up to the last bits of the
float32 steering cosine and sine (:func:`sincos_f32` against numpy's loops), of float64
``log10``/``exp`` (libm here, numpy's SIMD loops there) and of complex64 products
(numpy's loops fuse multiply-adds): see
``tests/test_kernels_equivalence.py``. Every operation is per row, so a row's numbers
do not depend on the batch it is computed in.

The LoS test (:func:`blocked_grid`, every batch size) is the slab test of
:func:`..physics.radiomap.segments_blocked` in float32, evaluated on every face (the
reference skips faces whose time is provably clamped, which never changes the answer),
on the boxes a uniform grid of footprints leaves after a float64 cull with a margin ~150
times the float32 test's error (the margin of the reference's radio-map accelerators), so
it returns the reference's booleans; the same test with a
bounding-box cull over every box (:func:`blocked_pairs`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_LN10_OVER_20 = np.log(10.0) / 20.0
_TWO_PI_F32 = np.float32(2.0 * np.pi)

# the LoS model of rows_kernel
LOS_OPEN, LOS_3GPP, LOS_BUILDINGS = 0, 1, 2
# the kind of a link (its two ends)
UAV_USER, UAV_RIS, RIS_USER = 0, 1, 2

_JIT = dict(cache=True, nogil=True, error_model="numpy")


_PIO2 = np.pi / 2.0
_TWO_OVER_PI = 2.0 / np.pi
# Taylor coefficients of sin and cos (|r| <= pi/4: truncation error < 3e-14, far below float32)
_S = (-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0, -1.0 / 39916800.0,
      1.0 / 6227020800.0)
_C = (-0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0, 1.0 / 479001600.0)


@njit(**_JIT)
def sincos_f32(x):
    """(cos x, sin x) rounded to float32, for a float32 |x| <= ~2 pi: reduced by multiples
    of pi/2 and evaluated by polynomials in float64, so both are within an ulp of the true
    values (numpy's float32 loops are too; the two can differ in the last bit). Branch
    free, so loops over it vectorise; and a row's numbers do not depend on the batch."""
    xd = np.float64(x)
    j = np.rint(xd * _TWO_OVER_PI)
    r = xd - j * _PIO2
    r2 = r * r
    sr = r * (1.0 + r2 * (_S[0] + r2 * (_S[1] + r2 * (_S[2] + r2 * (_S[3] + r2 * (
        _S[4] + r2 * _S[5]))))))
    cr = 1.0 + r2 * (_C[0] + r2 * (_C[1] + r2 * (_C[2] + r2 * (_C[3] + r2 * (
        _C[4] + r2 * _C[5])))))
    q = np.int64(j) & 3
    odd = (q & 1) != 0  # quadrants 1, 3: the two swap
    c = sr if odd else cr
    s = cr if odd else sr
    c = -c if ((q + 1) & 2) != 0 else c  # quadrants 1, 2: cos < 0
    s = -s if (q & 2) != 0 else s  # quadrants 2, 3: sin < 0
    return np.float32(c), np.float32(s)


@njit(**_JIT)
def _seg(sx, sy, sz, ex, ey, ez):
    """The float32 start and inverse direction of a segment (radiomap._Segments)."""
    dx, dy, dz = ex - sx + 0.0, ey - sy + 0.0, ez - sz + 0.0  # -0.0 -> +0.0
    return ((np.float32(sx), np.float32(sy), np.float32(sz)),
            (np.float32(1.0 / dx), np.float32(1.0 / dy), np.float32(1.0 / dz)))


@njit(**_JIT)
def _hit(s, inv, lo32, hi32, i, tol):
    """The slab predicate of one (segment, box) pair (radiomap._hits, every face)."""
    t_in = np.float32(0.0)
    t_out = np.float32(1.0)
    for a in range(3):
        t1 = (lo32[a, i] - s[a]) * inv[a]
        t2 = (hi32[a, i] - s[a]) * inv[a]
        if t1 != t1 or t2 != t2:  # 0 * inf: in a face's plane (never blocks)
            return False
        near, far = (t1, t2) if t1 <= t2 else (t2, t1)
        if near > t_in:
            t_in = near
        if far < t_out:
            t_out = far
    return t_out > t_in + tol


@njit(**_JIT)
def blocked_grid(sx, sy, sz, ex, ey, ez, lo32, hi32, lo64, hi64, margin, tol, grid_x0, grid_y0,
                 inv_cell, cells, cell_start, cell_item, roof_max, floor_min):
    """:func:`_blocked` with a uniform grid of the boxes' footprints: only the part of the
    segment below the highest roof (plus the margin) can enter a box, and only the boxes
    registered in the grid cells that part's bounding box (plus the margin) touches are
    given the float32 slab test. The cull is conservative by the margin, so the answer is
    the every-pair test's (and the reference's)."""
    dz = ez - sz
    top = roof_max + margin
    if min(sz, ez) > top or max(sz, ez) < floor_min - margin:
        return False
    ta, tb = 0.0, 1.0
    if dz < 0.0:
        ta = max((top - sz) / dz, 0.0)
    elif dz > 0.0:
        tb = min((top - sz) / dz, 1.0)
    dx, dy = ex - sx, ey - sy
    xa, xb = sx + ta * dx, sx + tb * dx
    ya, yb = sy + ta * dy, sy + tb * dy
    za, zb = sz + ta * dz, sz + tb * dz
    bx0, bx1 = min(xa, xb) - margin, max(xa, xb) + margin
    by0, by1 = min(ya, yb) - margin, max(ya, yb) + margin
    bz0, bz1 = min(za, zb) - margin, max(za, zb) + margin
    fx0, fx1 = (bx0 - grid_x0) * inv_cell, (bx1 - grid_x0) * inv_cell
    fy0, fy1 = (by0 - grid_y0) * inv_cell, (by1 - grid_y0) * inv_cell
    if fx1 < 0.0 or fy1 < 0.0 or fx0 >= cells or fy0 >= cells:
        return False
    ix0, ix1 = int(max(fx0, 0.0)), int(min(fx1, cells - 1.0))
    iy0, iy1 = int(max(fy0, 0.0)), int(min(fy1, cells - 1.0))
    n_cells = int(cells)
    s, inv = _seg(sx, sy, sz, ex, ey, ez)
    for ix in range(ix0, ix1 + 1):
        for iy in range(iy0, iy1 + 1):
            c = ix * n_cells + iy
            for e in range(cell_start[c], cell_start[c + 1]):
                i = cell_item[e]
                if (bx1 < lo64[0, i] or bx0 > hi64[0, i] or by1 < lo64[1, i]
                        or by0 > hi64[1, i] or bz1 < lo64[2, i] or bz0 > hi64[2, i]):
                    continue
                if _hit(s, inv, lo32, hi32, i, tol):
                    return True
    return False


@njit(**_JIT)
def blocked_pairs(sx, sy, sz, ex, ey, ez, lo32, hi32, lo64, hi64, margin, tol):
    """The same test over every box, each culled by its bounding box (for tests)."""
    bx0, bx1 = min(sx, ex) - margin, max(sx, ex) + margin
    by0, by1 = min(sy, ey) - margin, max(sy, ey) + margin
    bz0, bz1 = min(sz, ez) - margin, max(sz, ez) + margin
    s, inv = _seg(sx, sy, sz, ex, ey, ez)
    for i in range(lo64.shape[1]):
        if (bx1 < lo64[0, i] or bx0 > hi64[0, i] or by1 < lo64[1, i] or by0 > hi64[1, i]
                or bz1 < lo64[2, i] or bz0 > hi64[2, i]):
            continue
        if _hit(s, inv, lo32, hi32, i, tol):
            return True
    return False


def building_grid(lo_m, hi_m, margin: float, cells: int = 32):
    """(x0, y0, 1 / cell, cells, cell_start, cell_item, roof_max, floor_min): the boxes'
    footprints, grown by the margin, registered in a cells x cells grid over them."""
    nb = lo_m.shape[0]
    x0, y0 = float(lo_m[:, 0].min()) - margin, float(lo_m[:, 1].min()) - margin
    span = max(float(hi_m[:, 0].max()) + margin - x0, float(hi_m[:, 1].max()) + margin - y0)
    inv_cell = cells / span
    lists = [[] for _ in range(cells * cells)]
    for i in range(nb):
        ix0 = max(int(np.floor((lo_m[i, 0] - margin - x0) * inv_cell)), 0)
        ix1 = min(int(np.floor((hi_m[i, 0] + margin - x0) * inv_cell)), cells - 1)
        iy0 = max(int(np.floor((lo_m[i, 1] - margin - y0) * inv_cell)), 0)
        iy1 = min(int(np.floor((hi_m[i, 1] + margin - y0) * inv_cell)), cells - 1)
        for ix in range(ix0, ix1 + 1):
            for iy in range(iy0, iy1 + 1):
                lists[ix * cells + iy].append(i)
    start = np.zeros(cells * cells + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(x) for x in lists])
    items = np.array([i for x in lists for i in x], dtype=np.int64)
    return (x0, y0, float(inv_cell), cells, start, items, float(hi_m[:, 2].max()),
            float(lo_m[:, 2].min()))


@njit(**_JIT)
def rows_kernel(kind, user_of, z_start, z_end, pl_a, pl_b, pl_an, pl_bn, w_los, w_nlos,
                slot_axis, slot_link, slot_a_coef, slot_f_col, slot_f_coef, slot_amp_col,
                uav_t, user_t, ris_x, ris_y, ends_can_meet, los_mode,
                lo32, hi32, lo64, hi64, margin, tol, grid, grid_start, grid_item, d1, p1, los_u, shadow_t, sh_los, sh_nlos,
                has_shadow, front_axis, front_sign, inv_lambda, num_users):
    """Geometry, LoS, amplitudes and steering entries of n links over B rows.

    kind, user_of: (n,) link ends (UAV_USER, UAV_RIS, RIS_USER) and user index;
    the other per-link and per-slot tables are those of :class:`..physics.links.LinkRows`
    (slot_axis, slot_link: the unit-vector entry of each slot). uav_t (2, B),
    user_t (2, K, B) float64. Returns los (n, B) bool, in_front (K, B) bool,
    amp (2n + 1, B) float32, vec (slots, B) complex64 (as ``links._rows_t``; the
    steering cosine and sine by :func:`sincos_f32`).
    """
    n = kind.shape[0]
    b_count = user_t.shape[2]
    n_slots = slot_axis.shape[0]
    los = np.empty((n, b_count), dtype=np.bool_)
    in_front = np.zeros((num_users, b_count), dtype=np.bool_)
    amp = np.empty((2 * n + 1, b_count), dtype=np.float32)
    vec = np.empty((n_slots, b_count), dtype=np.complex64)
    unit = np.empty((3, n, b_count))
    frac = np.empty((n, b_count))
    # links outside, the batch inside: every array is walked along its contiguous rows
    for j in range(n):
        kd, u = kind[j], user_of[j]
        sz, ez = z_start[j], z_end[j]
        w_row = w_los[0, j], w_los[1, j], w_nlos[0, j], w_nlos[1, j]
        for b in range(b_count):
            if kd == RIS_USER:
                sx, sy = ris_x, ris_y
            else:
                sx, sy = uav_t[0, b], uav_t[1, b]
            if kd == UAV_RIS:
                ex, ey = ris_x, ris_y
            else:
                ex, ey = user_t[0, u, b], user_t[1, u, b]
            rx, ry, rz = ex - sx, ey - sy, ez - sz
            dist = np.sqrt(rx * rx + ry * ry + rz * rz)
            if ends_can_meet:
                dist = max(dist, 1e-9)
            unit[0, j, b], unit[1, j, b], unit[2, j, b] = rx / dist, ry / dist, rz / dist

            if los_mode == LOS_BUILDINGS:
                ok = not blocked_grid(sx, sy, sz, ex, ey, ez, lo32, hi32, lo64, hi64, margin,
                                      tol, grid[0], grid[1], grid[2], grid[3], grid_start,
                                      grid_item, grid[4], grid[5])
            elif los_mode == LOS_3GPP and kd == UAV_USER:  # TR 36.777 eq. (2)
                d2d = np.sqrt(rx * rx + ry * ry)
                ratio = d1 / max(d2d, d1)
                far = ratio + np.exp(-d2d / p1) * (1.0 - ratio)
                p_los = 1.0 if d2d <= d1 else min(max(far, 0.0), 1.0)
                ok = los_u[u, b] < p_los
            else:
                ok = True
            los[j, b] = ok

            log_d = np.log10(dist)
            pl = pl_b[j] * log_d + pl_a[j]
            pl_n = max(pl, pl_bn[j] * log_d + pl_an[j])
            if not ok:
                pl = pl_n
            if has_shadow and kd == UAV_USER:
                pl += (sh_los if ok else sh_nlos) * shadow_t[u, b]
            e = np.float32(np.exp(pl * -_LN10_OVER_20))
            a0 = e * (w_row[0] if ok else w_row[2])
            a1 = e * (w_row[1] if ok else w_row[3])
            if kd == RIS_USER:
                front = unit[front_axis, j, b] * front_sign > 0.0
                in_front[u, b] = front
                if not front:
                    a0, a1 = np.float32(0.0), np.float32(0.0)
            amp[j, b], amp[n + j, b] = a0, a1
            f = dist * inv_lambda
            frac[j, b] = f - np.floor(f)
    amp[2 * n, :] = 1.0
    for i in range(n_slots):
        ax, lk, ca, fc, cf, ac = (slot_axis[i], slot_link[i], slot_a_coef[i], slot_f_col[i],
                                  slot_f_coef[i], slot_amp_col[i])
        for b in range(b_count):
            cyc = unit[ax, lk, b] * ca
            cyc += frac[fc, b] * cf
            cyc -= np.rint(cyc)
            c, sn = sincos_f32(np.float32(cyc) * _TWO_PI_F32)
            a = amp[ac, b]
            vec[i, b] = complex(c * a, sn * a)
    return los, in_front, amp, vec


@njit(**_JIT)
def _scatter(base, mag, cos, sin, amp_f32):
    """base + amp |z| (cos + j sin), in the reference's float32 operation order."""
    bm = mag * amp_f32
    return complex(np.float32(base.real + cos * bm), np.float32(base.imag + sin * bm))


@njit(**_JIT)
def direct_kernel(vec, amp, n, k, m, mag, cos, sin):
    """h_direct (K, M, B) complex64: the first K M slots plus the direct scatter."""
    b_count = vec.shape[1]
    h = np.empty((k, m, b_count), dtype=np.complex64)
    for u in range(k):
        for mm in range(m):
            i = u * m + mm
            for b in range(b_count):
                h[u, mm, b] = _scatter(vec[i, b], mag[i, b], cos[i, b], sin[i, b],
                                       amp[n + u, b])
    return h


@njit(**_JIT)
def ris_kernel(vec, amp, n, k, m, nh, nv, u0, with_uav, with_ris_user, full_H, amp_ur, amp_ru,
               mag_h, cos_h, sin_h, mag_ru, cos_ru, sin_ru):
    """The RIS links from the steering slots (layout of ``links.draw_links_t``).

    with_uav: slots k m .. hold the RIS response toward the UAV and the UAV factor;
    full_H: form H_uav_ris (N, M, B) with its scatter (amp row amp_ur); with_ris_user:
    slots u0 .. hold the RIS->user per-axis factors, amp rows amp_ru + user.
    Returns ris_resp (N, B), uav_factor (M, B), H (N, M, B) or (0, 0, 0), h_ru (K, N, B).
    """
    b_count = vec.shape[1]
    N = nh * nv
    km = k * m
    ris_resp = np.empty((N if with_uav else 0, b_count), dtype=np.complex64)
    uav_factor = np.empty((m if with_uav else 0, b_count), dtype=np.complex64)
    H = np.empty((N, m, b_count) if full_H else (0, 0, 0), dtype=np.complex64)
    h_ru = np.empty((k, N, b_count) if with_ris_user else (0, 0, 0), dtype=np.complex64)
    if with_uav:
        for ih in range(nh):
            for iv in range(nv):
                e = ih * nv + iv
                for b in range(b_count):
                    ris_resp[e, b] = vec[km + ih, b] * vec[km + nh + iv, b]
        for mm in range(m):
            for b in range(b_count):
                uav_factor[mm, b] = vec[km + nh + nv + mm, b]
        if full_H:
            for e in range(N):
                for mm in range(m):
                    i = e * m + mm
                    for b in range(b_count):
                        H[e, mm, b] = _scatter(ris_resp[e, b] * uav_factor[mm, b], mag_h[i, b],
                                               cos_h[i, b], sin_h[i, b], amp[amp_ur, b])
    if with_ris_user:
        for u in range(k):
            r0 = u0 + u * (nh + nv)
            for ih in range(nh):
                for iv in range(nv):
                    e = ih * nv + iv
                    i = u * N + e
                    for b in range(b_count):
                        h_ru[u, e, b] = _scatter(vec[r0 + ih, b] * vec[r0 + nh + iv, b],
                                                 mag_ru[i, b], cos_ru[i, b], sin_ru[i, b],
                                                 amp[amp_ru + u, b])
    return ris_resp, uav_factor, H, h_ru
