"""The run-control protocol's vocabulary: node kinds, timeouts, run states, errors, ids,
and the ``RunRequest`` / ``Assignment`` / ``RunOutcome`` types (docs/protocol.md)."""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue, field_validator

from ..messages import Status
from ..topics import ID_PATTERN, validate_id

NODE_KINDS = ("sim", "agent")

# --- timeouts of the protocol (docs/protocol.md, "Timeouts") -----------------------------
PING_TIMEOUT_S = 1.0  # a live node answers a ping in milliseconds
CONTROL_TIMEOUT_S = 10.0  # start_run may read a checkpoint
CONTROL_ATTEMPTS = 4  # a query can beat the queryable's declaration: ask again
RETRY_PAUSE_S = 0.1
STATUS_PERIOD_S = 1.0  # nodes repeat the Status of each active run this often
SPEC_RESEND_S = 0.2  # the sim re-publishes the EnvSpec until the agent acks it
HANDSHAKE_TIMEOUT_S = 30.0  # spec <-> ready handshake, and the agent's wait for a spec
PEER_APPEAR_TIMEOUT_S = 5.0  # the peer's liveliness token must be seen by then
DEFAULT_ACTION_TIMEOUT_S = 2.0  # re-request (re-publish State) after this long
DEFAULT_MAX_REREQUESTS = 15  # consecutive re-requests before the run fails

RunStateName = Literal["idle", "queued", "running", "completed", "failed", "stopped"]
ACTIVE_STATES = ("queued", "running")
FINAL_STATES = ("completed", "failed", "stopped")


class ControlError(RuntimeError):
    """A control operation could not be carried out (the message says why)."""


class NoIdleNodes(ControlError):
    """No live sim/agent node has room for another run."""


class RunStartError(ControlError):
    """A node refused or did not answer a start_run."""


def new_run_id() -> str:
    """``run-YYYYmmdd-HHMMSS-xxxxxx`` (UTC time and 24 random bits): sortable and unique."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return f"run-{stamp}-{secrets.token_hex(3)}"


class RunRequest(BaseModel):
    """Everything a run needs; the ``request`` entry of a start_run Control payload.

    ``scenario`` is a full ScenarioConfig dump (overrides already applied; ``overrides``
    is kept for the record). Node-side knobs: ``checkpoint_every`` (agent checkpoint and
    sim checkpoints kept), ``log_episodes`` / ``log_envs`` (MCAP files, rows logged), ``log_every`` /
    ``keep_last`` / ``keep_every`` (which episodes are written and kept, None: the sim
    node's ``UAVRIS_EPISODE_*`` settings),
    ``telemetry_every`` (steps between Telemetry samples, 0 = none), ``action_timeout_s``
    / ``max_rerequests`` (re-request policy of the sim).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    run_id: str | None = Field(None, pattern=f"^{ID_PATTERN}$")
    scenario: dict[str, JsonValue]
    algorithm: str = Field(min_length=1, max_length=32)
    episodes: int = Field(ge=1, le=999_999)
    seed: int = Field(0, ge=0)
    num_envs: int = Field(16, ge=1, le=65536)
    options: dict[str, JsonValue] = Field(default_factory=dict)
    overrides: dict[str, JsonValue] = Field(default_factory=dict)
    resume: bool = False
    checkpoint_every: int = Field(10, ge=1)
    log_episodes: bool = True
    log_envs: int = Field(4, ge=1)
    # episode retention (uavris_common.retention); None: the sim node's settings
    log_every: int | None = Field(None, ge=1)
    keep_last: int | None = Field(None, ge=0)
    keep_every: int | None = Field(None, ge=0)
    # a shadow run: the sim follows this twin's ingest feed in real time (num_envs 1;
    # uavris_sim.shadow_feed)
    shadow_twin: str | None = Field(None, pattern=f"^{ID_PATTERN}$")
    telemetry_every: int = Field(1, ge=0)
    action_timeout_s: float = Field(DEFAULT_ACTION_TIMEOUT_S, gt=0, le=3600)
    max_rerequests: int = Field(DEFAULT_MAX_REREQUESTS, ge=1)

    @field_validator("run_id")
    @classmethod
    def _id(cls, value: str | None) -> str | None:
        return None if value is None else validate_id(value, "run_id")


@dataclass(frozen=True)
class Assignment:
    """Where a started run lives."""

    run_id: str
    assignment_id: str
    sim_node: str
    agent_node: str
    start_episode: int
    request: RunRequest


@dataclass
class RunOutcome:
    run_id: str
    state: str  # completed | failed | stopped
    reason: str | None
    statuses: dict[str, Status] = field(default_factory=dict)  # node kind -> last Status
