"""Spatially correlated large-scale shadowing: Gudmundson's exponential model as AR(1).

Gudmundson (Electronics Letters 27(23), 1991) measured that the log-normal shadowing
seen by a terminal moving a distance d keeps the correlation ``exp(-d / d_corr)``;
3GPP TR 38.901 Table 7.5-6 gives ``d_corr`` per scenario (shadow-fading "correlation
distance": UMi-Street Canyon 10 m LoS, 13 m NLoS; UMa 37 m / 50 m; RMa 37 m / 120 m).
Sampled at the slots, the process is a first-order autoregression on the standardised
shadowing ``z`` (unit variance; the dB value is ``sigma * z``)::

    z_t = rho_t z_{t-1} + sqrt(1 - rho_t^2) n_t,   rho_t = exp(-d_t / d_corr),

with ``n_t`` i.i.d. N(0, 1). If ``z_0`` is N(0, 1), every ``z_t`` is N(0, 1) (the marginal
is the model's sigma whatever the path) and ``corr(z_t, z_{t+n}) = exp(-(d_t+1 + ... +
d_t+n) / d_corr)``: exactly Gudmundson's law along a straight path at constant speed.

Both ends of a UAV-user link move. The correlation is taken as separable in the two
ends' positions, ``exp(-d_uav / d_corr) exp(-d_user / d_corr)``, so ``d_t`` is the sum of
the distances the two ends moved in the slot: the shadow belongs to the places of both
ends (moving both the same way over new ground still decorrelates it). ns-3's 3GPP model
uses the change of the relative vector instead, which is never larger than this sum.

``d_corr = 0`` is the i.i.d. limit (a fresh draw every slot, whatever the motion).
"""

from __future__ import annotations

import numpy as np


def shadow_correlation(moved_m, decorrelation_m: float) -> np.ndarray:
    """rho = exp(-moved / d_corr), elementwise; 0 everywhere when ``decorrelation_m`` is 0.

    moved_m: (...) float >= 0, distance moved since the last value, in m.
    """
    d = float(decorrelation_m)
    if d < 0 or not np.isfinite(d):
        raise ValueError(f"decorrelation_m must be finite and >= 0, got {decorrelation_m}")
    moved = np.asarray(moved_m, dtype=np.float64)
    if d == 0.0:
        return np.zeros_like(moved)
    return np.exp(-moved / d)


def correlated_shadow(prev, innovation, moved_m, decorrelation_m: float) -> np.ndarray:
    """The standardised shadowing after moving ``moved_m``: one AR(1) step.

    prev: (...) float, z of the last slot (unit variance), or None for the first value
    (then the innovation itself, a stationary start).
    innovation: (...) float, fresh N(0, 1) draws.
    Returns (...) float64 ``rho prev + sqrt(1 - rho^2) innovation``; with
    ``decorrelation_m == 0`` exactly ``innovation`` (i.i.d. shadowing).
    """
    n = np.asarray(innovation, dtype=np.float64)
    if prev is None or float(decorrelation_m) == 0.0:
        shadow_correlation(0.0, decorrelation_m)  # validates decorrelation_m
        return n
    rho = shadow_correlation(moved_m, decorrelation_m)
    return rho * np.asarray(prev, dtype=np.float64) + np.sqrt(1.0 - rho * rho) * n
