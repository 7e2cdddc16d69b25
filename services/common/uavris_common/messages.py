"""Wire messages between simulator, agent and gateway (pydantic v2 models).

Two encodings:

* **binary** for the lockstep hot path (:class:`State`, :class:`Action`), framing v2:
  ``MAGIC "UVR2" | u32 fields_len | u32 layout_len | fields | layout | zeros | arrays``
  (lengths little-endian). ``fields`` is a UTF-8 JSON object of the scalar fields;
  ``layout`` a UTF-8 JSON list of ``[name, dtype, shape]``, one per array in payload
  order; zero bytes then align the first array to 8 bytes. Arrays are raw
  little-endian C-order bytes, each padded with zeros to 8 bytes. The layout is the
  same for every message of a run, so a decoder checks it once and keeps the result
  keyed on its bytes; only the small fields object is parsed per message. Nothing is
  trusted: magic, lengths, dtypes, shapes and total size are checked before numpy
  touches the bytes; the header fields and array rules of the models are then checked
  by hand (no pydantic pass: this is the hot path of every lockstep step) and the
  model is built without a second validation.
* **JSON** (``model_dump_json``) for everything else, and for logging States and
  Actions to MCAP.

A State may also carry ``info_arrays``: named per-env arrays (batch first; dtype
float64, float32, int64 or bool), sent in binary as header entries named
``info_arrays.<name>`` after the fixed arrays, so a B=1024 batch of rates and
energies costs no JSON.

Every decoder raises :class:`MessageError` and nothing else, whatever bytes it gets.

Models are strict (no ``"1"`` -> 1, no ``True`` -> 1), forbid unknown fields and
refuse NaN/inf; each carries ``schema_version`` (bump :data:`SCHEMA_VERSION` and the
snapshots in tests/common/schemas when the wire format changes) and a ``kind`` tag.
"""

from __future__ import annotations

import json
import re
import struct
from typing import Annotated, Any, ClassVar, Literal, TypeVar, Union

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    JsonValue,
    PlainSerializer,
    PlainValidator,
    TypeAdapter,
    ValidationError,
    WithJsonSchema,
    model_validator,
)

from pydantic_core import PydanticUndefined

from .topics import ID_PATTERN, validate_id

SCHEMA_VERSION = 1
#: framing v2: the fields and the array layout are separate segments (v1 was b"UVRB")
BINARY_MAGIC = b"UVR2"
_V1_MAGIC = b"UVRB"
_LENS = struct.Struct("<II")  # fields length, layout length
_PREFIX = len(BINARY_MAGIC) + _LENS.size
MAX_HEADER_BYTES = 1 << 20  # a segment is a few hundred bytes; refuse absurd lengths early
_ALIGN = 8
#: dtypes an ``info_arrays`` entry may have (JSON input: bool, int -> int64, float -> float64).
INFO_ARRAY_DTYPES = (np.dtype("<f8"), np.dtype("<f4"), np.dtype("<i8"), np.dtype("|b1"))
INFO_ARRAY_NAME = r"[a-z][a-z0-9_]{0,63}"
MAX_INFO_ARRAYS = 64
_INFO_NAME_RE = re.compile(INFO_ARRAY_NAME)


class MessageError(ValueError):
    """A payload could not be decoded or a message is inconsistent with its EnvSpec."""


# --- field types -----------------------------------------------------------------------

RunId = Annotated[str, Field(pattern=f"^{ID_PATTERN}$"),
                  AfterValidator(lambda v: validate_id(v, "run_id"))]
NodeId = Annotated[str, Field(pattern=f"^{ID_PATTERN}$"),
                   AfterValidator(lambda v: validate_id(v, "node_id"))]
NonNegInt = Annotated[int, Field(ge=0)]
PosInt = Annotated[int, Field(ge=1)]
NonNegFloat = Annotated[float, Field(ge=0.0)]


def _nested_schema(item: dict[str, Any], ndim: int, description: str) -> dict[str, Any]:
    schema: dict[str, Any] = dict(item)
    for _ in range(ndim):
        schema = {"type": "array", "items": schema}
    schema["description"] = description
    return schema


def _array_validator(dtype: np.dtype, ndim: int, finite: bool):
    def validate(value: Any) -> np.ndarray:
        if isinstance(value, (str, bytes, dict)):
            raise ValueError(f"expected a {ndim}-D array, got {type(value).__name__}")
        arr = value if isinstance(value, np.ndarray) else np.asarray(value)
        if arr.ndim != ndim:
            raise ValueError(f"expected a {ndim}-D array, got shape {arr.shape}")
        if arr.dtype != dtype:
            # Empty lists come out as float64; otherwise only same-kind casts
            # (float64->float32, int32->int64): never float->int or int->bool.
            if arr.size and not np.can_cast(arr.dtype, dtype, casting="same_kind"):
                raise ValueError(f"expected dtype {dtype.name}, got {arr.dtype.name}")
            arr = arr.astype(dtype)
        if finite and arr.size and not np.isfinite(arr).all():
            raise ValueError("array contains NaN or inf")
        return arr

    return validate


def _array_type(dtype: str, ndim: int, description: str) -> Any:
    """Annotated ndarray field: numpy in Python, nested lists in JSON."""
    dt = np.dtype(dtype)
    item = {"f": {"type": "number"}, "i": {"type": "integer"}, "b": {"type": "boolean"}}[dt.kind]
    return Annotated[
        np.ndarray,
        PlainValidator(_array_validator(dt, ndim, finite=dt.kind == "f")),
        PlainSerializer(lambda a: a.tolist(), when_used="json"),
        WithJsonSchema(_nested_schema(item, ndim, description)),
    ]


def _validate_info_arrays(value: Any) -> dict[str, np.ndarray]:
    """name -> ndarray (1-4 dims, dtype in INFO_ARRAY_DTYPES, finite floats)."""
    if not isinstance(value, dict):
        raise ValueError(f"expected a dict of arrays, got {type(value).__name__}")
    if len(value) > MAX_INFO_ARRAYS:
        raise ValueError(f"at most {MAX_INFO_ARRAYS} info arrays, got {len(value)}")
    out: dict[str, np.ndarray] = {}
    for name, item in value.items():
        if not isinstance(name, str) or _INFO_NAME_RE.fullmatch(name) is None:
            raise ValueError(f"info array names must match ^{INFO_ARRAY_NAME}$, got {name!r}")
        if isinstance(item, (str, bytes, dict)) or item is None:
            raise ValueError(f"info_arrays[{name!r}] must be an array, got {type(item).__name__}")
        arr = item if isinstance(item, np.ndarray) else np.asarray(item)
        if arr.dtype not in INFO_ARRAY_DTYPES:
            if arr.dtype.kind == "i":
                arr = arr.astype("<i8")
            elif arr.dtype.kind == "f":
                arr = arr.astype("<f8")
            elif arr.dtype.kind == "b":
                arr = arr.astype("|b1")
            else:
                raise ValueError(f"info_arrays[{name!r}] dtype {arr.dtype} is not one of "
                                 f"float64, float32, int64, bool")
        if not 1 <= arr.ndim <= 4:
            raise ValueError(f"info_arrays[{name!r}] must have 1-4 dims, got shape {arr.shape}")
        if arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
            raise ValueError(f"info_arrays[{name!r}] contains NaN or inf")
        out[name] = arr
    return out


InfoArrays = Annotated[
    dict[str, np.ndarray],
    PlainValidator(_validate_info_arrays),
    PlainSerializer(lambda d: {k: v.tolist() for k, v in d.items()}, when_used="json"),
    WithJsonSchema({
        "type": "object",
        "propertyNames": {"pattern": f"^{INFO_ARRAY_NAME}$"},
        "additionalProperties": {"type": "array"},
        "description": "per-env info arrays, batch first (name -> nested lists)",
    }),
]


def _same(a: Any, b: Any) -> bool:
    """Equality that understands ndarrays (also inside dicts)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
                and a.dtype == b.dtype and np.array_equal(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def _to_plain(value: Any) -> Any:
    """numpy arrays/scalars and tuples -> lists/Python scalars (the models are strict)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    return value


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    schema_version: Literal[1] = SCHEMA_VERSION
    _array_fields: ClassVar[dict[str, np.dtype]] = {}
    #: name of a dict-of-arrays field sent as binary arrays too (State.info_arrays)
    _array_dict_field: ClassVar[str | None] = None

    @model_validator(mode="before")
    @classmethod
    def _plain_inputs(cls, data: Any) -> Any:
        if isinstance(data, dict):
            keep = set(cls._array_fields) | {cls._array_dict_field}
            return {k: (v if k in keep else _to_plain(v)) for k, v in data.items()}
        return data

    def __eq__(self, other: object) -> bool:
        # BaseModel.__eq__ would compare ndarrays with ==, which raises.
        if type(other) is not type(self):
            return NotImplemented
        for name in type(self).model_fields:
            a, b = getattr(self, name), getattr(other, name)
            if isinstance(a, np.ndarray):
                if not (isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b)):
                    return False
            elif not _same(a, b):
                return False
        return True

    __hash__ = None  # mutable, holds arrays


# --- models ----------------------------------------------------------------------------


class EnvSpec(_Message):
    """What a simulator offers: batch size, observation box and MultiDiscrete actions."""

    kind: Literal["env_spec"] = "env_spec"
    run_id: RunId
    scenario_name: str = Field(min_length=1)
    scenario_hash: str = Field(min_length=1)
    num_envs: PosInt = Field(description="batch size B")
    observation_dim: PosInt
    observation_low: float = Field(description="lower bound of every observation entry")
    observation_high: float = Field(description="upper bound of every observation entry")
    action_nvec: list[PosInt] = Field(min_length=1, description="choices per action branch")
    action_branch_names: list[str] = Field(min_length=1)
    noop_action: list[NonNegInt] = Field(min_length=1)
    episode_length: PosInt = Field(description="steps per episode (truncation)")
    reward_variant: str = Field(min_length=1)
    seed: NonNegInt

    @model_validator(mode="after")
    def _consistent(self) -> EnvSpec:
        if not self.observation_low < self.observation_high:
            raise ValueError(f"observation_low ({self.observation_low}) must be < "
                             f"observation_high ({self.observation_high})")
        n = len(self.action_nvec)
        if len(self.action_branch_names) != n or len(self.noop_action) != n:
            raise ValueError(f"action_branch_names and noop_action need {n} entries "
                             f"(len(action_nvec)), got {len(self.action_branch_names)} and "
                             f"{len(self.noop_action)}")
        if len(set(self.action_branch_names)) != n or not all(self.action_branch_names):
            raise ValueError("action_branch_names must be distinct non-empty strings")
        for a, k, name in zip(self.noop_action, self.action_nvec, self.action_branch_names):
            if not 0 <= a < k:
                raise ValueError(f"noop_action[{name!r}]={a} must be in [0, {k - 1}]")
        return self


class State(_Message):
    """One lockstep step of all B envs, simulator -> agent.

    ``observations`` (B, obs_dim) float32; ``rewards`` (B,) float64; ``terminated`` and
    ``truncated`` (B,) bool. ``step`` counts env steps within ``episode`` (0 = reset).
    ``info_arrays``: per-env physics arrays, batch first (e.g. ``energy_j`` (B,) J,
    ``rates_bps`` (B, K) bit/s), binary on the wire.
    """

    kind: Literal["state"] = "state"
    run_id: RunId
    episode: NonNegInt
    step: NonNegInt
    observations: _array_type("<f4", 2, "(B, obs_dim) float32 observations")
    rewards: _array_type("<f8", 1, "(B,) float64 rewards")
    terminated: _array_type("|b1", 1, "(B,) bool, episode ended by the MDP")
    truncated: _array_type("|b1", 1, "(B,) bool, episode cut by the time limit")
    info: dict[str, JsonValue] | None = None
    info_arrays: InfoArrays = Field(default_factory=dict)

    _array_fields: ClassVar[dict[str, np.dtype]] = {
        "observations": np.dtype("<f4"), "rewards": np.dtype("<f8"),
        "terminated": np.dtype("|b1"), "truncated": np.dtype("|b1")}
    _array_dict_field: ClassVar[str | None] = "info_arrays"

    @model_validator(mode="after")
    def _shapes(self) -> State:
        b, d = self.observations.shape
        if b < 1 or d < 1:
            raise ValueError(f"observations must be (B>=1, obs_dim>=1), got {(b, d)}")
        for name in ("rewards", "terminated", "truncated"):
            if getattr(self, name).shape != (b,):
                raise ValueError(f"{name} must have shape ({b},), got {getattr(self, name).shape}")
        for name, arr in self.info_arrays.items():
            if arr.shape[0] != b:
                raise ValueError(f"info_arrays[{name!r}] must have {b} rows (batch first), "
                                 f"got shape {arr.shape}")
        return self

    @property
    def num_envs(self) -> int:
        return int(self.observations.shape[0])

    def check_against(self, spec: EnvSpec) -> None:
        """Raise MessageError unless run id and shapes match ``spec``."""
        if self.run_id != spec.run_id:
            raise MessageError(f"State.run_id {self.run_id!r} != spec run_id {spec.run_id!r}")
        want = (spec.num_envs, spec.observation_dim)
        if self.observations.shape != want:
            raise MessageError(f"State.observations shape {self.observations.shape} != {want}")


class Action(_Message):
    """Actions for all B envs, agent -> simulator; ``step`` echoes the State answered.

    ``actions`` (B, n_branches) int64, entry [b, j] in [0, action_nvec[j]).
    """

    kind: Literal["action"] = "action"
    run_id: RunId
    episode: NonNegInt
    step: NonNegInt
    actions: _array_type("<i8", 2, "(B, n_branches) int64 branch choices")

    _array_fields: ClassVar[dict[str, np.dtype]] = {"actions": np.dtype("<i8")}

    @model_validator(mode="after")
    def _shapes(self) -> Action:
        b, n = self.actions.shape
        if b < 1 or n < 1:
            raise ValueError(f"actions must be (B>=1, n_branches>=1), got {(b, n)}")
        return self

    @property
    def num_envs(self) -> int:
        return int(self.actions.shape[0])

    def check_against(self, spec: EnvSpec) -> None:
        """Raise MessageError unless run id, shape and every choice fit ``spec``."""
        if self.run_id != spec.run_id:
            raise MessageError(f"Action.run_id {self.run_id!r} != spec run_id {spec.run_id!r}")
        want = (spec.num_envs, len(spec.action_nvec))
        if self.actions.shape != want:
            raise MessageError(f"Action.actions shape {self.actions.shape} != {want}")
        nvec = np.asarray(spec.action_nvec, dtype=np.int64)
        bad = (self.actions < 0) | (self.actions >= nvec)
        if bad.any():
            b, j = (int(i) for i in np.argwhere(bad)[0])
            raise MessageError(f"Action.actions[{b}, {j}]={int(self.actions[b, j])} outside "
                               f"[0, {int(nvec[j]) - 1}] (branch {spec.action_branch_names[j]!r})")


class Telemetry(_Message):
    """Physics summary of every env after a step (JSON lists; for dashboards and logs).

    Shapes: uav_position_m (B, 3); user_positions_m (B, K, 2); rates_bps and satisfied
    (B, K); propulsion_power_w, energy_j, tx_power_w, reward (B,); each ``los`` value
    has B rows (e.g. "uav_user" (B, K), "uav_ris" (B,)).
    """

    kind: Literal["telemetry"] = "telemetry"
    run_id: RunId
    episode: NonNegInt
    step: NonNegInt
    uav_position_m: list[list[float]]
    user_positions_m: list[list[list[float]]]
    rates_bps: list[list[NonNegFloat]]
    rate_min_bps: NonNegFloat
    satisfied: list[list[bool]]
    propulsion_power_w: list[NonNegFloat]
    energy_j: list[NonNegFloat]
    tx_power_w: list[NonNegFloat]
    reward: list[float]
    los: dict[str, list[bool] | list[list[bool]]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _shapes(self) -> Telemetry:
        b = len(self.uav_position_m)
        if b < 1:
            raise ValueError("uav_position_m must have at least one env row")
        if any(len(p) != 3 for p in self.uav_position_m):
            raise ValueError("uav_position_m rows must be [x, y, z]")
        if len(self.user_positions_m) != b:
            raise ValueError(f"user_positions_m must have {b} rows")
        k = len(self.user_positions_m[0])
        if any(len(row) != k or any(len(p) != 2 for p in row) for row in self.user_positions_m):
            raise ValueError(f"user_positions_m must be ({b}, K, 2)")
        for name in ("rates_bps", "satisfied"):
            rows = getattr(self, name)
            if len(rows) != b or any(len(r) != k for r in rows):
                raise ValueError(f"{name} must be ({b}, {k})")
        for name in ("propulsion_power_w", "energy_j", "tx_power_w", "reward"):
            if len(getattr(self, name)) != b:
                raise ValueError(f"{name} must have {b} entries")
        for link, rows in self.los.items():
            if len(rows) != b:
                raise ValueError(f"los[{link!r}] must have {b} rows")
        return self


class Status(_Message):
    """Progress of one node in one run (published on change and periodically)."""

    kind: Literal["status"] = "status"
    run_id: RunId
    node_id: NodeId
    node_kind: Literal["sim", "agent"]
    state: Literal["idle", "queued", "running", "completed", "failed", "stopped"]
    episode: NonNegInt = 0
    episodes_total: NonNegInt = 0
    step: NonNegInt = 0
    metrics: dict[str, float] = Field(default_factory=dict)
    counters: dict[str, NonNegInt] = Field(
        default_factory=dict, description="e.g. malformed_actions, stale_actions, rerequests")
    reason: str | None = None
    wall_time_s: NonNegFloat = 0.0
    assignment_id: str | None = Field(
        None, pattern=f"^{ID_PATTERN}$",
        description="the start_run this status belongs to (a resumed run gets a new one)")


class Control(_Message):
    """Command from the gateway to one node. ``run_id`` is required except for ``ping``.

    ``payload`` of start_run: scenario (config dict), algorithm, episodes, seed, agent options.
    ``describe_run`` asks a node what it knows of one of its runs (docs/protocol.md).
    """

    kind: Literal["control"] = "control"
    command: Literal["start_run", "stop_run", "ping", "describe_run"]
    run_id: RunId | None = None
    payload: dict[str, JsonValue] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _run_id_needed(self) -> Control:
        if self.command != "ping" and self.run_id is None:
            raise ValueError(f"run_id is required for command {self.command!r}")
        return self


RunState = Literal["idle", "queued", "running", "completed", "failed", "stopped"]


class ControlReply(_Message):
    """A node's answer to a Control query (every command, accepted or not).

    ``runs``: the node's runs and their state (finished ones too, most recent last);
    a node is idle for one more run while fewer than ``max_runs`` are queued or running.
    ``payload`` of an accepted start_run: e.g. ``start_episode`` of a resumed run; of
    describe_run: ``request``, ``assignment_id``, ``peer``, ``state``, ``episode``.
    """

    kind: Literal["control_reply"] = "control_reply"
    node_id: NodeId
    node_kind: Literal["sim", "agent"]
    command: Literal["start_run", "stop_run", "ping", "describe_run"]
    ok: bool
    run_id: RunId | None = None
    reason: str | None = None
    max_runs: PosInt = 1
    runs: dict[str, RunState] = Field(default_factory=dict)
    payload: dict[str, JsonValue] = Field(default_factory=dict)

    @property
    def active_runs(self) -> list[str]:
        return [r for r, st in self.runs.items() if st in ("queued", "running")]

    @property
    def free_slots(self) -> int:
        return max(self.max_runs - len(self.active_runs), 0)


#: header scalar fields of the binary messages (everything but the arrays)
_HEADER_FIELDS: dict[type, frozenset[str]] = {
    State: frozenset({"schema_version", "kind", "run_id", "episode", "step", "info"}),
    Action: frozenset({"schema_version", "kind", "run_id", "episode", "step"}),
}
_RUN_ID_RE = re.compile(ID_PATTERN)
_FACTORY = object()
#: per binary model, every field in declaration order with its default (_FACTORY: call
#: the field's default_factory); _construct fills the model's __dict__ in this order
_CONSTRUCT_DEFAULTS: dict[type, tuple[tuple[str, Any], ...]] = {
    model: tuple((name, _FACTORY if f.default_factory is not None else f.default)
                 for name, f in model.model_fields.items())
    for model in (State, Action)}
_KINDS: dict[type, str] = {model: dict(defaults)["kind"]
                           for model, defaults in _CONSTRUCT_DEFAULTS.items()}
_INFO_DTYPES_BY_STR = {d.str: d for d in INFO_ARRAY_DTYPES}

MODELS: dict[str, type[_Message]] = {
    "EnvSpec": EnvSpec, "State": State, "Action": Action,
    "Telemetry": Telemetry, "Status": Status, "Control": Control,
    "ControlReply": ControlReply,
}

AnyMessage = Annotated[Union[EnvSpec, State, Action, Telemetry, Status, Control, ControlReply],
                       Field(discriminator="kind")]
_ANY_ADAPTER: TypeAdapter[Any] = TypeAdapter(AnyMessage)

M = TypeVar("M", bound=_Message)


def json_schemas() -> dict[str, dict[str, Any]]:
    """JSON schema (validation mode) of each message model, keyed by model name."""
    return {name: model.model_json_schema() for name, model in MODELS.items()}


# --- JSON codec ------------------------------------------------------------------------


def _errors(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False)[:5]:
        loc = ".".join(str(p) for p in err.get("loc", ())) or "<root>"
        parts.append(f"{loc}: {err.get('msg')}")
    more = exc.error_count() - len(parts)
    return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")


def encode_json(msg: _Message) -> bytes:
    """UTF-8 JSON of any message (``model_dump_json``)."""
    if not isinstance(msg, _Message):
        raise TypeError(f"expected a message model, got {type(msg).__name__}")
    return msg.model_dump_json().encode()


def decode_json(payload: bytes | bytearray | memoryview | str, model: type[M] | None = None) -> M:
    """Parse JSON into ``model`` (or any message, chosen by its ``kind``); MessageError if bad."""
    what = model.__name__ if model is not None else "message"
    try:
        data = bytes(payload) if isinstance(payload, (bytearray, memoryview)) else payload
        if not isinstance(data, (bytes, str)):
            raise MessageError(f"{what} payload must be bytes, got {type(payload).__name__}")
        if model is None:
            return _ANY_ADAPTER.validate_json(data)
        if model not in MODELS.values():
            raise MessageError(f"{model!r} is not a message model")
        return model.model_validate_json(data)
    except MessageError:
        raise
    except ValidationError as exc:
        raise MessageError(f"invalid {what} JSON: {_errors(exc)}") from None
    except Exception as exc:  # noqa: BLE001 - the contract is: only MessageError escapes
        raise MessageError(f"invalid {what} JSON: {type(exc).__name__}: {exc}") from None


# --- binary codec ----------------------------------------------------------------------


def _pad(n: int) -> int:
    return -n % _ALIGN


def _header_fields(msg: _Message) -> dict[str, Any]:
    """The scalar fields of a State/Action header, without a pydantic dump.

    Same content and order as ``model_dump(mode="json")`` minus the arrays (the models
    hold only JSON-native scalars there: ints, a str and, for State, a JSON dict).
    """
    fields: dict[str, Any] = {"schema_version": msg.schema_version, "kind": msg.kind,
                              "run_id": msg.run_id, "episode": int(msg.episode),
                              "step": int(msg.step)}
    if isinstance(msg, State):
        fields["info"] = msg.info
    return fields


#: encoder side: (model, names/dtypes/shapes) -> the layout segment's bytes
_LAYOUT_BYTES: dict[tuple, bytes] = {}


def _layout_bytes(model: type[_Message], key: tuple, specs: Any) -> bytes:
    data = _LAYOUT_BYTES.get((model, key))
    if data is None:
        data = json.dumps(specs(), separators=(",", ":")).encode()
        if len(_LAYOUT_BYTES) >= _MAX_LAYOUTS:
            _LAYOUT_BYTES.clear()
        _LAYOUT_BYTES[(model, key)] = data
    return data


def _encode_binary(msg: _Message) -> bytes:
    model = type(msg)
    arrays = model._array_fields
    dict_field = model._array_dict_field
    parts: list[np.ndarray] = []
    key: list[Any] = []
    for name, dtype in arrays.items():
        arr = np.ascontiguousarray(getattr(msg, name), dtype=dtype)
        parts.append(arr)
        key.append(arr.shape)
    if dict_field:
        for name, value in getattr(msg, dict_field).items():
            arr = np.ascontiguousarray(value)
            parts.append(arr)
            key.append((name, arr.dtype.str, arr.shape))

    def specs() -> list:  # only on a cache miss
        names = [*arrays, *(f"{dict_field}.{k[0]}" for k in key[len(arrays):])]
        return [[n, a.dtype.str, list(a.shape)] for n, a in zip(names, parts)]
    layout = _layout_bytes(model, tuple(key), specs)
    fields = json.dumps(_header_fields(msg), separators=(",", ":"), allow_nan=False).encode()
    head = _PREFIX + len(fields) + len(layout)
    out = [BINARY_MAGIC, _LENS.pack(len(fields), len(layout)), fields, layout,
           b"\0" * _pad(head)]
    for arr in parts:
        out.append(memoryview(arr).cast("B") if arr.size else b"")  # cast refuses 0-size
        pad = _pad(arr.nbytes)
        if pad:
            out.append(b"\0" * pad)
    return b"".join(out)


def _no_constants(token: str) -> Any:
    raise MessageError(f"header holds {token}: only finite numbers are allowed")


_SEGMENT_JSON = json.JSONDecoder(parse_constant=_no_constants)  # built once: ~4 µs a call


def _uint(fields: dict[str, Any], name: str, what: str) -> int:
    value = fields.get(name)
    if type(value) is not int or value < 0:  # bool, float and "1" are refused (strict)
        raise MessageError(f"invalid {what}: {name} must be an integer >= 0, got {value!r:.40}")
    return value


def _check_header_fields(model: type[_Message], fields: dict[str, Any]) -> dict[str, Any]:
    """Struct-level validation of a State/Action header's scalar fields (no pydantic).

    The same rules as the models (strict types, no unknown fields, run id pattern,
    schema version, kind tag), checked by hand: this is the hot path of every step.
    """
    what = model.__name__
    allowed = _HEADER_FIELDS[model]
    if not fields.keys() <= allowed:
        raise MessageError(f"invalid {what}: extra fields not permitted: "
                           f"{sorted(set(fields) - allowed)}")
    version = fields.get("schema_version", SCHEMA_VERSION)
    if type(version) is not int or version != SCHEMA_VERSION:
        raise MessageError(f"invalid {what}: schema_version must be {SCHEMA_VERSION}, "
                           f"got {version!r:.40}")
    kind = _KINDS[model]
    if fields.get("kind", kind) != kind:
        raise MessageError(f"invalid {what}: kind must be {kind!r}, "
                           f"got {fields.get('kind')!r:.40}")
    run_id = fields.get("run_id")
    if type(run_id) is not str or _RUN_ID_RE.fullmatch(run_id) is None:
        raise MessageError(f"invalid {what}: run_id must match ^{ID_PATTERN}$, "
                           f"got {run_id!r:.80}")
    out: dict[str, Any] = {"run_id": run_id, "episode": _uint(fields, "episode", what),
                           "step": _uint(fields, "step", what)}
    if model is State:
        info = fields.get("info")
        if info is not None and (type(info) is not dict
                                 or not all(type(k) is str for k in info)):
            raise MessageError(f"invalid {what}: info must be null or a JSON object")
        out["info"] = info
    return out


def _check_state_arrays(arrays: dict[str, np.ndarray], extra: dict[str, np.ndarray]) -> None:
    """State.model_validate's array rules, by hand: shapes, batch sizes, finite floats."""
    obs = arrays["observations"]
    if obs.ndim != 2 or obs.shape[0] < 1 or obs.shape[1] < 1:
        raise MessageError(f"invalid State: observations must be (B>=1, obs_dim>=1), "
                           f"got shape {obs.shape}")
    b = obs.shape[0]
    for name in ("rewards", "terminated", "truncated"):
        if arrays[name].shape != (b,):
            raise MessageError(f"invalid State: {name} must have shape ({b},), "
                               f"got {arrays[name].shape}")
    for name, arr in (("observations", obs), ("rewards", arrays["rewards"])):
        if not np.isfinite(arr).all():
            raise MessageError(f"invalid State: {name}: array contains NaN or inf")
    for name, arr in extra.items():
        if arr.shape[0] != b:
            raise MessageError(f"invalid State: info_arrays[{name!r}] must have {b} rows "
                               f"(batch first), got shape {arr.shape}")
        if arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
            raise MessageError(f"invalid State: info_arrays[{name!r}] contains NaN or inf")


def _check_action_arrays(arrays: dict[str, np.ndarray], extra: dict[str, np.ndarray]) -> None:
    actions = arrays["actions"]
    if actions.ndim != 2 or actions.shape[0] < 1 or actions.shape[1] < 1:
        raise MessageError(f"invalid Action: actions must be (B>=1, n_branches>=1), "
                           f"got shape {actions.shape}")


class _Layout:
    """Where each array of a State/Action payload lies, checked once per layout.

    A run's messages all share one layout (names, dtypes, shapes); only the header's
    scalars change. So the array list is validated the first time it is seen and the
    result is kept (:func:`_layout_of`); every message still gets its size, boolean and
    finite checks.
    """

    __slots__ = ("entries", "nbytes", "bool_bytes", "_names", "missing_error", "shapes_ok",
                 "_finite", "fixed", "info")

    def __init__(self, model: type[_Message], specs: list):
        name = model.__name__
        expected = model._array_fields
        dict_field = model._array_dict_field
        prefix = f"{dict_field}." if dict_field else None
        entries, seen, info_count, offset = [], set(), 0, 0
        for spec in specs:
            if not isinstance(spec, list) or len(spec) != 3 or not isinstance(spec[0], str):
                raise MessageError(f"{name} payload: bad array entry {spec!r:.80}")
            aname, dtype_str, shape = spec
            if prefix is not None and aname.startswith(prefix):
                key = aname[len(prefix):]
                if _INFO_NAME_RE.fullmatch(key) is None or aname in seen \
                        or info_count >= MAX_INFO_ARRAYS:
                    raise MessageError(f"{name} payload: bad or repeated array entry "
                                       f"{spec!r:.80}")
                dtype = _INFO_DTYPES_BY_STR.get(dtype_str) if isinstance(dtype_str, str) \
                    else None
                if dtype is None:
                    raise MessageError(f"{name} payload: {aname} dtype {dtype_str!r:.40} is "
                                       f"not one of {sorted(_INFO_DTYPES_BY_STR)}")
                info_count += 1
                is_info = True
            else:
                if aname not in expected or aname in seen:
                    raise MessageError(f"{name} payload: bad or repeated array entry "
                                       f"{spec!r:.80}")
                dtype = expected[aname]
                if dtype_str != dtype.str:
                    raise MessageError(f"{name} payload: {aname} dtype {dtype_str!r:.40}, "
                                       f"expected {dtype.str!r}")
                key, is_info = aname, False
            if (not isinstance(shape, list) or not 1 <= len(shape) <= 4
                    or not all(type(d) is int and d >= 0 for d in shape)):
                raise MessageError(f"{name} payload: {aname} shape {shape!r:.80} is not a "
                                   f"list of 1-4 non-negative ints")
            seen.add(aname)
            count = 1
            for d in shape:
                count *= d
            nbytes = count * dtype.itemsize
            entries.append((key, is_info, dtype, tuple(shape), offset, offset + nbytes, aname))
            offset += nbytes + _pad(nbytes)
        # reported after a short payload, as the array-by-array reading would
        self.missing_error = None
        if set(expected) - seen:
            present = sorted(e[0] for e in entries if not e[1])
            self.missing_error = (f"{name} payload: arrays {present}, expected "
                                  f"{sorted(expected)}")
        self.shapes_ok, self._finite = False, ()
        if model is State and self.missing_error is None:
            self._plan_state_checks(entries)
        self.entries = tuple(e[:6] for e in entries)
        self._names = tuple(e[6] for e in entries)
        self.nbytes = offset
        # what the decoder builds: (key, dtype, shape, offset) per array
        self.fixed = tuple((e[0], e[2], e[3], e[4]) for e in entries if not e[1])
        self.info = tuple((e[0], e[2], e[3], e[4]) for e in entries if e[1])
        bools = [np.arange(e[4], e[5]) for e in entries if e[2].kind == "b" and e[5] > e[4]]
        self.bool_bytes = np.concatenate(bools) if bools else np.zeros(0, np.intp)

    def _plan_state_checks(self, entries) -> None:
        """Whether the layout's shapes pass :func:`_check_state_arrays` (tried once on
        zeros, which are finite), and where the floats that must be finite lie, as
        element indices per dtype."""
        zeros = ({}, {})
        for key, is_info, dtype, shape, *_ in entries:
            zeros[is_info][key] = np.zeros(shape, dtype)
        try:
            _check_state_arrays(*zeros)
            self.shapes_ok = True
        except MessageError:
            self.shapes_ok = False
        where: dict[np.dtype, list[np.ndarray]] = {}
        for key, is_info, dtype, _, lo, hi, _ in entries:
            if hi > lo and dtype.kind == "f" and (is_info or key in ("observations", "rewards")):
                size = dtype.itemsize
                where.setdefault(dtype, []).append(np.arange(lo // size, hi // size))
        self._finite = tuple((dtype, np.concatenate(parts)) for dtype, parts in where.items())

    def all_finite(self, raw: np.ndarray) -> bool:
        """Every float that must be finite is (one check per dtype, not per array)."""
        return all(np.isfinite(raw.view(dtype).take(idx)).all() for dtype, idx in self._finite)

    def non_boolean(self, block: np.ndarray) -> str:
        """The name of the first boolean array of ``block`` holding a byte > 1."""
        return next(n for (_, _, dtype, _, lo, hi), n in zip(self.entries, self._names)
                    if dtype.kind == "b" and hi > lo and block[lo:hi].max() > 1)

    def size_error(self, name: str, data: int, size: int) -> str:
        """The message for a payload too short for this layout (the first array that
        does not fit)."""
        for (_, _, _, shape, lo, hi), aname in zip(self.entries, self._names):
            if data + hi + _pad(hi - lo) > size:
                return (f"{name} payload: {aname} {shape} needs {hi - lo} bytes at offset "
                        f"{data + lo}, payload has {size}")
        raise AssertionError("size_error called on a payload that fits")


#: decoder side: (model, the layout segment's bytes) -> its checked _Layout
_LAYOUTS: dict[tuple, _Layout] = {}
_MAX_LAYOUTS = 256


def _construct(model: type[M], values: dict[str, Any]) -> M:
    """``model.model_construct(**values)`` for State/Action in a few µs (pydantic's
    generic one takes ~40): no validation, the model's defaults for what is missing.
    Only for values already checked (the decoder's, or the simulator's own arrays)."""
    msg = model.__new__(model)
    data = {}
    for name, default in _CONSTRUCT_DEFAULTS[model]:
        if name in values:
            data[name] = values[name]
        elif default is PydanticUndefined:
            raise TypeError(f"{model.__name__}: {name} is required")
        elif default is _FACTORY:
            data[name] = model.model_fields[name].default_factory()
        else:
            data[name] = default
    object.__setattr__(msg, "__dict__", data)
    object.__setattr__(msg, "__pydantic_fields_set__", set(values))
    object.__setattr__(msg, "__pydantic_extra__", None)
    object.__setattr__(msg, "__pydantic_private__", None)
    return msg


def construct_state(**values: Any) -> State:
    """A State from values that are known to be valid (the simulator's own arrays, with
    their dtypes and shapes): the hot path's ``State.model_construct``, fast."""
    return _construct(State, values)


def construct_action(**values: Any) -> Action:
    """An Action from known-valid values (an agent's own ``(B, n)`` int64 choices)."""
    return _construct(Action, values)


def _segment(buf: memoryview, lo: int, hi: int, what: str) -> Any:
    try:
        return _SEGMENT_JSON.decode(bytes(buf[lo:hi]).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise MessageError(f"{what} is not UTF-8 JSON ({exc})") from None


def _layout_of(model: type[_Message], buf: memoryview, lo: int, hi: int) -> _Layout:
    """The checked layout of the segment ``buf[lo:hi]``, cached on its bytes (a run's
    messages all send the same ones)."""
    key = (model, bytes(buf[lo:hi]))
    layout = _LAYOUTS.get(key)
    if layout is None:
        specs = _segment(buf, lo, hi, f"{model.__name__} payload: array layout")
        if not isinstance(specs, list):
            raise MessageError(f"{model.__name__} payload: the array layout must be a JSON "
                               f"list of [name, dtype, shape]")
        layout = _Layout(model, specs)  # raises on a bad list: nothing is cached
        if len(_LAYOUTS) >= _MAX_LAYOUTS:
            _LAYOUTS.clear()
        _LAYOUTS[key] = layout
    return layout


def _decode_binary(payload: Any, model: type[M]) -> M:
    name = model.__name__
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MessageError(f"{name} payload must be bytes, got {type(payload).__name__}")
    buf = memoryview(payload).cast("B")
    size = len(buf)
    if size < _PREFIX or buf[:4] != BINARY_MAGIC:
        if bytes(buf[:4]) == _V1_MAGIC:
            raise MessageError(f"{name} payload: binary framing v1 ({_V1_MAGIC!r}) is no "
                               f"longer read; the sender needs uavris with framing v2 "
                               f"({BINARY_MAGIC!r})")
        raise MessageError(f"{name} payload: missing binary magic {BINARY_MAGIC!r} "
                           f"(got {bytes(buf[:8])!r}, {size} bytes)")
    flen, llen = _LENS.unpack_from(buf, 4)
    if flen > MAX_HEADER_BYTES or llen > MAX_HEADER_BYTES or _PREFIX + flen + llen > size:
        raise MessageError(f"{name} payload: header lengths {flen} + {llen} do not fit "
                           f"{size} bytes")
    fields = _segment(buf, _PREFIX, _PREFIX + flen, f"{name} payload: header")
    if not isinstance(fields, dict):
        raise MessageError(f"{name} payload: header fields must be a JSON object")
    if not fields.keys() <= _HEADER_FIELDS[model]:
        clash = set(fields) & (set(model._array_fields) | {model._array_dict_field})
        if clash:
            raise MessageError(f"{name} payload: array fields {sorted(clash)} given as scalars")
    layout = _layout_of(model, buf, _PREFIX + flen, _PREFIX + flen + llen)
    data = _PREFIX + flen + llen
    data += _pad(data)
    if data + layout.nbytes > size:
        raise MessageError(layout.size_error(name, data, size))
    if layout.missing_error is not None:
        raise MessageError(layout.missing_error)
    if data + layout.nbytes < size:
        raise MessageError(f"{name} payload: {size - data - layout.nbytes} trailing bytes")
    # One copy: the arrays must not pin (or alias) the transport buffer, and must be
    # writable; they are views into this private block.
    block = np.frombuffer(buf, dtype=np.uint8, count=layout.nbytes, offset=data).copy()
    if layout.bool_bytes.size and block[layout.bool_bytes].max() > 1:
        raise MessageError(f"{name} payload: {layout.non_boolean(block)} holds non-boolean "
                           f"bytes")
    values = _check_header_fields(model, fields)
    arrays = {key: np.ndarray(shape, dtype, block, lo)
              for key, dtype, shape, lo in layout.fixed}
    if model is State:
        extra = {key: np.ndarray(shape, dtype, block, lo)
                 for key, dtype, shape, lo in layout.info}
        if not (layout.shapes_ok and layout.all_finite(block)):
            _check_state_arrays(arrays, extra)  # names the first array at fault
        values["info_arrays"] = extra
    else:
        _check_action_arrays(arrays, {})
    values.update(arrays)
    # Everything the model validators check was checked above: no second pass.
    return _construct(model, values)


def _decode_guarded(payload: Any, model: type[M]) -> M:
    try:
        return _decode_binary(payload, model)
    except MessageError:
        raise
    except Exception as exc:  # noqa: BLE001 - the contract is: only MessageError escapes
        raise MessageError(f"{model.__name__} payload: {type(exc).__name__}: {exc}") from None


def encode_state(state: State) -> bytes:
    """Compact binary encoding of a State (see module docstring)."""
    if not isinstance(state, State):
        raise TypeError(f"expected State, got {type(state).__name__}")
    return _encode_binary(state)


def decode_state(payload: bytes | bytearray | memoryview) -> State:
    """Inverse of :func:`encode_state`; raises MessageError on any malformed payload."""
    return _decode_guarded(payload, State)


def encode_action(action: Action) -> bytes:
    """Compact binary encoding of an Action (see module docstring)."""
    if not isinstance(action, Action):
        raise TypeError(f"expected Action, got {type(action).__name__}")
    return _encode_binary(action)


def decode_action(payload: bytes | bytearray | memoryview) -> Action:
    """Inverse of :func:`encode_action`; raises MessageError on any malformed payload."""
    return _decode_guarded(payload, Action)
