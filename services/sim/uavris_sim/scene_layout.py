"""What a scenario looks like in a SceneUpdate: buildings, the RIS panel and its facing.

Numpy and the scenario only (no Gymnasium): the gateway imports this to answer
``GET /runs/{id}/scene``, and the episode logger for the step-0 ``/scene`` of each file.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from uavris_common.config import ScenarioConfig
from uavris_common.scene import static_entities

from .world import WorldParams

RIS_DISPLAY_WIDTH_M = 8.0  # the real panel is centimetres wide: drawn enlarged, not to scale


def ris_corners_m(params: WorldParams) -> np.ndarray:
    """(4, 3) corners of the drawn RIS panel, in order around it."""
    s = params.scenario.ris
    w = RIS_DISPLAY_WIDTH_M
    h = w * s.num_elements_v / s.num_elements_h
    c, ah, av = params.ris_position_m, params.ris_axis_h, params.ris_axis_v
    return np.array([c - ah * w / 2 - av * h / 2, c + ah * w / 2 - av * h / 2,
                     c + ah * w / 2 + av * h / 2, c - ah * w / 2 + av * h / 2])


def buildings_lo_hi(params: WorldParams) -> np.ndarray:
    """(n, 2, 3) min/max corners of the buildings (none without a radio map)."""
    if params.buildings is None:
        return np.zeros((0, 2, 3))
    return np.stack([params.buildings.lo_m, params.buildings.hi_m], axis=1)


def static_scene_entities(params: WorldParams, timestamp_ns: int = 0) -> list[dict[str, Any]]:
    """The ``buildings`` and ``ris`` SceneEntities of a scenario."""
    return static_entities(buildings_lo_hi(params), ris_corners_m(params), params.ris_normal,
                           timestamp_ns=timestamp_ns)


def static_scene(scenario: ScenarioConfig) -> dict[str, Any]:
    """SceneUpdate with only the static entities of ``scenario``."""
    return {"deletions": [],
            "entities": static_scene_entities(WorldParams.from_scenario(scenario))}
