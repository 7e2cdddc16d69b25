"""Array steering vectors for the UAV's ULA and the RIS's UPA.

Half-wavelength element spacing, so element ``m`` of a uniform linear array
(ULA) sees phase ``pi * m * cos(angle)`` relative to element 0, where
``cos(angle)`` is the direction cosine of the path with the array axis
(Wu & Zhang, IEEE TWC 2019, Sec. V; the seed paper's H_{U,S}, h_{U,k},
h_{S,k} in eqs. (7)-(8) use such responses for their LoS parts).
A uniform planar array (UPA) is the Kronecker product of two ULAs.
"""

from __future__ import annotations

import numpy as np

# Direction cosines from float geometry can overshoot 1 by rounding.
_COS_SLACK = 1e-6


def _check_cos(name: str, cos: np.ndarray) -> np.ndarray:
    cos = np.asarray(cos, dtype=np.float64)
    if not np.all(np.isfinite(cos)) or np.any(np.abs(cos) > 1.0 + _COS_SLACK):
        raise ValueError(f"{name} must be finite direction cosines in [-1, 1]")
    return cos


def _check_count(name: str, n) -> int:
    if int(n) != n or int(n) < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {n!r}")
    return int(n)


def ula_response(cos_angle, num_elements: int) -> np.ndarray:
    """ULA response ``a[m] = exp(j*pi*m*cos_angle)``, m = 0..M-1.

    cos_angle: (...,) float, direction cosine with the array axis, in [-1, 1].
    num_elements: M >= 1.
    Returns (..., M) complex64, unit-modulus entries; a^H a = M; all ones at
    broadside (cos_angle = 0).
    """
    cos = _check_cos("cos_angle", cos_angle)
    m = np.arange(_check_count("num_elements", num_elements), dtype=np.float64)
    return np.exp(1j * np.pi * cos[..., None] * m).astype(np.complex64)


def upa_response(cos_h, cos_v, num_h: int, num_v: int) -> np.ndarray:
    """UPA response, the Kronecker product of the two axis ULAs.

    cos_h, cos_v: (...,) float (broadcastable), direction cosines with the
    horizontal and vertical array axes, in [-1, 1].
    num_h, num_v: elements along each axis.
    Returns (..., num_h*num_v) complex64, row-major with h the slow index:
    entry ``ih*num_v + iv`` is ``exp(j*pi*(ih*cos_h + iv*cos_v))``.
    """
    a_h = ula_response(cos_h, num_h)
    a_v = ula_response(cos_v, num_v)
    a_h, a_v = a_h[..., :, None], a_v[..., None, :]
    out = a_h * a_v
    return out.reshape(out.shape[:-2] + (num_h * num_v,))


def direction_cosines(from_m, to_m, axis_h, axis_v) -> tuple[np.ndarray, np.ndarray]:
    """Cosines of the unit direction from ``from_m`` to ``to_m`` with two axes.

    from_m, to_m: (..., 3) float, positions in m (broadcastable); the array
    sits at ``from_m`` and the far end of the path at ``to_m``.
    axis_h, axis_v: (3,) array axes (normalised here; need not be unit).
    Returns (cos_h, cos_v), each (...,) float64 in [-1, 1].
    Raises ValueError if the two points coincide or an axis is zero.
    """
    d = np.asarray(to_m, dtype=np.float64) - np.asarray(from_m, dtype=np.float64)
    if d.shape[-1:] != (3,):
        raise ValueError("from_m and to_m must have a trailing dimension of 3")
    dist = np.linalg.norm(d, axis=-1)
    if np.any(dist == 0.0):
        raise ValueError("from_m and to_m must differ (zero-length path)")
    u = d / dist[..., None]
    out = []
    for name, axis in (("axis_h", axis_h), ("axis_v", axis_v)):
        axis = np.asarray(axis, dtype=np.float64)
        if axis.shape != (3,) or not np.linalg.norm(axis) > 0.0:
            raise ValueError(f"{name} must be a non-zero 3-vector")
        out.append(np.clip(u @ (axis / np.linalg.norm(axis)), -1.0, 1.0))
    return out[0], out[1]
