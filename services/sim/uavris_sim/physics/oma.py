"""OMA downlink rates with ZF across all users (seed paper eqs. (6)-(11)).

Every user gets its own ZF beam (eqs. (9)-(10)), so multiuser interference
vanishes and ``SINR_k = p_k g_k / sigma_k^2`` with the unit-norm ZF gain g_k
(see :mod:`.precoding`); p_k is the power radiated on user k's beam. The
paper writes ``p_k / sigma^2`` with the unnormalised precoder; the two agree
with p_k' = p_k g_k (eq. (21f)). Rate ``R_k = B_k log2(1 + SINR_k)`` (eq. (11)).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .precoding import zf_effective_gain


class OmaRates(NamedTuple):
    rate_bps: np.ndarray  # (B, K) float64
    sinr: np.ndarray  # (B, K) float64, linear
    gain: np.ndarray  # (B, K) float64, ZF gain |h_k^H w_k|^2


def _positive(name: str, value, shape) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(v)) or np.any(v <= 0.0):
        raise ValueError(f"{name} must be finite and > 0")
    try:
        return np.broadcast_to(v, shape)
    except ValueError:
        raise ValueError(f"{name} must broadcast to {shape}, got shape {v.shape}") from None


def _powers(power_w, shape) -> np.ndarray:
    p = np.asarray(power_w, dtype=np.float64)
    if p.shape != shape:
        raise ValueError(f"power_w must have shape {shape}, got {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p < 0.0):
        raise ValueError("power_w must be finite and >= 0")
    return p


def oma_rates_bps(Hh, power_w, noise_w, bandwidth_hz) -> OmaRates:
    """Per-user OMA rates under ZF (eqs. (8)-(11)).

    Hh: (B, K, M) complex, combined rows h_k^H (see ris.combined_channel); M >= K.
    power_w: (B, K) float >= 0, power radiated on each user's beam, W.
    noise_w: sigma_k^2 in W, > 0, scalar or broadcastable to (B, K).
    bandwidth_hz: B_k in Hz, > 0, scalar or broadcastable to (B, K).
    Returns OmaRates(rate_bps, sinr, gain), each (B, K) float64.
    """
    H = np.asarray(Hh)
    if H.ndim != 3:
        raise ValueError("Hh must be (B, K, M)")
    shape = H.shape[:2]
    p = _powers(power_w, shape)
    noise = _positive("noise_w", noise_w, shape)
    bw = _positive("bandwidth_hz", bandwidth_hz, shape)
    gain = zf_effective_gain(H)
    sinr = p * gain / noise
    return OmaRates(rate_bps=bw * np.log2(1.0 + sinr), sinr=sinr, gain=gain)
