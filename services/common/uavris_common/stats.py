"""Confidence intervals for the result tables (one definition for every figure)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ci95_half_width", "mean_ci", "t975", "welch_ci"]

# Student t quantiles t_{0.975, n-1} for n = 2..30 (n > 30: normal 1.96).
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045]


def t975(df: float) -> float:
    """t_{0.975, df}, df rounded down (a slightly wider interval) and >= 1."""
    k = max(1, int(math.floor(df)))
    return _T975[k - 1] if k - 1 < len(_T975) else 1.96


def ci95_half_width(values) -> float | None:
    """Half-width of the 95 % t-interval of the mean (None for a single value)."""
    x = np.asarray(values, dtype=np.float64)
    n = x.size
    if n < 2:
        return None
    return float(t975(n - 1) * x.std(ddof=1) / math.sqrt(n))


def welch_ci(a, b) -> tuple[float, float | None]:
    """(mean(a) - mean(b), 95 % half-width) for two independent samples (Welch's t,
    Welch-Satterthwaite degrees of freedom); None where a sample has < 2 values."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    diff = float(x.mean() - y.mean())
    if x.size < 2 or y.size < 2:
        return diff, None
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se2 = vx + vy
    if se2 == 0.0:
        return diff, 0.0
    df = se2 ** 2 / (vx ** 2 / (x.size - 1) + vy ** 2 / (y.size - 1))
    return diff, float(t975(df) * math.sqrt(se2))


def mean_ci(values) -> tuple[float, float | None]:
    """(mean, 95 % half-width) of the finite values; (nan, None) when there are none."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), None
    return float(x.mean()), ci95_half_width(x)
