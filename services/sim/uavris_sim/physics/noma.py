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
    return _Orders(sel, strong, weak, mask, np.repeat(np.arange(L), 2),
                   strong[..., :, None] * K + strong[..., None, :],
                   weak[..., :, None] * K + strong[..., None, :])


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
    # back from cluster order to user order
    rate_bps = np.empty((B, K))
    rate_bps[rows, perm] = best_rate
    sinr_u = np.empty((B, K))
    sinr_u[rows, perm] = best_sinr
    return NomaRates(rate_bps, sinr_u, order, best_ok)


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
