"""Hyper-parameters of the learners, free of torch (the gateway imports them).

``DQNConfig`` (``dqn.py``, D-DQN / DQN), ``PPOConfig`` (``ppo.py``, batched PPO) and
``QLearningConfig`` (``qlearning.py``, all three in ``uavris_agent``) are validated here,
wherever the options come from: the REST gateway and ``uavris run`` check them at the door
through :func:`.algorithms.check_options`, the agent node and the in-process trainer when
they build the learner.

Upper bounds (``MAX_*``) keep one run within one machine of this project (2 cores,
24 GiB shared by the nodes): the networks, their target copy and the optimiser state
stay in the hundreds of MB, the replay memory in about a GB. They are far above what
the paper uses (Table II / Section V: width 50, 2 layers, memory 10 000, batch 128).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


__all__ = ["DQNConfig", "QLearningConfig", "PPOConfig", "MAX_ROLLOUT_SAMPLES",
           "DEFAULT_MAX_JOINT_ACTIONS", "MAX_HIDDEN",
           "MAX_HIDDEN_LAYERS", "MAX_REPLAY_CAPACITY", "MAX_BATCH_SIZE",
           "MAX_UPDATES_PER_STEP", "MAX_JOINT_ACTIONS", "MAX_BINS_PER_DIM"]

DEFAULT_MAX_JOINT_ACTIONS = 4096

# 1024 x 1024 x 8 layers ~ 8.4 M weights (~34 MB in float32) per network; with the
# target copy, gradients and Adam's two moments ~170 MB.
MAX_HIDDEN = 1024
MAX_HIDDEN_LAYERS = 8
# The memory holds two float32 observations and the int64 actions per transition:
# ~1 GB at 10^6 transitions for a 100-entry observation and 60 branches.
MAX_REPLAY_CAPACITY = 1_000_000
MAX_BATCH_SIZE = 16_384  # activations of one minibatch: 16384 x 1024 floats = 64 MB a layer
MAX_UPDATES_PER_STEP = 64  # gradient steps per env step: beyond this a run never ends
# The joint head has one output per joint action (hidden x joint weights): 1024 x 65536
# is 67 M weights (~270 MB); the joint Q-table holds one row of that length per state.
MAX_JOINT_ACTIONS = 65_536
MAX_BINS_PER_DIM = 1000
# PPO's rollout holds rollout_steps x B observations: 2^22 samples of a 100-entry
# observation are ~1.7 GB in float32 (with actions, log-probabilities, values, rewards).
MAX_ROLLOUT_SAMPLES = 1 << 22



def check_learning_rate_schedule(config) -> None:
    """Validate a config's lr fields; the floor only bounds the decaying schedule
    (a fixed rate may lie below it)."""
    floor = config.lr_floor
    if config.lr_schedule == "decaying" and floor is not None and floor > config.lr0:
        raise ValueError(f"lr_floor={floor} must be <= lr0={config.lr0}")

class _Config(BaseModel):
    # NaN and infinities are never a hyper-parameter (inf would pass "gt=0").
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="after")
    def _check(self):
        check_learning_rate_schedule(self)
        return self


class DQNConfig(_Config):
    """Hyper-parameters. Defaults from Table II where the paper gives them."""

    @model_validator(mode="after")
    def _one_update_rate(self):
        if self.updates_per_env_step is not None and self.updates_per_step != 1:
            raise ValueError("give updates_per_step or updates_per_env_step, not both")
        return self

    gamma: float = Field(0.7, ge=0.0, le=1.0, description="discount factor (Table II)")
    batch_size: int = Field(128, ge=1, le=MAX_BATCH_SIZE, description="minibatch size (Table II)")
    replay_capacity: int = Field(10000, ge=1, le=MAX_REPLAY_CAPACITY,
                                 description="replay memory size (Table II)")
    epsilon: float = Field(0.1, ge=0.0, le=1.0, description="exploration ratio, eq. (27) "
                           "(the final ratio when epsilon_start is set)")
    epsilon_start: float | None = Field(
        None, ge=0.0, le=1.0, description="None: constant epsilon (paper); else linear "
        "decay from this to epsilon over epsilon_decay_episodes")
    epsilon_decay_episodes: int = Field(0, ge=0, le=10_000_000)
    exploration: Literal["per_branch", "joint"] = "per_branch"
    lr0: float = Field(0.1, gt=0.0, description="initial learning rate alpha_0 (Table II)")
    lr_decay_eta: float = Field(0.001, ge=0.0, description="eta of eq. (28) (Table II)")
    lr_floor: float | None = Field(0.001, ge=0.0, description="'decays from 0.1 to 0.001'")
    lr_schedule: Literal["decaying", "fixed"] = "decaying"
    target_update_every: int = Field(
        100, ge=1, description="gradient steps between theta* <- theta (not in the paper)"
    )
    updates_per_step: int = Field(1, ge=1, le=MAX_UPDATES_PER_STEP,
                                  description="update() calls per vector step (B rows)")
    updates_per_env_step: float | None = Field(
        None, gt=0.0, le=MAX_UPDATES_PER_STEP,
        description="gradient steps per transition, whatever B (None: updates_per_step "
        "per vector step). 1/16 is the paper's 1 per vector step of 16 rows at any B")
    learning_starts: int = Field(
        1000, ge=1, description="stored transitions before the first gradient step"
    )
    random_warmup: bool = Field(
        True, description="uniform exploring actions until learning_starts transitions"
    )
    head: Literal["branching", "joint"] = "branching"
    dueling: bool = False
    hidden: int = Field(50, ge=1, le=MAX_HIDDEN, description="hidden width (Section V: 50)")
    num_hidden_layers: int = Field(2, ge=1, le=MAX_HIDDEN_LAYERS)
    max_joint_actions: int = Field(DEFAULT_MAX_JOINT_ACTIONS, ge=1, le=MAX_JOINT_ACTIONS)
    optimizer: Literal["sgd", "adam"] = "sgd"
    grad_clip_norm: float | None = Field(10.0, gt=0.0)
    loss: Literal["mse", "huber"] = "mse"
    double_q: bool = Field(False, description="Double-DQN target (van Hasselt et al. 2016)")
    n_step: int = Field(1, ge=1, le=64, description="rewards summed per TD target")
    reward_scale: float = Field(1.0, gt=0.0, description="rewards are multiplied before storing")
    seed: int = Field(0, ge=0)


class QLearningConfig(_Config):
    """Tabular Q-learning, eq. (22) (``qlearning.py``)."""

    gamma: float = Field(0.7, ge=0.0, le=1.0)
    epsilon: float = Field(0.1, ge=0.0, le=1.0)
    exploration: Literal["per_branch", "joint"] = "per_branch"
    lr0: float = Field(0.1, gt=0.0, le=1.0)
    lr_decay_eta: float = Field(0.001, ge=0.0)
    lr_floor: float | None = Field(0.001, ge=0.0)
    lr_schedule: Literal["decaying", "fixed"] = "decaying"
    table: Literal["factored", "joint"] = "factored"
    max_joint_actions: int = Field(DEFAULT_MAX_JOINT_ACTIONS, ge=1, le=MAX_JOINT_ACTIONS)
    bins_per_dim: int | list[int] = 10
    init_q: float = 0.0
    reward_scale: float = Field(1.0, gt=0.0)
    seed: int = Field(0, ge=0)

    @field_validator("bins_per_dim")
    @classmethod
    def _bins(cls, value: int | list[int]) -> int | list[int]:
        if any(b > MAX_BINS_PER_DIM for b in (value if isinstance(value, list) else [value])):
            raise ValueError(f"bins must be <= {MAX_BINS_PER_DIM} per entry")
        return value


class PPOConfig(_Config):
    """Batched PPO (``ppo.py``): clipped surrogate, GAE(lambda), separate actor and
    critic MLPs, one categorical head per action branch.

    Defaults are the usual ones of Schulman et al. 2017 / CleanRL for vectorised
    environments, sized for B = 1,024 worlds: a rollout of 16 slots is 16,384 samples,
    4 epochs of 4 minibatches of 4,096 (16 gradient steps per rollout). 2 epochs run
    ~1.5x faster and reach paper-default's thresholds sooner, but on `small` they do not
    beat the best constant action where 4 epochs do (docs/performance.md).
    ``gamma`` and ``reward_scale`` are ``ddqn-tuned``'s (a 60-slot episode, per-slot
    rewards -1 .. -41).
    """

    rollout_steps: int = Field(16, ge=1, le=4096, description="slots per world per rollout")
    epochs: int = Field(4, ge=1, le=100, description="passes over each rollout")
    minibatches: int = Field(4, ge=1, le=4096, description="minibatches per epoch")
    gamma: float = Field(0.95, ge=0.0, le=1.0, description="discount factor")
    gae_lambda: float = Field(0.95, ge=0.0, le=1.0, description="lambda of GAE")
    clip_coef: float = Field(0.2, gt=0.0, le=10.0, description="PPO ratio clip epsilon")
    clip_value: bool = Field(False, description="clip the value update like the ratio")
    value_coef: float = Field(0.5, ge=0.0, description="weight of the value loss")
    entropy_coef: float = Field(0.01, ge=0.0, description="weight of the entropy bonus")
    normalize_advantages: bool = Field(True, description="per-minibatch advantage whitening")
    max_grad_norm: float | None = Field(0.5, gt=0.0, description="global gradient-norm clip")
    target_kl: float | None = Field(None, gt=0.0, description="stop a rollout's epochs early "
                                    "once the approximate KL exceeds this")
    lr0: float = Field(1e-3, gt=0.0, description="Adam learning rate (initial, if decaying)")
    lr_decay_eta: float = Field(0.0, ge=0.0, description="eta of eq. (28), per round")
    lr_floor: float | None = Field(None, ge=0.0)
    lr_schedule: Literal["decaying", "fixed"] = "fixed"
    hidden: int = Field(128, ge=1, le=MAX_HIDDEN, description="hidden width, actor and critic")
    activation: Literal["tanh", "relu"] = Field("tanh", description="hidden-layer nonlinearity")
    num_hidden_layers: int = Field(2, ge=1, le=MAX_HIDDEN_LAYERS)
    reward_scale: float = Field(0.1, gt=0.0, description="rewards are multiplied before use")
    seed: int = Field(0, ge=0)
