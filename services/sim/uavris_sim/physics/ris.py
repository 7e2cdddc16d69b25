"""RIS reflection and the combined UAV->user channel (seed paper eqs. (7)-(8)).

Each element n reflects with ``phi_n = beta * exp(j*theta_n)``; Theta =
diag(phi). The user k's combined channel row is
``h_k^H = h_{U,k}^H + h_{S,k}^H Theta H_{U,S}``.
The paper's phase actions move theta in steps of pi/10, i.e. a phase grid of
``num_levels = 20`` levels over [0, 2*pi).
"""

from __future__ import annotations

import numpy as np

_TWO_PI = 2.0 * np.pi


def _check_levels(num_levels) -> int:
    if int(num_levels) != num_levels or int(num_levels) < 1:
        raise ValueError(f"num_levels must be an integer >= 1, got {num_levels!r}")
    return int(num_levels)


def phase_from_index(index, num_levels: int) -> np.ndarray:
    """Phase ``theta = 2*pi*index/num_levels`` (rad).

    index: (B, N) int in [0, num_levels).
    Returns (B, N) float64 in [0, 2*pi).
    """
    levels = _check_levels(num_levels)
    idx = np.asarray(index)
    if not np.issubdtype(idx.dtype, np.integer):
        raise ValueError("index must be an integer array")
    if np.any(idx < 0) or np.any(idx >= levels):
        raise ValueError(f"index must lie in [0, {levels})")
    return idx.astype(np.float64) * (_TWO_PI / levels)


def reflection_coefficients(theta_rad, amplitude=1.0) -> np.ndarray:
    """Reflection coefficients ``phi = beta * exp(j*theta)`` (eq. (21c) wants beta = 1).

    theta_rad: (B, N) float, phase in rad.
    amplitude: beta in [0, 1], scalar or broadcastable to (B, N).
    Returns (B, N) complex64.
    """
    theta = np.asarray(theta_rad, dtype=np.float64)
    beta = np.asarray(amplitude, dtype=np.float64)
    if np.any(~np.isfinite(beta)) or np.any(beta < 0.0) or np.any(beta > 1.0):
        raise ValueError("amplitude must lie in [0, 1]")
    return (beta * np.exp(1j * theta)).astype(np.complex64)


def combined_channel(h_direct, h_ris_user, H_uav_ris, phi) -> np.ndarray:
    """Combined channel rows ``h_k^H = h_{U,k}^H + h_{S,k}^H Theta H_{U,S}`` (eqs. (7)-(8)).

    h_direct: (B, K, M) complex, rows h_{U,k}^H.
    h_ris_user: (B, K, N) complex, rows h_{S,k}^H.
    H_uav_ris: (B, N, M) complex, H_{U,S}.
    phi: (B, N) complex, diagonal of Theta.
    Returns (B, K, M) complex64. Theta is applied as a row scaling of
    h_{S,k}^H (no N x N diagonal is built), then one batched matmul.
    """
    hd = np.asarray(h_direct)
    hs = np.asarray(h_ris_user)
    H = np.asarray(H_uav_ris)
    ph = np.asarray(phi)
    if hd.ndim != 3 or hs.ndim != 3 or H.ndim != 3 or ph.ndim != 2:
        raise ValueError(
            "expected h_direct (B,K,M), h_ris_user (B,K,N), H_uav_ris (B,N,M), phi (B,N)"
        )
    B, K, M = hd.shape
    N = ph.shape[1]
    if hs.shape != (B, K, N) or H.shape != (B, N, M) or ph.shape != (B, N):
        raise ValueError(
            f"shape mismatch: h_direct {hd.shape}, h_ris_user {hs.shape}, "
            f"H_uav_ris {H.shape}, phi {ph.shape}"
        )
    c64 = np.complex64
    scaled = hs.astype(c64, copy=False) * ph.astype(c64, copy=False)[:, None, :]
    out = np.matmul(scaled, H.astype(c64, copy=False))
    out += hd.astype(c64, copy=False)
    return out


def coherent_phases(direct_term, cascade_terms) -> np.ndarray:
    """Phases that align every reflected path with the direct one (Wu & Zhang, TWC 2019).

    For a beam w, user k receives ``h_{U,k}^H w + sum_n c_n e^{j theta_n}`` with
    ``c_n = [h_{S,k}^H]_n [H_{U,S} w]_n``; pass ``direct_term = h_{U,k}^H w`` and
    ``cascade_terms = c``. The optimum of |.| is ``theta_n = arg(direct) - arg(c_n)``.
    direct_term: (B,) complex; cascade_terms: (B, N) complex.
    Returns (B, N) float64 in [0, 2*pi). A zero term has arg 0 by numpy's convention.
    """
    d = np.asarray(direct_term)
    c = np.asarray(cascade_terms)
    if d.ndim != 1 or c.ndim != 2 or c.shape[0] != d.shape[0]:
        raise ValueError("direct_term must be (B,) and cascade_terms (B, N)")
    arg_d = np.angle(d.astype(np.complex128))[:, None]
    theta = np.mod(arg_d - np.angle(c.astype(np.complex128)), _TWO_PI)
    # mod of a tiny negative number rounds to exactly 2*pi
    return np.where(theta >= _TWO_PI, 0.0, theta)


def quantise_phase_index(theta_rad, num_levels: int) -> np.ndarray:
    """Index of the nearest phase level (error <= pi/num_levels, wrapping at 2*pi).

    theta_rad: (...,) float, any real phase in rad.
    Returns (...,) int64 in [0, num_levels).
    """
    levels = _check_levels(num_levels)
    theta = np.asarray(theta_rad, dtype=np.float64)
    if not np.all(np.isfinite(theta)):
        raise ValueError("theta_rad must be finite")
    idx = np.rint(np.mod(theta, _TWO_PI) * (levels / _TWO_PI)).astype(np.int64)
    return np.mod(idx, levels)


def mrt_aligned_phases(h_direct_row, h_ris_user_row, H_uav_ris) -> np.ndarray:
    """The closed-form phases for one user: MRT beam on its direct link, every reflected
    path rotated onto the direct one (Wu & Zhang, TWC 2019; the simulator's 'aligned' RIS).

    h_direct_row: (B, M) complex, the user's row h_{U,k}^H; h_ris_user_row: (B, N) complex,
    its row h_{S,k}^H; H_uav_ris: (B, N, M) complex.
    Returns (B, N) float64 phases in [0, 2*pi) (quantise with :func:`quantise_phase_index`).
    With a rank-one (pure LoS) UAV-RIS link these phases maximise the user's channel
    gain ||h_k||^2 exactly: all reflected terms co-phased, their sum aligned with the
    direct row's projection on the UAV-RIS direction.
    """
    hd = np.asarray(h_direct_row)
    hs = np.asarray(h_ris_user_row)
    H = np.asarray(H_uav_ris)
    if hd.ndim != 2 or hs.ndim != 2 or H.shape != (hd.shape[0], hs.shape[1], hd.shape[1]):
        raise ValueError("expected h_direct_row (B, M), h_ris_user_row (B, N), "
                         "H_uav_ris (B, N, M)")
    hd = hd.astype(np.complex128)
    norm = np.linalg.norm(hd, axis=1, keepdims=True)
    w = np.conj(hd) / np.maximum(norm, 1e-300)  # MRT beam, unit norm
    direct_term = np.sum(hd * w, axis=1)
    cascade = hs * np.einsum("bnm,bm->bn", H.astype(np.complex128), w)
    return coherent_phases(direct_term, cascade)
