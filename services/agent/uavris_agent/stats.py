"""Confidence intervals for the result tables (one definition for every figure)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ci95_half_width", "mean_ci"]

# Student t quantiles t_{0.975, n-1} for n = 2..30 (n > 30: normal 1.96).
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045]


def ci95_half_width(values) -> float | None:
    """Half-width of the 95 % t-interval of the mean (None for a single value)."""
    x = np.asarray(values, dtype=np.float64)
    n = x.size
    if n < 2:
        return None
    t = _T975[n - 2] if n - 2 < len(_T975) else 1.96
    return float(t * x.std(ddof=1) / math.sqrt(n))


def mean_ci(values) -> tuple[float, float | None]:
    """(mean, 95 % half-width) of the finite values; (nan, None) when there are none."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), None
    return float(x.mean()), ci95_half_width(x)
