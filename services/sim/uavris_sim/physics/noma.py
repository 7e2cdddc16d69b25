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
from .precoding import gram_matrix, zf_cross_gain, zf_from_gram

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


def _evaluate(gram, p, noise, bw, clusters, sel):
    """Rates for C decoding-order combinations.

    gram (B,K,K) = Hh Hh^H of all users; p, noise, bw (B,K); clusters (B,L,2);
    sel (B,C,L) 0/1. Every combination's ZF needs only inner products of user
    rows, so they are gathered from one all-user Gram matrix.
    Returns rate, sinr (B,C,K) and sic_ok (B,C,L).
    """
    B, K = gram.shape[:2]
    C, L = sel.shape[1], sel.shape[2]
    rows = np.arange(B)[:, None, None]
    rows4 = rows[..., None]
    m0, m1 = clusters[:, None, :, 0], clusters[:, None, :, 1]  # (B,1,L)
    a = np.where(sel == 0, m0, m1)  # (B,C,L) strong users
    b = np.where(sel == 0, m1, m0)  # weak users
    # q[l, j] = |h_b,l w_j|^2 with W = ZF on the strong rows; g = |h_a,l w_l|^2
    gram_inv, g = zf_from_gram(gram[rows4, a[..., :, None], a[..., None, :]])
    q = zf_cross_gain(gram_inv, g, gram[rows4, b[..., :, None], a[..., None, :]])
    pa, pb = p[rows, a], p[rows, b]
    na, nb = noise[rows, a], noise[rows, b]
    P = pa + pb  # cluster powers P_l
    diag = np.arange(L)
    q_own = q[..., diag, diag].copy()  # |h_b,l w_l|^2
    q[..., diag, diag] = 0.0  # keep only the other clusters' beams
    inter = np.sum(q * P[..., None, :], axis=-1)  # sum_{j != l} P_j |h_b,l w_j|^2
    gamma_b = pb * q_own / (pa * q_own + inter + nb)
    gamma_ab = pb * g / (pa * g + na)
    sic_ok = gamma_ab >= gamma_b
    gamma_a = np.where(sic_ok, pa * g / na, pa * g / (pb * g + na))

    sinr = np.empty((B, C, K))
    idx = np.concatenate([a, b], axis=2)
    np.put_along_axis(sinr, idx, np.concatenate([gamma_a, gamma_b], axis=2), axis=2)
    rate = bw[:, None, :] * np.log2(1.0 + sinr)
    return rate, sinr, sic_ok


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
    gram = gram_matrix(H)  # (B, K, K), shared by every decoding order

    if strong_index is not None:
        s = np.asarray(strong_index)
        if s.shape != (B, L) or not np.all((s == 0) | (s == 1)):
            raise ValueError(f"strong_index must be a 0/1 array of shape {(B, L)}")
        sel = s.astype(np.int64)[:, None, :]
        rate, sinr, ok = _evaluate(gram, p, noise, bw, cl, sel)
        return NomaRates(rate[:, 0], sinr[:, 0], sel[:, 0].copy(), ok[:, 0])

    if L > MAX_DYNAMIC_CLUSTERS:
        raise ValueError(f"dynamic order supports L <= {MAX_DYNAMIC_CLUSTERS} clusters, got L={L}")
    combos = (np.arange(2**L)[:, None] >> np.arange(L)[None, :]) & 1  # (C, L)
    sel = np.broadcast_to(combos, (B,) + combos.shape)
    rate, sinr, ok = _evaluate(gram, p, noise, bw, cl, sel)
    n_sic = ok.sum(axis=2)  # (B, C)
    n_rate = (rate >= rmin[:, None, :]).sum(axis=2)
    sum_rate = rate.sum(axis=2)
    keep = n_sic == n_sic.max(axis=1, keepdims=True)
    n_rate = np.where(keep, n_rate, -1)
    keep &= n_rate == n_rate.max(axis=1, keepdims=True)
    best = np.argmax(np.where(keep, sum_rate, -np.inf), axis=1)  # first max on ties
    rows = np.arange(B)
    return NomaRates(
        rate_bps=rate[rows, best],
        sinr=sinr[rows, best],
        strong_index=combos[best].astype(np.int64),
        sic_ok=ok[rows, best],
    )
