"""The learners' hyper-parameter models: moved to :mod:`uavris_common.agent_configs` (the
gateway and the launcher check options with them and import only ``uavris_common``);
re-exported for the agent's modules."""

from uavris_common.agent_configs import (  # noqa: F401
    DEFAULT_MAX_JOINT_ACTIONS,
    MAX_BATCH_SIZE,
    MAX_BINS_PER_DIM,
    MAX_HIDDEN,
    MAX_HIDDEN_LAYERS,
    MAX_JOINT_ACTIONS,
    MAX_REPLAY_CAPACITY,
    MAX_ROLLOUT_SAMPLES,
    MAX_UPDATES_PER_STEP,
    DQNConfig,
    PPOConfig,
    QLearningConfig,
)
from uavris_common.agent_configs import __all__  # noqa: F401
