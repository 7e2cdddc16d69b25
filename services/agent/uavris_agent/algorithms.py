"""The algorithm registry: moved to :mod:`uavris_common.algorithms` (the gateway and the
launcher read it and import only ``uavris_common``); re-exported for the agent's modules,
under the name the agent gave the registry (``ALGORITHMS`` here is the name -> entry dict,
:data:`uavris_common.algorithms.REGISTRY`)."""

from uavris_common.algorithms import REGISTRY as ALGORITHMS  # noqa: F401
from uavris_common.algorithms import (  # noqa: F401
    TUNED_OPTIONS,
    Algorithm,
    OptionsInvalid,
    UnknownAlgorithm,
    agent_config,
    check_options,
)


def algorithm_names() -> tuple[str, ...]:
    return tuple(ALGORITHMS)
