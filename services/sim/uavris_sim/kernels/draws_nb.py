"""Compiled counter-based draws and the users' walk: the numba form of
``physics.rng.BatchRng.words_t`` with ``world.channels._polar_t`` (one call for a
slot's fused draw) and of ``physics.mobility.walk_unchecked``.

The words are the reference's bit for bit (SplitMix64 on the same key, counter and
element index: integer arithmetic), and so are the polar forms: the kernel makes the
float32 uniforms, numpy's own loops the logarithm, cosine and sine. The walk is float64
(its cos/sin/atan2 agree with numpy's to an ulp).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_C_COUNTER = np.uint64(0xD1B54A32D192ED03)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_S40, _MASK24 = np.uint64(40), np.uint64(0xFFFFFF)
_SCALE1 = np.float32(2.0**-24)
_SCALE2 = np.float32(2.0 * np.pi * 2.0**-24)
_HALF = np.float32(0.5)
_SQRT2 = np.sqrt(2.0)


@njit(**_JIT)
def _mix(x):
    x ^= x >> _S30
    x *= _M1
    x ^= x >> _S27
    x *= _M2
    x ^= x >> _S31
    return x


@njit(**_JIT)
def words_polar_kernel(keys, counters, sizes, columns, n_normal, n_polar):
    """The fused draw (sum(sizes), B) uint64 (``BatchRng.words_t``) and the uniforms
    (u1, u2) (2, n_polar, B) float32 of its first n_polar rows' polar form. Advances
    ``counters`` by len(sizes) in place."""
    b_count = keys.shape[0]
    width = 0
    for j in range(sizes.shape[0]):
        width += sizes[j]
    words = np.empty((width, b_count), dtype=np.uint64)
    base = np.empty(b_count, dtype=np.uint64)
    for j in range(sizes.shape[0]):
        col = columns[j]
        for b in range(b_count):
            base[b] = ((counters[b] + np.uint64(j)) * _C_COUNTER) ^ keys[b]
        for e in range(sizes[j]):
            eh = np.uint64(e + 1) * _GOLDEN
            for b in range(b_count):  # along the batch: contiguous rows
                words[col + e, b] = _mix(base[b] ^ eh)
    for b in range(b_count):
        counters[b] += np.uint64(sizes.shape[0])
    # u1 to (0, 1) and u2 to (0, 2 pi) from the two 24-bit fields (rng.polar_from_words);
    # the logarithm, root, cosine and sine are left to numpy's vector loops (the
    # reference's own, so the same numbers, and faster than scalar libm calls)
    u = np.empty((2, n_polar, b_count), dtype=np.float32)
    for r in range(n_polar):
        for b in range(b_count):
            w = words[r, b]
            u[0, r, b] = (np.float32(np.int32(w >> _S40)) + _HALF) * _SCALE1
            u[1, r, b] = (np.float32(np.int32(w & _MASK24)) + _HALF) * _SCALE2
    return words, u


@njit(**_JIT)
def walk_kernel(position, heading_rad, speed, slot_s, turn_std_rad, lo, hi, normal_t):
    """``mobility.walk_unchecked``: position (B, K, 2), heading, speed (B, K), the turn
    normals as (K, B) rows. Returns the new (position, heading)."""
    b_count, k = heading_rad.shape
    out = np.empty((b_count, k, 2))
    head = np.empty((b_count, k))
    for b in range(b_count):
        for u in range(k):
            h = heading_rad[b, u] + turn_std_rad * normal_t[u, b]
            step = speed[b, u] * slot_s
            d = (np.cos(h), np.sin(h))
            dd = [d[0], d[1]]
            for a in range(2):
                x = position[b, u, a] + step * d[a]
                rel = x - lo[a]
                span = hi[a] - lo[a]
                kk = rel / span
                if kk >= 0.0 and kk < 1.0:
                    p = min(max(lo[a] + rel, lo[a]), hi[a])
                else:  # mobility._reflect: fold by mirror reflections
                    kf = np.floor(rel / span)
                    uu = rel - kf * span
                    odd = np.floor(0.5 * kf) * 2.0 != kf
                    p = min(max(hi[a] - uu if odd else lo[a] + uu, lo[a]), hi[a])
                    if odd:
                        dd[a] = -dd[a]
                out[b, u, a] = p
            head[b, u] = np.arctan2(dd[1], dd[0])
    return out, head
