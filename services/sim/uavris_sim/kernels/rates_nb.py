"""Compiled combined channels and rates: the numba form of :mod:`..world.rates` with
:mod:`..physics.noma` (two clusters, every decoding order) and :mod:`..physics.oma`.

One row at a time, in the reference's precision: the cascade in complex64 summed by the
same halving as ``rates._fold_sum``, the Gram matrix in complex128 over the antennas in
order, the closed-form 2x2 guarded ZF of ``noma._pairs`` for each decoding order and the
lexicographic choice of ``noma._two_clusters``; OMA's guarded ZF gains by a small complex
Gauss-Jordan inverse (the reference: closed forms for L <= 2, ``np.linalg.inv`` above).
The guard constants are the reference's (imported, not copied).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..physics.noma import _FLOOR, _TIKHONOV, _UNSERVABLE
from ..physics.precoding import _GUARD_FLOOR, _TIKHONOV_REL, _UNSERVABLE_REL

_JIT = dict(cache=True, nogil=True, error_model="numpy")

# how the RIS enters the combined channel
NO_RIS, RANK_ONE, FULL = 0, 1, 2


@njit(**_JIT)
def combined_kernel(mode, h_direct, h_ru, ris_resp, uav_factor, H, phi, phase_index):
    """Combined rows h_k^H = h_direct + (h_ris_user * phi) H_uav_ris, (K, M, B) complex64."""
    k, m, b_count = h_direct.shape
    out = np.empty((k, m, b_count), dtype=np.complex64)
    if mode == NO_RIS:
        out[:] = h_direct
        return out
    n = h_ru.shape[1]
    w = np.empty((n, b_count), dtype=np.complex64)
    acc = np.empty((n, b_count), dtype=np.complex64)
    for e in range(n):
        for b in range(b_count):
            p = phi[phase_index[b, e]]
            w[e, b] = p * ris_resp[e, b] if mode == RANK_ONE else p
    for u in range(k):
        for e in range(n):
            for b in range(b_count):
                acc[e, b] = h_ru[u, e, b] * w[e, b]
        if mode == RANK_ONE:
            # the halving sum of world.rates._fold_sum, along the batch
            nn = n
            while nn > 1:
                h = nn // 2
                for i in range(h):
                    for b in range(b_count):
                        acc[i, b] = acc[i, b] + acc[h + i, b]
                if nn % 2:
                    for b in range(b_count):
                        acc[0, b] = acc[0, b] + acc[2 * h, b]
                nn = h
            for mm in range(m):
                for b in range(b_count):
                    out[u, mm, b] = acc[0, b] * uav_factor[mm, b] + h_direct[u, mm, b]
        else:  # a full UAV-RIS matrix (finite Rician K)
            for mm in range(m):
                for b in range(b_count):
                    s = np.complex64(0.0)
                    for e in range(n):
                        s += acc[e, b] * H[e, mm, b]
                    out[u, mm, b] = h_direct[u, mm, b] + s
    return out


@njit(**_JIT)
def noma_pairs_kernel(hh, power_w, clusters, fixed, fixed_strong, noise, bw, rmin):
    """Two-cluster NOMA rates (K = 4), the dynamic decoding order over the 4 orders or
    the fixed one. hh (K, M, B) complex64, power_w (B, K), clusters (B, 2, 2).

    Returns rate_bps, sinr (B, K) in user order, strong_index (B, 2) int64, sic_ok (B, 2).
    """
    k, m, b_count = hh.shape
    rate_out = np.empty((b_count, k))
    sinr_out = np.empty((b_count, k))
    strong_out = np.empty((b_count, 2), dtype=np.int64)
    ok_out = np.empty((b_count, 2), dtype=np.bool_)
    G = np.empty((k, k), dtype=np.complex128)
    Hc = np.empty((k, m), dtype=np.complex128)
    perm = np.empty(k, dtype=np.int64)
    pc = np.empty(k)
    rate = np.empty(k)
    sinr = np.empty(k)
    best_rate = np.empty(k)
    best_sinr = np.empty(k)
    sel = np.empty(2, dtype=np.int64)
    best_sel = np.empty(2, dtype=np.int64)
    ok = np.empty(2, dtype=np.bool_)
    best_ok = np.empty(2, dtype=np.bool_)
    gamma_a = np.empty(2)
    gamma_b = np.empty(2)
    gain = np.empty(2)
    nn = np.empty(2)
    for b in range(b_count):
        for i in range(k):
            perm[i] = clusters[b, i // 2, i % 2]
            pc[i] = power_w[b, perm[i]]
        for i in range(k):  # this row's channels in cluster order, complex128
            for mm in range(m):
                Hc[i, mm] = np.complex128(hh[perm[i], mm, b])
        for i in range(k):  # the Gram matrix, G[j, i] = conj(G[i, j]) exactly
            for j in range(i, k):
                acc = Hc[i, 0] * np.conj(Hc[j, 0])
                for mm in range(1, m):
                    acc += Hc[i, mm] * np.conj(Hc[j, mm])
                G[i, j] = acc
                G[j, i] = np.conj(acc)
        n_orders = 1 if fixed else 4
        best_key = -1
        best_sum = -np.inf
        for c in range(n_orders):
            if fixed:
                sel[0], sel[1] = fixed_strong[b, 0], fixed_strong[b, 1]
            else:
                sel[0], sel[1] = c & 1, (c >> 1) & 1
            a0, a1 = sel[0], 2 + sel[1]  # strong positions
            b0, b1 = 1 - sel[0], 3 - sel[1]  # weak positions
            nn[0], nn[1] = G[a0, a0].real, G[a1, a1].real
            cc = G[a0, a1]
            r00, r01, r10, r11 = G[b0, a0], G[b0, a1], G[b1, a0], G[b1, a1]
            pa0, pa1, pb0, pb1 = pc[a0], pc[a1], pc[b0], pc[b1]
            delta = _TIKHONOV * ((nn[0] + nn[1]) / 2.0) + _FLOOR
            m0, m1 = nn[0] + delta, nn[1] + delta
            det = m0 * m1 - (cc * np.conj(cc)).real
            gain[0], gain[1] = det / m1, det / m0
            for j in range(2):
                if not (nn[j] > 0.0 and gain[j] > _UNSERVABLE * nn[j]):
                    gain[j] = 0.0
            u00 = r00 * m1 - r01 * np.conj(cc)  # beam 0, weak user of cluster 0
            u01 = r10 * m1 - r11 * np.conj(cc)  # beam 0, cluster 1
            u10 = r01 * m0 - r00 * cc  # beam 1, cluster 0
            u11 = r11 * m0 - r10 * cc  # beam 1, cluster 1
            dd = det * det
            s0 = gain[0] / dd if gain[0] > 0.0 else 0.0
            s1 = gain[1] / dd if gain[1] > 0.0 else 0.0
            q00 = (u00 * np.conj(u00)).real * s0
            q01 = (u01 * np.conj(u01)).real * s0
            q10 = (u10 * np.conj(u10)).real * s1
            q11 = (u11 * np.conj(u11)).real * s1
            p_sum0, p_sum1 = pa0 + pb0, pa1 + pb1
            # cluster 0: own beam 0 (q00), the other beam 1 (q10); cluster 1: q11, q01
            gamma_b[0] = pb0 * q00 / (pa0 * q00 + q10 * p_sum1 + noise)
            gamma_b[1] = pb1 * q11 / (pa1 * q11 + q01 * p_sum0 + noise)
            for l in range(2):
                pa, pb = (pa0, pb0) if l == 0 else (pa1, pb1)
                pa_g, pb_g = pa * gain[l], pb * gain[l]
                gamma_ab = pb_g / (pa_g + noise)
                ok[l] = gamma_ab >= gamma_b[l]
                pb_g += noise
                gamma_a[l] = pa_g / (noise if ok[l] else pb_g)
            key = 0
            total = 0.0
            for i in range(k):
                l = i // 2
                sinr[i] = gamma_a[l] if i == 2 * l + sel[l] else gamma_b[l]
                rate[i] = np.log2(1.0 + sinr[i]) * bw
                total += rate[i]
                if rate[i] >= rmin:
                    key += 1
            key += (int(ok[0]) + int(ok[1])) * (k + 1)
            # lexicographic (SIC ok, users at R_min), then the sum rate; first on ties
            if fixed or key > best_key or (key == best_key and total > best_sum):
                best_key, best_sum = key, total
                best_rate[:] = rate
                best_sinr[:] = sinr
                best_sel[:] = sel
                best_ok[:] = ok
        for i in range(k):
            rate_out[b, perm[i]] = best_rate[i]
            sinr_out[b, perm[i]] = best_sinr[i]
        strong_out[b, 0], strong_out[b, 1] = best_sel[0], best_sel[1]
        ok_out[b, 0], ok_out[b, 1] = best_ok[0], best_ok[1]
    return rate_out, sinr_out, strong_out, ok_out


@njit(**_JIT)
def oma_kernel(hh, power_w, noise, bw):
    """OMA rates under guarded ZF (``oma.oma_rates_bps`` with ``precoding.zf_from_gram``).

    hh (K, M, B) complex64, power_w (B, K). Returns rate_bps, sinr (B, K).
    """
    k, m, b_count = hh.shape
    rate_out = np.empty((b_count, k))
    sinr_out = np.empty((b_count, k))
    A = np.empty((k, 2 * k), dtype=np.complex128)
    norm2 = np.empty(k)
    for b in range(b_count):
        for i in range(k):
            for j in range(k):
                acc = np.complex128(hh[i, 0, b]) * np.conj(np.complex128(hh[j, 0, b]))
                for mm in range(1, m):
                    acc += np.complex128(hh[i, mm, b]) * np.conj(np.complex128(hh[j, mm, b]))
                A[i, j] = acc
                A[i, k + j] = 1.0 if i == j else 0.0
        mean = 0.0
        for i in range(k):
            norm2[i] = A[i, i].real
            mean += norm2[i]
        delta = _TIKHONOV_REL * (mean / k) + _GUARD_FLOOR
        for i in range(k):
            A[i, i] += delta
        # Gauss-Jordan with partial pivoting on [G + delta I | I]
        for col in range(k):
            piv = col
            for r in range(col + 1, k):
                if abs(A[r, col]) > abs(A[piv, col]):
                    piv = r
            if piv != col:
                for c in range(2 * k):
                    A[col, c], A[piv, c] = A[piv, c], A[col, c]
            inv_p = 1.0 / A[col, col]
            for c in range(2 * k):
                A[col, c] *= inv_p
            for r in range(k):
                if r != col:
                    f = A[r, col]
                    if f != 0.0:
                        for c in range(2 * k):
                            A[r, c] -= f * A[col, c]
        for i in range(k):
            g = 1.0 / A[i, k + i].real
            if not (norm2[i] > 0.0 and g > _UNSERVABLE_REL * norm2[i]):
                g = 0.0
            s = power_w[b, i] * g / noise
            sinr_out[b, i] = s
            rate_out[b, i] = bw * np.log2(1.0 + s)
    return rate_out, sinr_out
