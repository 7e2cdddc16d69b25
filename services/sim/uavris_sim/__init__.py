"""Simulator of the RIS-aided UAV network (paper Sec. II) as Gymnasium environments.

The Gymnasium classes need the ``sim`` extra. Without Gymnasium (the gateway's image)
the numpy-only modules (``world``, ``physics``, ``scene_layout``) still import, and the
names below raise an ImportError that says so.
"""

from __future__ import annotations

__all__ = ["BatchedSim", "UavRisEnv", "UavRisVectorEnv", "make_env", "make_vector_env", "ENV_ID"]

ENV_ID = "uavris/UavRis-v0"

# installs the compiled implementation's resolver in world.seam (world never imports kernels)
from . import kernels  # noqa: E402, F401

try:
    import gymnasium as gym
except ModuleNotFoundError as exc:  # physics-only install
    if exc.name != "gymnasium":
        raise
    _MISSING = exc

    def __getattr__(name: str):
        if name in __all__:
            raise ImportError(f"uavris_sim.{name} needs Gymnasium (pip install "
                              f"'uavris-twin[sim]'): {_MISSING}") from _MISSING
        raise AttributeError(f"module 'uavris_sim' has no attribute {name!r}")
else:
    from .env import BatchedSim, UavRisEnv, UavRisVectorEnv, make_env, make_vector_env

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="uavris_sim.env:UavRisEnv",
                     disable_env_checker=True)
