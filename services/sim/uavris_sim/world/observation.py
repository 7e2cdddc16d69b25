"""The agent's observation of a state (paper Sec. III-B)."""

from __future__ import annotations

import numpy as np

from .params import WorldParams
from .state import WorldState


def observe(state: WorldState, params: WorldParams) -> np.ndarray:
    """(B, D) float32 in [0, 1]: phases / levels, UAV and users over the area, powers / P_max;
    with ``observation.feedback`` then the last slot's feedback (layout.ObservationLayout)."""
    plan = params.plan
    b = state.uav_xy_m.shape[0]
    parts = [state.uav_xy_m, state.user_xy_m.reshape(b, -1), state.power_w]
    if params.observations.num_phases:
        parts.insert(0, state.phase_index)
    if params.observations.feedback:
        parts += feedback_columns(state, params)
    # every column as (x - offset) / scale: phase / levels, (xy - min) / span, p / P_max
    x = np.concatenate(parts, axis=1, dtype=np.float64)
    x -= plan.obs_offset
    x /= plan.obs_scale
    np.maximum(x, 0.0, out=x)
    np.minimum(x, 1.0, out=x)
    return x.astype(np.float32)


def feedback_columns(state: WorldState, params: WorldParams) -> list[np.ndarray]:
    """The last slot's per-user feedback, unscaled, each (B, K): rate (bps), satisfied
    (0/1); NOMA also role (1 = the cluster's SIC user), partner index, cluster index."""
    rate = state.last_rate_bps
    cols = [rate, (rate >= params.rate_min_bps).astype(np.float64)]
    if params.observations.num_clusters:
        b, k = rate.shape
        clusters = state.clusters  # (B, L, 2) user indices
        rows = np.arange(b)[:, None]
        strong = np.take_along_axis(clusters, state.last_strong_index[..., None], axis=2)[..., 0]
        role = np.zeros((b, k))
        role[rows, strong] = 1.0
        partner = np.empty((b, k))
        partner[rows, clusters[..., 0]] = clusters[..., 1]
        partner[rows, clusters[..., 1]] = clusters[..., 0]
        cluster = np.empty((b, k))
        ids = np.broadcast_to(np.arange(clusters.shape[1]), clusters.shape[:2])
        cluster[rows, clusters[..., 0]] = ids
        cluster[rows, clusters[..., 1]] = ids
        cols += [role, partner, cluster]
    return cols
