"""Large-scale path loss of the UAV links (seed paper eqs. (1)-(2); RIS links).

UAV-user link: 3GPP TR 36.777 (Rel-15) Annex B, scenario UMi-AV, valid for a
UAV height 22.5 m < h <= 300 m (and d2D <= 4 km, fc in GHz, distances in m).
Eq. (2) of the seed prints the LoS probability with ``(1 - d1/d2D)`` inside
the exponential; TR 36.777 has it outside, which is what is used here:
``P_LoS = d1/d2D + exp(-d2D/p1) * (1 - d1/d2D)``.

RIS links: ``C0 (d / 1 m)^(-alpha)`` (Wu & Zhang, IEEE TWC 2019), with
C0 = -30 dB at 1 m.

All functions broadcast over arrays and return float64.
"""

from __future__ import annotations

import numpy as np

UMI_AV_MIN_HEIGHT_M = 22.5  # exclusive
UMI_AV_MAX_HEIGHT_M = 300.0  # inclusive
DEFAULT_C0_DB = -30.0  # Wu & Zhang, IEEE TWC 2019: path loss at 1 m


def _height(height_m) -> np.ndarray:
    h = np.asarray(height_m, dtype=np.float64)
    if not np.all((h > UMI_AV_MIN_HEIGHT_M) & (h <= UMI_AV_MAX_HEIGHT_M)):
        raise ValueError(
            f"height_m must lie in ({UMI_AV_MIN_HEIGHT_M}, {UMI_AV_MAX_HEIGHT_M}] m "
            "(TR 36.777 UMi-AV validity range)"
        )
    return h


def _positive(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(a) & (a > 0.0)):
        raise ValueError(f"{name} must be finite and > 0")
    return a


def los_probability_umi_av(d2d_m, height_m) -> np.ndarray:
    """UMi-AV LoS probability, seed eq. (2) with the TR 36.777 bracket.

    d2d_m: (...) float, horizontal UAV-user distance in m, >= 0.
    height_m: (...) float, UAV height in m, in (22.5, 300].
    Returns (...) float64 in [0, 1]: 1 when d2D <= d1, else
    ``d1/d2D + exp(-d2D/p1) (1 - d1/d2D)`` with
    ``d1 = max(294.05 log10 h - 432.94, 18)``, ``p1 = 233.98 log10 h - 0.95``.
    """
    d2d = np.asarray(d2d_m, dtype=np.float64)
    if not np.all(np.isfinite(d2d) & (d2d >= 0.0)):
        raise ValueError("d2d_m must be finite and >= 0")
    h = _height(height_m)
    log_h = np.log10(h)
    d1 = np.maximum(294.05 * log_h - 432.94, 18.0)
    p1 = 233.98 * log_h - 0.95
    # d2D = 0 is inside the d1 disc; the guard only avoids a 0/0 warning.
    ratio = d1 / np.maximum(d2d, d1)
    far = ratio + np.exp(-d2d / p1) * (1.0 - ratio)
    return np.where(d2d <= d1, 1.0, np.clip(far, 0.0, 1.0))


def pathloss_umi_av_db(d3d_m, height_m, carrier_ghz, los) -> np.ndarray:
    """UMi-AV path loss in dB, seed eq. (1) (TR 36.777 Table B-2).

    d3d_m: (...) float, 3D UAV-user distance in m, > 0.
    height_m: (...) float, UAV height in m, in (22.5, 300].
    carrier_ghz: float or (...), carrier frequency in GHz, > 0.
    los: (...) bool, link state (True = LoS); all arguments broadcast.
    LoS: ``30.9 + (22.25 - 0.5 log10 h) log10 d3D + 20 log10 fc``;
    NLoS: ``max(PL_LoS, 32.4 + (43.2 - 7.6 log10 h) log10 d3D + 20 log10 fc)``.
    Returns (...) float64, a positive loss in dB.
    """
    d = _positive("d3d_m", d3d_m)
    h = _height(height_m)
    fc = _positive("carrier_ghz", carrier_ghz)
    los = np.asarray(los, dtype=bool)
    log_h, log_d, f_term = np.log10(h), np.log10(d), 20.0 * np.log10(fc)
    pl_los = 30.9 + (22.25 - 0.5 * log_h) * log_d + f_term
    pl_nlos = np.maximum(pl_los, 32.4 + (43.2 - 7.6 * log_h) * log_d + f_term)
    return np.where(los, pl_los, pl_nlos)


def shadow_fading_std_db(height_m, los) -> np.ndarray:
    """UMi-AV shadow-fading standard deviation in dB (TR 36.777 Table B-2).

    height_m: (...) float, UAV height in m, in (22.5, 300].
    los: (...) bool, link state; broadcasts with height_m.
    Returns (...) float64: LoS ``max(5 exp(-0.01 h), 2)`` dB, NLoS 8 dB.
    """
    h = _height(height_m)
    los = np.asarray(los, dtype=bool)
    return np.where(los, np.maximum(5.0 * np.exp(-0.01 * h), 2.0), 8.0)


def pathloss_exponent_db(distance_m, c0_db=DEFAULT_C0_DB, exponent=2.0) -> np.ndarray:
    """Distance-exponent model ``C0 (d / 1 m)^(-alpha)`` as a positive loss in dB.

    Used for the RIS links (seed Sec. II.B, after Wu & Zhang, IEEE TWC 2019).
    distance_m: (...) float, link distance in m, > 0.
    c0_db: float or (...), path gain at the 1 m reference in dB (default -30 dB).
    exponent: float or (...), path-loss exponent alpha, > 0 (seed Table II:
    UAV-user 3.5, UAV-RIS 2.2, RIS-user 2.8).
    Returns (...) float64, ``-c0_db + 10 alpha log10 d`` dB.
    """
    d = _positive("distance_m", distance_m)
    alpha = _positive("exponent", exponent)
    c0 = np.asarray(c0_db, dtype=np.float64)
    if not np.all(np.isfinite(c0)):
        raise ValueError("c0_db must be finite")
    return -c0 + 10.0 * alpha * np.log10(d)
