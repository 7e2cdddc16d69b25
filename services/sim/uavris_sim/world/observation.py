"""The agent's observation of a state (paper Sec. III-B)."""

from __future__ import annotations

import numpy as np

from .params import WorldParams
from .state import WorldState


def observe(state: WorldState, params: WorldParams) -> np.ndarray:
    """(B, D) float32 in [0, 1]: phases / levels, UAV and users over the area, powers / P_max."""
    plan = params.plan
    b = state.uav_xy_m.shape[0]
    parts = [state.uav_xy_m, state.user_xy_m.reshape(b, -1), state.power_w]
    if params.observations.num_phases:
        parts.insert(0, state.phase_index)
    # every column as (x - offset) / scale: phase / levels, (xy - min) / span, p / P_max
    x = np.concatenate(parts, axis=1, dtype=np.float64)
    x -= plan.obs_offset
    x /= plan.obs_scale
    np.maximum(x, 0.0, out=x)
    np.minimum(x, 1.0, out=x)
    return x.astype(np.float32)
