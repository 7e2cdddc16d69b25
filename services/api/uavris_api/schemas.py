"""Request and response bodies of the REST API (pydantic v2).

Requests are strict (no ``"4"`` or ``true`` for an int) and forbid unknown fields;
ids follow the shared id rule of ``uavris_common.topics``.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    JsonValue,
    WithJsonSchema,
    model_validator,
)
from uavris_common.algorithms import REGISTRY
from uavris_common.config import ScenarioConfig
from uavris_common.retention import RETENTION_KNOBS
from uavris_common.topics import ID_PATTERN

from .store import RunRecord

ScenarioName = Annotated[str, Field(pattern=f"^{ID_PATTERN}$", min_length=1, max_length=64,
                                    description="Scenario name (letters, digits, '_', '-').")]
def _json_int(value: Any) -> Any:
    """JSON Schema counts 3.0 as an integer, so it is one; ``true`` and ``"3"`` are not."""
    if isinstance(value, bool):
        raise ValueError("must be an integer, not a boolean")
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def json_int(ge: int, le: int) -> Any:
    """An int in ``[ge, le]`` for a strict request: no bool, no string; 3.0 is fine.

    The bounds come before the validator: after it, pydantic would write them into the
    JSON schema as raw ``ge``/``le`` keys instead of ``minimum``/``maximum``.
    """
    return Annotated[int, Field(ge=ge, le=le), BeforeValidator(_json_int)]

def _known_algorithm(name: str) -> str:
    # Read at request time: an algorithm added to the registry is accepted without a
    # change here.
    if name not in REGISTRY:
        raise ValueError(f"unknown algorithm {name!r}; allowed: {', '.join(REGISTRY)}")
    return name


RunStatus = Literal["queued", "running", "completed", "failed", "stopped"]
Algorithm = Annotated[str, AfterValidator(_known_algorithm),
                      WithJsonSchema({"type": "string", "enum": list(REGISTRY),
                                      "description": "An algorithm of the agent's registry "
                                      "(uavris_common.algorithms)."})]

MAX_EPISODES = 100_000
MAX_NUM_ENVS = 4096
MAX_SEED = 2**32 - 1


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class _Response(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _utc(ts: float | None) -> datetime | None:
    return None if ts is None else datetime.fromtimestamp(ts, tz=timezone.utc)


# --- health ----------------------------------------------------------------------------


class NodeInfo(_Response):
    kind: str = Field(description="'sim' or 'agent'.")
    node_id: str
    state: str | None = Field(None, description="Last reported state (idle, running, ...).")
    run_id: str | None = Field(None, description="Run the node last reported on.")


class FleetNode(_Response):
    host: str | None = Field(description="Host label of the node's worker (None: not "
                             "given, e.g. a node started on its own).")
    kind: Literal["sim", "agent"]
    id: str
    run: str | None = Field(None, description="A run the node carries now.")
    runs: list[str] = Field(default_factory=list, description="Every run it carries now.")
    capacity: int | None = Field(None, description="Runs it serves at once (None: it did "
                                 "not answer the ping).")
    last_seen: datetime | None = None


class NodeList(_Response):
    nodes: list[FleetNode]


class Health(_Response):
    status: Literal["ok"]
    zenoh: Literal["connected", "disabled"]
    nodes: list[NodeInfo]
    runs: dict[str, int] = Field(description="Number of runs per status.")
    run_control: bool = Field(description="Whether runs can be handed to nodes.")
    live_clients: int = Field(ge=0, description="Open server-sent-event streams.")


# --- scenarios -------------------------------------------------------------------------


def _one_of_config_or_base(schema: dict[str, Any]) -> None:
    for name in ("config", "base", "overrides"):
        schema["properties"][name].pop("default", None)  # absent, never null
    schema["oneOf"] = [
        {"required": ["config"], "not": {"anyOf": [{"required": ["base"]},
                                                   {"required": ["overrides"]}]}},
        {"required": ["base"], "not": {"required": ["config"]}},
    ]


class ScenarioSpec(_Request):
    """Either a full ``config``, or a ``base`` scenario with optional ``overrides``."""

    # Not nullable (default None means "absent"): the schema's oneOf then says exactly
    # what the validator accepts.
    model_config = ConfigDict(extra="forbid", strict=True,
                              json_schema_extra=_one_of_config_or_base)

    config: dict[str, JsonValue] = Field(
        None, description="A scenario config (the schema of ScenarioDetail.config); missing "
        "fields take their defaults.")
    base: ScenarioName = Field(None, description="Built-in or stored scenario to start "
                               "from, e.g. 'paper-default'.")
    overrides: dict[str, JsonValue] = Field(
        None, description="Changes to ``base``: dotted keys ('ris.mode': 'none') or nested "
        "objects ({'ris': {'mode': 'none'}}).")

    @model_validator(mode="after")
    def _one_source(self) -> ScenarioSpec:
        if (self.config is None) == (self.base is None):
            raise ValueError("give exactly one of 'config' or 'base'")
        if self.overrides is not None and self.base is None:
            raise ValueError("'overrides' needs 'base' (put the values into 'config' instead)")
        return self


class ScenarioCreate(ScenarioSpec):
    name: ScenarioName


class ScenarioSummary(_Response):
    name: str
    description: str
    builtin: bool
    hash: str = Field(description="Physics hash: equal hash, equal episodes for a seed.")


class ScenarioDetail(ScenarioSummary):
    config: ScenarioConfig
    created_at: datetime | None = None
    updated_at: datetime | None = None


# --- runs ------------------------------------------------------------------------------


class RunCreate(_Request):
    scenario: ScenarioName = Field(description="Built-in or stored scenario name.")
    algorithm: Algorithm = "ddqn"
    episodes: json_int(1, MAX_EPISODES)
    seed: json_int(0, MAX_SEED) = 0
    num_envs: json_int(1, MAX_NUM_ENVS) = Field(16, description="Batch of worlds B.")
    options: dict[str, JsonValue] = Field(
        default_factory=dict, description="Agent options: fields of the algorithm's config "
        "model (uavris_common.agent_configs: DQNConfig for ddqn/dqn, QLearningConfig for "
        "qlearning; "
        "'lr' = 'lr0'), with their bounds; the baselines take none. Checked before the run "
        "is queued (422 naming the option).")
    telemetry_every: json_int(0, 1_000_000) | None = Field(
        None, description="Steps between Telemetry samples (0 = none; "
        "node default 1).")
    log_envs: json_int(1, MAX_NUM_ENVS) | None = Field(
        None, description="Rows of the batch logged to MCAP (default 4).")
    log_episodes: bool | None = Field(None, description="Write MCAP episode files "
                                      "(default true).")
    checkpoint_every: json_int(1, MAX_EPISODES) | None = Field(
        None, description="Episodes between checkpoints (default 10).")
    log_every: json_int(1, MAX_EPISODES) | None = Field(
        None, description="Write every k-th episode file, plus the first and the last "
        "(default: the sim node's UAVRIS_EPISODE_LOG_EVERY, 1).")
    keep_last: json_int(0, MAX_EPISODES) | None = Field(
        None, description="Keep the newest N episode files, 0 = all (default: "
        "UAVRIS_EPISODE_KEEP_LAST, 1000).")
    keep_every: json_int(0, MAX_EPISODES) | None = Field(
        None, description="Also keep every M-th episode whatever its age, 0 = none "
        "(default: UAVRIS_EPISODE_KEEP_EVERY, 100).")
    shadow_twin: str | None = Field(
        None, pattern=f"^{ID_PATTERN}$", description="A shadow run: the simulator follows "
        "this twin's ingest feed (uavris/ingest/{twin}/...) in real time instead of its "
        "mobility models, and the agent's moves become advice on uavris/advice/{twin}; "
        "needs num_envs 1 (docs/telemetry.md).")

    KNOBS: ClassVar[tuple[str, ...]] = ("telemetry_every", "log_envs", "log_episodes",
                                        "checkpoint_every", *RETENTION_KNOBS, "shadow_twin")

    @model_validator(mode="after")
    def _shadow_one_env(self) -> RunCreate:
        if self.shadow_twin is not None and self.num_envs != 1:
            raise ValueError(f"shadow_twin: a shadow run mirrors one vehicle, so num_envs "
                             f"must be 1, got {self.num_envs}")
        return self

    def knobs(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.KNOBS if getattr(self, k) is not None}


class SweepCreate(_Request):
    """A grid of runs: every cell of ``grid`` (dotted scenario keys, as ``--set``) x
    ``algorithms`` x ``seeds``, each a run of ``episodes`` on ``scenario``."""

    scenario: ScenarioName = Field(description="Built-in or stored base scenario.")
    algorithms: list[Algorithm] = Field(min_length=1, max_length=len(REGISTRY),
                                        json_schema_extra={"uniqueItems": True})
    seeds: list[json_int(0, MAX_SEED)] = Field(min_length=1, max_length=1000,
                                               json_schema_extra={"uniqueItems": True})
    episodes: json_int(1, MAX_EPISODES)
    grid: dict[str, Annotated[list[JsonValue], Field(min_length=1, max_length=1000)]] = Field(
        default_factory=dict, description="Dotted scenario key -> values, e.g. "
        "{'access.multiple_access': ['noma', 'oma']}; the cells are every combination.")
    options: dict[str, dict[str, JsonValue]] = Field(
        default_factory=dict, description="Agent options per algorithm, e.g. {'ddqn': "
        "{'lr': 0.01}} (checked as for POST /runs).")
    num_envs: json_int(1, MAX_NUM_ENVS) = 16
    telemetry_every: json_int(0, 1_000_000) | None = None
    log_envs: json_int(1, MAX_NUM_ENVS) | None = None
    log_episodes: bool | None = None
    checkpoint_every: json_int(1, MAX_EPISODES) | None = None
    log_every: json_int(1, MAX_EPISODES) | None = None
    keep_last: json_int(0, MAX_EPISODES) | None = None
    keep_every: json_int(0, MAX_EPISODES) | None = None

    KNOBS: ClassVar[tuple[str, ...]] = ("telemetry_every", "log_envs", "log_episodes",
                                        "checkpoint_every", *RETENTION_KNOBS)

    def knobs(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.KNOBS if getattr(self, k) is not None}

    @model_validator(mode="after")
    def _distinct(self) -> SweepCreate:
        for name in ("algorithms", "seeds"):
            values = getattr(self, name)
            if len(set(values)) != len(values):
                raise ValueError(f"{name} has repeated entries: {values}")
        return self


class Progress(_Response):
    episode: int = Field(ge=0, description="Episodes finished so far.")
    episodes: int = Field(ge=1)
    fraction: float = Field(ge=0, le=1)


class Run(_Response):
    id: str
    scenario: str
    algorithm: str
    episodes: int
    seed: int
    num_envs: int
    options: dict[str, JsonValue]
    knobs: dict[str, JsonValue] = Field(description="Node-side settings given at creation.")
    status: RunStatus
    progress: Progress
    metrics: dict[str, float] = Field(description="Latest metrics reported by the nodes.")
    reason: str | None = Field(None, description="Why the run failed or was stopped.")
    sim_node: str | None = None
    agent_node: str | None = None
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    updated_at: datetime

    @classmethod
    def from_record(cls, r: RunRecord) -> Run:
        done = min(r.episode, r.episodes)
        return cls(id=r.id, scenario=r.scenario_name, algorithm=r.algorithm,
                   episodes=r.episodes, seed=r.seed, num_envs=r.num_envs, options=r.options,
                   knobs=r.knobs,
                   status=r.status, progress=Progress(episode=done, episodes=r.episodes,
                                                      fraction=done / r.episodes),
                   metrics=r.metrics, reason=r.reason, sim_node=r.sim_node,
                   agent_node=r.agent_node, created_at=_utc(r.created_at),
                   started_at=_utc(r.started_at), finished_at=_utc(r.finished_at),
                   updated_at=_utc(r.updated_at))


class RunDetail(Run):
    scenario_config: ScenarioConfig


class RunList(_Response):
    runs: list[Run]
    limit: int
    offset: int


class MetricRow(_Response):
    episode: int = Field(ge=0)
    metrics: dict[str, float]
    recorded_at: datetime


class MetricTable(_Response):
    run_id: str
    rows: list[MetricRow]


# --- episodes --------------------------------------------------------------------------


class EpisodeInfo(_Response):
    index: int = Field(ge=0)
    steps: int = Field(ge=0, description="Env steps logged (messages on /telemetry, else "
                       "/action).")
    bytes: int = Field(ge=0)
    energy_j: float | None = None
    reward: float | None = None
    partial: bool = Field(False, description="Recovered from the torn file of a killed "
                          "simulator (uavris recover): the episode stops short.")


class EpisodeRetentionOut(_Response):
    """The run's episode-log policy as its simulator recorded it (retention.json)."""

    log_every: int = Field(description="Every k-th episode is written (and the first "
                                       "and the last).")
    keep_last: int = Field(description="The newest N files are kept (0: all).")
    keep_every: int = Field(description="Every M-th episode is kept whatever its age.")
    min_free_mb: float = Field(description="The disk guard's threshold.")
    low_disk: list[list[int]] = Field(description="Episode ranges (inclusive) the disk "
                                                  "guard did not write.")


class EpisodeList(_Response):
    run_id: str
    total: int = Field(ge=0, description="Finished episode files of the run.")
    offset: int = Field(ge=0)
    limit: int = Field(ge=1)
    episodes: list[EpisodeInfo]
    episodes_done: int = Field(0, ge=0, description="Episodes the run has finished.")
    retention: EpisodeRetentionOut | None = Field(
        None, description="Which episodes are written and kept (None: the run recorded "
        "no policy, e.g. it logs no episodes).")
    absent: dict[str, int] = Field(
        default_factory=dict, description="Finished episodes without a file, by reason: "
        "not_logged (log_every), low_disk (the disk guard), pruned (keep_last / "
        "keep_every), missing (removed otherwise), no_record (no policy recorded). "
        "GET /runs/{id}/episodes/{n} names the reason of one.")


class EpisodeSummaryOut(_Response):
    run_id: str
    index: int
    bytes: int
    steps: int
    message_count: int
    message_counts: dict[str, int] = Field(description="Messages per channel.")
    schemas: dict[str, str] = Field(description="Schema name per channel.")
    start_time_ns: int
    end_time_ns: int
    metadata: dict[str, dict[str, str]]
    energy_j: float | None = None
    reward: float | None = None
    partial: bool = Field(False, description="Recovered from a torn file (metadata "
                          "'recovered'): the episode stops short.")


