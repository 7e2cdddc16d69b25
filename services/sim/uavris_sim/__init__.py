"""Simulator of the RIS-aided UAV network (paper Sec. II) as Gymnasium environments."""

from __future__ import annotations

import gymnasium as gym

from .env import BatchedSim, UavRisEnv, UavRisVectorEnv, make_env, make_vector_env

ENV_ID = "uavris/UavRis-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="uavris_sim.env:UavRisEnv", disable_env_checker=True)

__all__ = ["BatchedSim", "UavRisEnv", "UavRisVectorEnv", "make_env", "make_vector_env", "ENV_ID"]
