"""Two-user-cluster MISO-NOMA downlink with ZF across clusters (eqs. (12)-(21e)).

K users form L = K/2 clusters of two. Within cluster l one member is the SIC
user "a", the other "b". The precoder is ZF on the L strong users' rows
(eqs. (15)-(16)), unit-norm columns w_l (see :mod:`.precoding`). With per-user
radiated powers p_k, the cluster power is P_l = p_a + p_b and the power split
alpha_{l,a} = p_a / P_l (eq. (12)). The paper's slips are fixed: eq. (17) uses
the strong user's own channel, and eq. (20)'s intra-cluster term carries the
strong user's power p_a. With sigma_k^2 the noise of user k:

- strong, after SIC (eq. (19)):    gamma_a = p_a |h_a w_l|^2 / sigma_a^2
- weak (eq. (20), fixed):          gamma_b = p_b |h_b w_l|^2 /
                                   (p_a |h_b w_l|^2 + sum_{j!=l} P_j |h_b w_j|^2 + sigma_b^2)
- strong decoding b's message:     gamma_{a->b} = p_b |h_a w_l|^2 / (p_a |h_a w_l|^2 + sigma_a^2)
  (ZF removes the other clusters at user a)
- SIC condition (eq. (21e), Cui et al., IEEE TWC 2018): sic_ok = gamma_{a->b} >= gamma_b.
  When it fails, user a cannot cancel b and treats it as noise:
  gamma_a = p_a |h_a w_l|^2 / (p_b |h_a w_l|^2 + sigma_a^2).

Rates R_k = B_k log2(1 + gamma_k).

Implementation: users are first permuted into cluster order (cluster l's members at
positions 2l, 2l+1), so that every decoding order reads the one Gram matrix through
constant index tables. Two clusters (the paper's K = 4) use a closed-form 2x2 kernel
laid out batch-innermost; more clusters the general guarded inverse of
:mod:`.precoding`. Each row's numbers never depend on the batch it is computed in.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .oma import _positive, _powers
from .precoding import gram_matrix, zf_cross_gain, zf_from_gram_inplace

# 2^L orderings are evaluated at once; beyond this the tensor gets large.
MAX_DYNAMIC_CLUSTERS = 10


class NomaRates(NamedTuple):
    rate_bps: np.ndarray  # (B, K) float64
    sinr: np.ndarray  # (B, K) float64, linear
    strong_index: np.ndarray  # (B, L) int64, 0/1: which cluster member is the SIC user a
    sic_ok: np.ndarray  # (B, L) bool, eq. (21e) holds


def _check_even(K: int) -> int:
    if K < 2 or K % 2:
        raise ValueError(f"NOMA needs an even number of users K >= 2, got K={K}")
    return K // 2


def pair_strong_weak(gain) -> np.ndarray:
    """Pair users strongest-with-weakest.

    Rule (a stated choice; the paper gives none): sort users by ``gain``
    descending (stable, so ties keep the lower user index first); cluster l
    is (l-th strongest, l-th weakest), l = 0..L-1. Column 0 is the stronger
    member. ``gain`` is typically the combined channel gain ||h_k||^2.
    gain: (B, K) float, K even.
    Returns clusters (B, L, 2) int64 of user indices.
    """
    g = np.asarray(gain, dtype=np.float64)
    if g.ndim != 2:
        raise ValueError("gain must be (B, K)")
    L = _check_even(g.shape[1])
    order = np.argsort(-g, axis=1, kind="stable")
    return np.stack([order[:, :L], order[:, ::-1][:, :L]], axis=2)


def _check_clusters(clusters, B: int, K: int, L: int) -> np.ndarray:
    c = np.asarray(clusters)
    if c.shape != (B, L, 2) or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"clusters must be an int array of shape {(B, L, 2)}, got {c.shape}")
    if not np.array_equal(np.sort(c.reshape(B, K), axis=1), np.broadcast_to(np.arange(K), (B, K))):
        raise ValueError("clusters must assign every user 0..K-1 to exactly one cluster slot")
    return c.astype(np.int64)


_TABLES: dict = {}


class _Orders(NamedTuple):
    """Constant tables of the 2^L decoding orders in cluster order (see _tables)."""

    combos: np.ndarray  # (C, L) 0/1: which member of cluster l is the SIC user
    strong: np.ndarray  # (C, L) cluster-order position of the strong user of cluster l
    weak: np.ndarray  # (C, L)
    mask: np.ndarray  # (C, K) bool, strong positions
    cluster_of: np.ndarray  # (K,) cluster of each position
    aa: np.ndarray  # (C, L, L) flat Gram index of (strong l, strong j)
    ba: np.ndarray  # (C, L, L) flat Gram index of (weak l, strong j)
    # batch-innermost forms: leading axes first, orders last
    strong_t: np.ndarray  # (L, C)
    weak_t: np.ndarray  # (L, C)
    mask_t: np.ndarray  # (K, C, 1)
    aa_diag: np.ndarray  # (L, C)
    aa_cross: np.ndarray  # (C,) strong 0 x strong 1 (L = 2)
    ba_all: np.ndarray  # (L, L, C)
    pair_entries: np.ndarray  # (7, C) L = 2: Gram rows n_0, n_1, c, r_00, r_01, r_10, r_11
    pair_powers: np.ndarray  # (4, C) L = 2: positions a_0, a_1, b_0, b_1
    pair_sinr_src: np.ndarray  # (K, C) L = 2: row of (gamma_a; gamma_b) x orders, per position


def _tables(L: int) -> _Orders:
    """Decoding-order tables for L clusters, cached.

    Cluster order lists user clusters[l, 0] at position 2l and clusters[l, 1] at
    2l + 1; combination c makes position 2l + bit_l(c) strong.
    """
    t = _TABLES.get(L)
    if t is None:
        combos = (np.arange(2**L)[:, None] >> np.arange(L)[None, :]) & 1
        t = _TABLES[L] = _orders(combos, L)
    return t


def _orders(sel: np.ndarray, L: int) -> _Orders:
    """Tables for given strong members sel (..., L) 0/1 (combos or a per-row order)."""
    K = 2 * L
    strong = 2 * np.arange(L) + sel
    weak = 2 * np.arange(L) + 1 - sel
    mask = np.zeros(sel.shape[:-1] + (K,), dtype=bool)
    np.put_along_axis(mask, strong, True, axis=-1)
    aa = strong[..., :, None] * K + strong[..., None, :]
    ba = weak[..., :, None] * K + strong[..., None, :]
    last = lambda x, k: np.moveaxis(x, tuple(range(k)), tuple(range(-k, 0)))  # noqa: E731
    st, wk = last(strong, 1), last(weak, 1)
    diag, cross, ba_t = last(np.diagonal(aa, axis1=-2, axis2=-1), 1), aa[..., 0, 1 % L], last(ba, 1)
    pair_entries = pair_powers = pair_sinr_src = None
    if L == 2 and sel.ndim == 2:  # (per-row tables: see _orders_rows)
        pair_entries = np.stack([diag[0], diag[1], cross, ba_t[0, 0], ba_t[0, 1], ba_t[1, 0],
                                 ba_t[1, 1]])
        pair_powers = np.concatenate([st, wk])
        pair_sinr_src = _sinr_source(mask.T, L)
    return _Orders(sel, strong, weak, mask, np.repeat(np.arange(L), 2), aa, ba, st, wk,
                   last(mask, 1)[..., None], diag, cross, ba_t, pair_entries, pair_powers,
                   pair_sinr_src)


def _sinr_source(mask_t: np.ndarray, L: int, orders: int | None = None) -> np.ndarray:
    """Row of the flattened (2L, C) (gamma_a; gamma_b) stack that feeds each position.

    mask_t: (K, C) strong positions, or (K, 1, B) with one order per row (orders=1);
    position k is in cluster k // 2. Returns the same shape, intp.
    """
    K = 2 * L
    C = mask_t.shape[-1] if orders is None else orders
    cluster = np.arange(K).reshape((K,) + (1,) * (mask_t.ndim - 1)) // 2
    src = np.where(mask_t, cluster, L + cluster) * C
    if orders is None:
        src = src + np.arange(C)
    return src.astype(np.intp)


def _orders_rows(sel: np.ndarray, L: int) -> _Orders:
    """Batch-innermost tables of one order per row: sel (B, L) 0/1 -> shapes (..., 1, B)."""
    t = _orders(sel[:, None, :], L)  # (B, 1, ...)
    to_last = lambda x: np.moveaxis(x, 0, -1)  # noqa: E731  (B, 1, ...) -> (1, ..., B)
    first = lambda x: np.moveaxis(to_last(x), 0, -2)  # noqa: E731  -> (..., 1, B)
    st, wk = first(t.strong), first(t.weak)
    diag, cross, ba_t = (first(np.diagonal(t.aa, axis1=-2, axis2=-1)),
                         to_last(t.aa[..., 0, 1 % L]), first(t.ba))
    return t._replace(strong_t=st, weak_t=wk, mask_t=first(t.mask), aa_diag=diag,
                      aa_cross=cross, ba_all=ba_t,
                      pair_entries=np.stack([diag[0], diag[1], cross, ba_t[0, 0], ba_t[0, 1],
                                             ba_t[1, 0], ba_t[1, 1]]),
                      pair_powers=np.concatenate([st, wk]),
                      pair_sinr_src=_sinr_source(first(t.mask), L, orders=1))


def _evaluate(gram, p, noise, bw, t: _Orders, per_row: bool):
    """SINRs and rates of C decoding orders, all in cluster order.

    gram (B, K, K) = Hh Hh^H and p (B, K) in cluster order; noise, bw: floats or
    (B, K) in cluster order; t: order tables, (C, ...) shared by all rows or, with
    per_row, (B, C, ...). Every order's ZF needs only inner products of user rows,
    so they are gathered from the one all-user Gram matrix.
    Returns rate, sinr (B, C, K) and sic_ok (B, C, L).
    """
    B, K = gram.shape[:2]
    L = K // 2
    flat = gram.reshape(B, K * K)

    def take(x, idx):  # x (B, n) at positions idx, shared by all rows or (B, ...) per row
        if not per_row:
            return x[:, idx]
        return np.take_along_axis(x, idx.reshape(B, -1), axis=1).reshape(idx.shape)

    g_aa = take(flat, t.aa)  # (B, C, L, L)
    g_ba = take(flat, t.ba)
    pa, pb = take(p, t.strong), take(p, t.weak)
    scalar_noise = isinstance(noise, float)
    na, nb = (noise, noise) if scalar_noise else (take(noise, t.strong), take(noise, t.weak))
    # q[l, j] = |h_b,l w_j|^2 with W = ZF on the strong rows; g = |h_a,l w_l|^2
    gram_inv, g = zf_from_gram_inplace(g_aa)  # g_aa is a fresh gather
    q = zf_cross_gain(gram_inv, g, g_ba)
    P = pa + pb  # cluster powers P_l
    q_flat = q.reshape(q.shape[:-2] + (L * L,))
    q_own = q_flat[..., :: L + 1]  # |h_b,l w_l|^2
    if L == 2:  # the other cluster's beam: q[0, 1], q[1, 0]
        inter = q_flat[..., 1:3] * P[..., ::-1]
    else:
        q_own = q_own.copy()
        q_flat[..., :: L + 1] = 0.0  # keep only the other clusters' beams
        inter = np.sum(q * P[..., None, :], axis=-1)  # sum_{j != l} P_j |h_b,l w_j|^2
    sig_b = pa * q_own
    sig_b += inter
    sig_b += nb
    gamma_b = pb * q_own
    gamma_b /= sig_b
    pa_g, pb_g = pa * g, pb * g
    gamma_ab = pb_g / (pa_g + na)
    sic_ok = gamma_ab >= gamma_b
    pb_g += na
    gamma_a = np.where(sic_ok, pa_g / na, pa_g / pb_g)
    sinr = np.where(t.mask, gamma_a[..., t.cluster_of], gamma_b[..., t.cluster_of])
    rate = np.log2(1.0 + sinr)
    rate *= bw if isinstance(bw, float) else bw[:, None, :]
    return rate, sinr, sic_ok


def _pairs(G, p, noise, bw, orders: _Orders, per_row: bool):
    """Two clusters (K = 4), every decoding order at once, batch innermost.

    The closed form of the 2x2 guarded inverse (same guard and unservable rule as
    :func:`.precoding.zf_from_gram`): with strong norms n_j, cross term c = G[a0, a1]
    and m_j = n_j + delta, det = m_0 m_1 - |c|^2, the ZF gains are g_0 = det/m_1,
    g_1 = det/m_0, and weak user l's row through beam j is U_lj / det with
    U_l0 = r_l0 m_1 - r_l1 conj(c), U_l1 = r_l1 m_0 - r_l0 c, r_lj = G[b_l, a_j].
    Every array is (..., B): the operations run along the batch, and numpy's array
    loops give the same numbers for any length, so a row never depends on the batch.
    G: (K*K, B) complex128 cluster-order Gram (row = flat index); p (K, B); noise, bw:
    floats or (K, B). Returns rate, sinr (K, C, B) and sic_ok (L, C, B), C orders
    (1 with per_row).
    """
    if per_row:
        take = lambda x, idx: np.take_along_axis(x, idx.reshape(-1, idx.shape[-1]), axis=0
                                                 ).reshape(idx.shape)  # noqa: E731
    else:
        take = lambda x, idx: x.take(idx, axis=0)  # noqa: E731
    E = take(G, orders.pair_entries)  # (7, C, B): n_0, n_1, c, r_00, r_01, r_10, r_11
    n = E[:2].real
    c = E[2]
    r0, r1 = E[3::2], E[4::2]  # (l, C, B): r_l0, r_l1
    pw = take(p, orders.pair_powers)  # (4, C, B): p_a0, p_a1, p_b0, p_b1
    pa, pb = pw[:2], pw[2:]
    delta = _TIKHONOV * ((n[0] + n[1]) / 2.0) + _FLOOR
    m = n + delta
    m0, m1 = m[0], m[1]
    det = m0 * m1 - (c * np.conj(c)).real
    gain = det / m[::-1]  # beam j: det / m_(1-j)
    gain = np.where((n > 0.0) & (gain > _UNSERVABLE * n), gain, 0.0)
    u = np.empty((2,) + r0.shape, dtype=r0.dtype)  # (j, l, C, B)
    np.subtract(r0 * m1, r1 * np.conj(c), out=u[0])
    np.subtract(r1 * m0, r0 * c, out=u[1])
    q = (u * np.conj(u)).real  # |U_lj|^2 ...
    # ... times g_j / det^2 = |h_b,l w_j|^2 (0 for an unservable beam, also when det
    # underflows to 0 on an all-zero channel: not 0/0)
    q *= np.divide(gain, det * det, out=np.zeros_like(gain), where=gain > 0.0)[:, None]
    q4 = q.reshape((4,) + q.shape[2:])  # (j, l) = (0,0), (0,1), (1,0), (1,1)
    q_own = q4[::3]
    inter = q4[2:0:-1] * (pa + pb)[::-1]  # l = 0: q[l=0, j=1], l = 1: q[l=1, j=0]
    if isinstance(noise, float):
        na = nb = noise
    else:
        nw = take(noise, orders.pair_powers)
        na, nb = nw[:2], nw[2:]
    gamma_b = pb * q_own / (pa * q_own + inter + nb)
    pa_g, pb_g = pa * gain, pb * gain
    gamma_ab = pb_g / (pa_g + na)
    sic_ok = gamma_ab >= gamma_b
    pb_g += na  # SIC fails: user a treats b as noise
    gamma_a = pa_g / np.where(sic_ok, na, pb_g)
    # position k of order c gets gamma_a or gamma_b of its cluster: one gather
    both = np.concatenate([gamma_a, gamma_b])  # (2 L, C, B)
    sinr = take(both.reshape(-1, both.shape[-1]), orders.pair_sinr_src)
    rate = np.log2(1.0 + sinr)
    rate *= bw if isinstance(bw, float) else bw[:, None, :]
    return rate, sinr, sic_ok


# the guard and unservable rule of precoding.zf_from_gram
_TIKHONOV, _FLOOR, _UNSERVABLE = 1e-12, 1e-150, 1e-10


def noma_rates_unchecked(H, p, clusters, noise, bw, rmin, strong_index=None) -> NomaRates:
    """:func:`noma_rates_bps` on trusted inputs (no checks).

    H (B, K, M) complex, p (B, K) float64, clusters (B, L, 2) int (each user once),
    noise, bw, rmin: Python floats or (B, K) float64, strong_index (B, L) 0/1 int or None.
    """
    B, K = H.shape[:2]
    L = K // 2
    rows = np.arange(B)[:, None]
    perm = clusters.reshape(B, K)  # cluster order -> user
    gram = gram_matrix(H[rows, perm])  # (B, K, K) in cluster order, shared by every order
    pc = p[rows, perm]
    if L == 2:  # the paper's two clusters: closed form, batch innermost
        G = np.ascontiguousarray(gram.reshape(B, K * K).T)
        return _two_clusters(G, pc.T, perm, noise, bw, rmin, strong_index)
    if not isinstance(noise, float):
        noise = np.broadcast_to(noise, (B, K))[rows, perm]
    if not isinstance(bw, float):
        bw = np.broadcast_to(bw, (B, K))[rows, perm]
    if strong_index is not None:
        order = strong_index.astype(np.int64)
        rate, sinr, ok = _evaluate(gram, pc, noise, bw, _orders(order[:, None, :], L), True)
        best_rate, best_sinr, best_ok = rate[:, 0], sinr[:, 0], ok[:, 0]
    else:
        t = _tables(L)
        rate, sinr, ok = _evaluate(gram, pc, noise, bw, t, False)
        if not isinstance(rmin, float):
            rmin = np.broadcast_to(rmin, (B, K))[rows, perm][:, None, :]
        # lexicographic (clusters with SIC ok, users at R_min), then the sum rate
        key = ok.sum(axis=2) * (K + 1) + (rate >= rmin).sum(axis=2)  # (B, C)
        keep = key == key.max(axis=1, keepdims=True)
        best = np.argmax(np.where(keep, rate.sum(axis=2), -np.inf), axis=1)  # first max on ties
        r = np.arange(B)
        best_rate, best_sinr, best_ok = rate[r, best], sinr[r, best], ok[r, best]
        order = t.combos[best]
    return _to_user_order(best_rate, best_sinr, order, best_ok, perm)


def _to_user_order(best_rate, best_sinr, order, best_ok, perm) -> NomaRates:
    """NomaRates with rate and SINR moved from cluster order back to user order."""
    B, K = perm.shape
    rows = np.arange(B)[:, None]
    rate_bps = np.empty((B, K))
    rate_bps[rows, perm] = best_rate
    sinr_u = np.empty((B, K))
    sinr_u[rows, perm] = best_sinr
    return NomaRates(rate_bps, sinr_u, order, best_ok)


def noma_rates_t(H_t, p, clusters, noise, bw, rmin, strong_index=None) -> NomaRates:
    """:func:`noma_rates_unchecked` on batch-innermost rows H_t (K, M, B).

    For two clusters and scalar noise and bandwidth, the Gram matrix is formed along the
    batch (complex128 multiply-adds over the M antennas, in order), then gathered into
    cluster order, without a per-row product; otherwise the batch-first kernel.
    """
    K, M, B = H_t.shape
    if K != 4 or not (isinstance(noise, float) and isinstance(bw, float)):
        return noma_rates_unchecked(np.moveaxis(H_t, -1, 0), p, clusters, noise, bw, rmin,
                                    strong_index)
    perm = clusters.reshape(B, K)
    perm_t = perm.T
    H = H_t.astype(np.complex128)
    Hc = np.conj(H)
    G = H[:, None, 0] * Hc[None, :, 0]  # (K, K, B): G[i, j] = sum_m H[i, m] conj(H[j, m])
    for mm in range(1, M):
        G += H[:, None, mm] * Hc[None, :, mm]
    # cluster order (i, j) -> flat index of (user i, user j, row) in G, and of (user, row)
    col = np.arange(B)
    user_row = perm_t * B + col  # (K, B)
    idx = (perm_t * (K * B))[:, None, :] + user_row[None, :, :]
    Gc = G.reshape(-1).take(idx.reshape(K * K, B))
    pc_t = np.asarray(p).T.ravel().take(user_row)
    return _two_clusters(Gc, pc_t, perm, noise, bw, rmin, strong_index)


def _two_clusters(G, pc_t, perm, noise, bw, rmin, strong_index) -> NomaRates:
    """Two clusters from the cluster-order Gram G (K*K, B) and powers pc_t (K, B)."""
    B, K = perm.shape
    L = K // 2
    rows = np.arange(B)[:, None]
    if not isinstance(noise, float):
        noise = np.broadcast_to(noise, (B, K))[rows, perm]
    if not isinstance(bw, float):
        bw = np.broadcast_to(bw, (B, K))[rows, perm]
    nz = noise if isinstance(noise, float) else np.ascontiguousarray(noise.T)
    bz = bw if isinstance(bw, float) else np.ascontiguousarray(bw.T)
    if strong_index is not None:
        order = strong_index.astype(np.int64)
        rate, sinr, ok = _pairs(G, pc_t, nz, bz, _orders_rows(order, L), True)
        best_rate, best_sinr, best_ok = rate[:, 0].T, sinr[:, 0].T, ok[:, 0].T
    else:
        t = _tables(L)
        rate, sinr, ok = _pairs(G, pc_t, nz, bz, t, False)  # (K, C, B)
        if not isinstance(rmin, float):
            rmin = np.broadcast_to(rmin, (B, K))[rows, perm].T[:, None, :]
        key = ok.sum(axis=0) * (K + 1) + (rate >= rmin).sum(axis=0)  # (C, B)
        keep = key == key.max(axis=0)
        best = np.argmax(np.where(keep, rate.sum(axis=0), -np.inf), axis=0)  # (B,)
        flat = best * B + np.arange(B)  # (order, row) -> column of the (.., C B) views
        best_rate = rate.reshape(K, -1).take(flat, axis=1).T
        best_sinr = sinr.reshape(K, -1).take(flat, axis=1).T
        best_ok = ok.reshape(L, -1).take(flat, axis=1).T
        order = t.combos[best]
    return _to_user_order(best_rate, best_sinr, order, best_ok, perm)


def noma_rates_bps(
    Hh,
    power_w,
    clusters,
    noise_w,
    bandwidth_hz,
    rate_min_bps,
    strong_index=None,
) -> NomaRates:
    """Per-user NOMA rates with fixed or dynamic decoding order (eqs. (12)-(21e)).

    Hh: (B, K, M) complex, combined rows h_k^H; K even, L = K/2, M >= L.
    power_w: (B, K) float >= 0, power radiated for each user's signal, W.
    clusters: (B, L, 2) int user indices, each user once (see pair_strong_weak).
    noise_w: sigma_k^2 in W, > 0, scalar or broadcastable to (B, K).
    bandwidth_hz: B_k in Hz, > 0, scalar or broadcastable to (B, K).
    rate_min_bps: R_min in bit/s, scalar or broadcastable to (B, K) (only
        used to choose the dynamic order).
    strong_index: (B, L) 0/1, which member of each cluster is the SIC user a
        (fixed order), or None for the dynamic order (Remark 2).

    Dynamic rule: all 2^L combinations are evaluated at once; combination c
    sets strong_index[l] = bit l of c. The chosen one maximises, in
    lexicographic order, (number of clusters with sic_ok, number of users with
    rate >= rate_min_bps, sum rate); exact ties go to the lowest c (c = 0 is
    "member 0 of every cluster is strong", the gain-stronger user when the
    clusters come from pair_strong_weak).

    Returns NomaRates(rate_bps (B,K), sinr (B,K), strong_index (B,L) int64,
    sic_ok (B,L) bool).
    """
    H = np.asarray(Hh)
    if H.ndim != 3:
        raise ValueError("Hh must be (B, K, M)")
    B, K, M = H.shape
    L = _check_even(K)
    if M < L:
        raise ValueError(f"NOMA zero-forcing needs M >= L clusters; got M={M}, L={L}")
    shape = (B, K)
    p = _powers(power_w, shape)
    noise = _positive("noise_w", noise_w, shape)
    bw = _positive("bandwidth_hz", bandwidth_hz, shape)
    rmin = np.asarray(rate_min_bps, dtype=np.float64)
    if np.any(np.isnan(rmin)):
        raise ValueError("rate_min_bps must not be NaN")
    try:
        rmin = np.broadcast_to(rmin, shape)
    except ValueError:
        raise ValueError(f"rate_min_bps must broadcast to {shape}") from None
    cl = _check_clusters(clusters, B, K, L)
    s = None
    if strong_index is not None:
        s = np.asarray(strong_index)
        if s.shape != (B, L) or not np.all((s == 0) | (s == 1)):
            raise ValueError(f"strong_index must be a 0/1 array of shape {(B, L)}")
    elif L > MAX_DYNAMIC_CLUSTERS:
        raise ValueError(f"dynamic order supports L <= {MAX_DYNAMIC_CLUSTERS} clusters, got L={L}")
    scalar = lambda given, full: float(given) if np.ndim(given) == 0 else full  # noqa: E731
    return noma_rates_unchecked(H, p, cl, scalar(noise_w, noise), scalar(bandwidth_hz, bw),
                                scalar(rate_min_bps, rmin), s)
