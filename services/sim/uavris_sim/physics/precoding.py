"""Zero-forcing precoding on combined channel rows (seed paper eqs. (9)-(10), (15)-(16)).

Rows convention: ``Hh`` (..., L, M) holds the rows h_l^H of the L served
beams (users in OMA, clusters' strong users in NOMA). The paper's
``G = H (H^H H)^{-1}`` is, in rows form, ``Hh^H (Hh Hh^H)^{-1}``; its column l
satisfies h_j^H g_l = delta_jl (eq. (9)) and has squared norm
``[(Hh Hh^H)^{-1}]_ll``.

Here the columns are normalised: ``w_l = g_l / ||g_l||``, so a beam radiated
with power p_l delivers ``p_l * g_l`` with the ZF gain
``g_l = |h_l^H w_l|^2 = 1 / [(Hh Hh^H)^{-1}]_ll``. This matches the paper's
form: its SNR p_l'/sigma^2 with radiated power ``tr(P' (H^H H)^{-1})``
(eq. (21f)) is ours with ``p_l' = p_l g_l``, and then the radiated power is
exactly ``sum_l p_l``.

Rank deficiency (the decision the model doc records): the Gram matrix gets a
Tikhonov guard ``delta = 1e-12 * mean(diag(Hh Hh^H)) + 1e-150`` (the floor
covers all-zero rows) so the inverse is always finite; a beam whose
ZF gain is below ``1e-10`` of its own row's squared norm (the row lies, to that
relative precision, in the span of the others) is declared unservable: gain 0
and a zero beam column. The guard biases well-conditioned gains by a relative
~1e-12, far below complex64 channel precision.
"""

from __future__ import annotations

import numpy as np

_TIKHONOV_REL = 1e-12
_UNSERVABLE_REL = 1e-10
# Absolute floor of the guard, for all-zero rows; its square must not underflow.
_GUARD_FLOOR = 1e-150
_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])


def _check_rows(Hh) -> np.ndarray:
    H = np.asarray(Hh)
    if H.ndim < 2:
        raise ValueError("Hh must be (..., L, M): rows h_l^H")
    L, M = H.shape[-2:]
    if M < L:
        raise ValueError(
            f"zero-forcing needs M >= L (antennas >= beams); got M={M}, L={L}"
        )
    if L < 1:
        raise ValueError("Hh must have at least one row (L >= 1)")
    return H


def _small_matmul(A, B) -> np.ndarray:
    """``A @ B`` for tiny batched matrices, looping over the inner dimension.

    Batched matmul pays a per-matrix overhead on thousands of 2x2..4x4 blocks;
    a few whole-array multiply-adds (inner dimension <= ~8) are faster.
    """
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for k in range(1, A.shape[-1]):
        out += A[..., :, k, None] * B[..., None, k, :]
    return out


def gram_matrix(Hh) -> np.ndarray:
    """``Hh Hh^H`` in complex128: entry (i, j) = h_i^H h_j.

    Hh: (..., L, M) complex rows. Returns (..., L, L) complex128, Hermitian.
    """
    H = np.asarray(Hh).astype(np.complex128)
    # One small BLAS product per matrix: faster than whole-array multiply-adds here,
    # and each matrix's result does not depend on how many are stacked.
    return np.matmul(H, np.conj(np.swapaxes(H, -1, -2)))


def _small_inv(G) -> np.ndarray:
    """Inverse of batched (..., L, L) matrices; closed forms for L <= 2."""
    L = G.shape[-1]
    if L == 1:
        return 1.0 / G
    if L == 2:
        a, b, c, d = G[..., 0, 0], G[..., 0, 1], G[..., 1, 0], G[..., 1, 1]
        inv_det = 1.0 / (a * d - b * c)
        # adjugate [[d, -b], [-c, a]]: the reversed, transposed matrix, signed
        adj = np.swapaxes(G[..., ::-1, ::-1], -1, -2) * _ADJ_SIGN
        adj *= inv_det[..., None, None]
        return adj
    return np.linalg.inv(G)


def zf_from_gram(gram) -> tuple[np.ndarray, np.ndarray]:
    """Guarded inverse of a Gram matrix ``Hh Hh^H`` and the ZF gains (see module doc).

    gram: (..., L, L) complex, Hermitian PSD (from :func:`gram_matrix`).
    Returns (gram_inv (..., L, L) complex128, gain (..., L) float64), gain 0
    for unservable beams.
    """
    return zf_from_gram_inplace(np.array(gram, dtype=np.complex128))  # copy: guard in place


def zf_from_gram_inplace(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`zf_from_gram` on a complex128 temporary, which it may overwrite."""
    G = np.ascontiguousarray(G)  # the diagonal view below must alias G
    L = G.shape[-1]
    diag = G.reshape(G.shape[:-2] + (L * L,))[..., :: L + 1]  # a view of the diagonal
    norm2 = diag.real.copy()  # ||h_l||^2, (..., L)
    delta = _TIKHONOV_REL * (norm2.sum(axis=-1) / L) + _GUARD_FLOOR  # mean over l
    diag += delta[..., None]
    gram_inv = _small_inv(G)
    gain = 1.0 / gram_inv.reshape(diag.shape[:-1] + (L * L,))[..., :: L + 1].real
    ok = (norm2 > 0.0) & (gain > _UNSERVABLE_REL * norm2)
    return gram_inv, np.where(ok, gain, 0.0)


def zf_cross_gain(gram_inv, gain, cross_gram) -> np.ndarray:
    """Gains ``|q_p^H w_l|^2`` of probe rows through unit-norm ZF beams.

    Never forms W: ``q_p^H w_l = [Q Hh^H (Hh Hh^H)^{-1}]_pl * sqrt(g_l)``
    (the unnormalised beam's norm is 1/sqrt(g_l), exact up to the guard).
    gram_inv, gain: from :func:`zf_from_gram` for the served rows Hh (..., L, M).
    cross_gram: (..., P, L) complex, ``Q Hh^H`` (entry (p, l) = q_p^H h_l).
    Returns (..., P, L) float64; 0 on unservable beams.
    """
    c = _small_matmul(np.asarray(cross_gram, dtype=np.complex128), gram_inv)
    out = c.real * c.real
    out += c.imag * c.imag
    out *= gain[..., None, :]
    return out


def zf_gram_inverse(Hh) -> tuple[np.ndarray, np.ndarray]:
    """:func:`zf_from_gram` of ``Hh Hh^H``, after checking M >= L."""
    return zf_from_gram_inplace(gram_matrix(_check_rows(Hh)))


def zf_solve(Hh) -> tuple[np.ndarray, np.ndarray]:
    """ZF beams and gains in complex128.

    Hh: (..., L, M) complex, rows h_l^H, M >= L.
    Returns (W, gain): W (..., M, L) complex128 with unit-norm columns (zero
    columns for unservable beams); gain (..., L) float64, 1/[(Hh Hh^H)^{-1}]_ll.
    """
    gram_inv, gain = zf_gram_inverse(Hh)
    H = np.asarray(Hh).astype(np.complex128)
    X = _small_matmul(np.conj(np.swapaxes(H, -1, -2)), gram_inv)  # unnormalised, (..., M, L)
    col_norm = np.sqrt(np.sum(X.real**2 + X.imag**2, axis=-2))  # (..., L)
    ok = gain > 0.0
    scale = np.where(ok, 1.0 / np.where(ok, col_norm, 1.0), 0.0)
    return X * scale[..., None, :], gain


def zf_precoder(Hh) -> np.ndarray:
    """Unit-norm ZF precoder (eqs. (10), (16), columns normalised).

    Hh: (B, L, M) complex, rows h_l^H; needs M >= L (ValueError otherwise).
    Returns W (B, M, L) complex64: column l is column l of
    ``Hh^H (Hh Hh^H)^{-1}`` divided by its norm, so ``Hh @ W`` is diagonal.
    Unservable beams (see module doc) get a zero column.
    """
    W, _ = zf_solve(Hh)
    return W.astype(np.complex64)


def zf_effective_gain(Hh) -> np.ndarray:
    """ZF gain ``g_l = |h_l^H w_l|^2 = 1/[(Hh Hh^H)^{-1}]_ll`` (eqs. (10), (16)).

    Hh: (B, L, M) complex, rows h_l^H; needs M >= L (ValueError otherwise).
    Returns (B, L) float64; 0 for unservable beams (never NaN).
    """
    return zf_gram_inverse(Hh)[1]
