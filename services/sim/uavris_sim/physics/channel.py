"""Small-scale fading and link channels (seed paper eq. (4); Wu & Zhang 2019).

A link's channel is ``10^(-PL/20) * h`` with ``h`` Rician: a deterministic LoS
component plus a scattered CN(0, 1) part, weighted by the Rician factor K
(linear). With a unit-modulus LoS component, E|h|^2 = 1, so E|channel|^2 is
the path gain 10^(-PL/10).
"""

from __future__ import annotations

import numpy as np

from .rng import RandomSource


def _per_link(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """Broadcast a per-link value to (B, ..., 1).

    Accepted: broadcastable to the link shape ``shape[:-1]`` (one value per
    link, shared by its n elements), or, with as many dims as ``shape``,
    broadcastable to the full shape (e.g. (B, 1, 1) for a (B, N, M) matrix).
    """
    v = np.asarray(value, dtype=np.float64)
    try:
        if v.ndim == len(shape):
            return np.broadcast_to(v, shape)
        return np.broadcast_to(v, shape[:-1])[..., None]
    except ValueError:
        raise ValueError(
            f"{name} must broadcast to {shape[:-1]} (per link) or {shape}, got shape {v.shape}"
        ) from None


def _check_los(los_component) -> np.ndarray:
    los = np.asarray(los_component)
    if los.ndim < 2:
        raise ValueError("los_component must be (B, ..., n): batch first, elements last")
    return los.astype(np.complex64, copy=False)


def rician_fading(los_component, k_factor_lin, rng: RandomSource) -> np.ndarray:
    """Rician fading ``sqrt(K/(K+1)) * los + sqrt(1/(K+1)) * CN(0, 1)``.

    los_component: (B, ..., n) complex, LoS response (unit modulus for
    E|h|^2 = 1).
    k_factor_lin: float >= 0 or inf, broadcastable to (B, ...): one K per link
    (shared by the link's n elements); an array with los's ndim broadcasts to
    los's full shape instead. K = inf is pure LoS, K = 0 Rayleigh.
    rng: RandomSource; one ``complex_normal(los.shape)`` draw, skipped when
    every K is inf (so pure-LoS links cost no random numbers).
    Returns (B, ..., n) complex64.
    """
    los = _check_los(los_component)
    k = np.asarray(k_factor_lin, dtype=np.float64)
    if np.any(np.isnan(k)) or np.any(k < 0.0):
        raise ValueError("k_factor_lin must be >= 0 (inf allowed for pure LoS)")
    k = _per_link("k_factor_lin", k, los.shape)
    if np.all(np.isinf(k)):
        return los.copy()
    inf = np.isinf(k)
    kf = np.where(inf, 0.0, k)  # avoid inf/inf; inf rows are fixed below
    w_los = np.where(inf, 1.0, np.sqrt(kf / (kf + 1.0))).astype(np.float32)
    w_nlos = np.where(inf, 0.0, np.sqrt(1.0 / (kf + 1.0))).astype(np.float32)
    scatter = np.asarray(rng.complex_normal(los.shape)).astype(np.complex64, copy=False)
    return w_los * los + w_nlos * scatter


def link_channel(pathloss_db, los_component, k_factor_lin, rng: RandomSource) -> np.ndarray:
    """Link channel ``10^(-PL/20) * rician_fading(los, K)`` (seed eq. (4)).

    pathloss_db: float, path loss in dB, broadcastable to (B, ...) (per link)
        or, with los's ndim, to los's full shape (e.g. (B, 1, 1) for H_{U,S}).
    los_component, k_factor_lin, rng: as :func:`rician_fading`.
    Returns (B, ..., n) complex64 with E|entry|^2 = 10^(-PL/10) for unit-modulus LoS.
    """
    pl = np.asarray(pathloss_db, dtype=np.float64)
    if not np.all(np.isfinite(pl)):
        raise ValueError("pathloss_db must be finite")
    h = rician_fading(los_component, k_factor_lin, rng)
    amp = _per_link("pathloss_db", 10.0 ** (-pl / 20.0), h.shape).astype(np.float32)
    return amp * h


def cascade_los_matrix(a_ris, a_uav) -> np.ndarray:
    """LoS part of H_{U,S}: the outer product ``a_ris a_uav^H``.

    a_ris: (B, N) complex, RIS response towards the UAV.
    a_uav: (B, M) complex, UAV array response towards the RIS.
    Returns (B, N, M) complex64.
    """
    a_ris = np.asarray(a_ris).astype(np.complex64, copy=False)
    a_uav = np.asarray(a_uav).astype(np.complex64, copy=False)
    if a_ris.ndim != 2 or a_uav.ndim != 2 or a_ris.shape[0] != a_uav.shape[0]:
        raise ValueError("a_ris must be (B, N) and a_uav (B, M) with the same B")
    return a_ris[:, :, None] * np.conj(a_uav)[:, None, :]
