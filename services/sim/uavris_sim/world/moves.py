"""UAV moves of the 'toward_user' action (``uav.move_action``; the paper's compass moves
are a table in the step plan)."""

from __future__ import annotations

import numpy as np


def toward_user_target(uav_xy_m, user_xy_m, move_index, step_m: float) -> np.ndarray:
    """(B, 2) where the UAV is headed: stay (index 0) or ``step_m`` straight toward user
    ``index - 1``'s position (B, K, 2) as the agent saw it, no further than the user.

    A straight step of the cruise length keeps the speed, hence the propulsion power of
    eq. (5), the same as a compass move; only the heading differs.
    """
    b = uav_xy_m.shape[0]
    user = np.maximum(move_index - 1, 0)
    delta = user_xy_m[np.arange(b), user] - uav_xy_m
    dist = np.sqrt((delta * delta).sum(axis=1))
    scale = np.where(dist > step_m, step_m / np.maximum(dist, 1e-12), 1.0)
    return uav_xy_m + np.where((move_index > 0)[:, None], delta * scale[:, None], 0.0)
