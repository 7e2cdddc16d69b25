"""The live twin's inputs: poses of a real (or SITL) UAV and of its users, over Zenoh.

Keys (``topics.ingest_*``; JSON, like the other topics)::

    uavris/ingest/{twin}/uav             UavPose      the vehicle, e.g. from `uavris mavlink`
    uavris/ingest/{twin}/users/{id}      UserPosition one user's receiver
    uavris/ingest/{twin}/bridge          BridgeStatus the bridge's view of the vehicle link
    uavris/advice/{twin}                 Advice       where the controller would fly next

Positions are in the scenario's local frame (x east, y north, z up, metres;
``uavris_common.geo`` converts from WGS84 and NED). ``t_s`` is the sample's time on the
source's clock (Unix seconds for a live vehicle, the log's time for a replay).

:class:`IngestMonitor` keeps the newest valid sample of each feed. A bad sample (not
JSON, a wrong field, a non-finite number, a user id the scenario does not have) is
dropped and counted, with a rate-limited warning: it never raises into the transport's
callback. A sample older than the feed's newest is dropped too (``out_of_order``). A
feed with no sample for ``stale_after_s`` (on the monitor's clock) is stale; the
monitor says so once when it goes stale and once when it comes back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from . import topics
from .messages import MessageError

log = logging.getLogger(__name__)

__all__ = ["Advice", "BridgeStatus", "IngestMonitor", "UavPose", "UserPosition",
           "decode_ingest", "encode_ingest"]

DEFAULT_STALE_AFTER_S = 2.0
_WARN_FIRST = 5  # warnings logged in full before thinning to one in _WARN_EVERY
_WARN_EVERY = 100

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class _Ingest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    schema_version: Literal[1] = 1
    twin: str = Field(pattern=f"^{topics.ID_PATTERN}$")
    t_s: float = Field(ge=0, description="sample time on the source's clock, s")


class UavPose(_Ingest):
    """Where the vehicle is (and how fast it moves, when the source knows)."""

    kind: Literal["uav_pose"] = "uav_pose"
    position_m: Vec3
    velocity_mps: Vec3 | None = None
    source: str = Field("", max_length=200, description="e.g. mavlink:udpin:0.0.0.0:14550")


class UserPosition(_Ingest):
    """Where one user's receiver is (``user_id`` 0 .. K-1 of the scenario)."""

    kind: Literal["user_position"] = "user_position"
    user_id: int = Field(ge=0, le=10_000)
    position_m: Vec3


class Advice(_Ingest):
    """What the controller would do now: the next UAV position it would fly to."""

    kind: Literal["advice"] = "advice"
    target_position_m: Vec3
    run_id: str | None = None
    note: str = Field("", max_length=500)
    predicted: dict[str, float] | None = Field(
        None, description="the simulator's prediction of the next slot if the vehicle flew "
        "the advice: satisfied_fraction, sum_rate_mbps, energy_j, propulsion_power_w")


class BridgeStatus(_Ingest):
    """The MAVLink bridge's view of its vehicle (published about once a second)."""

    kind: Literal["bridge_status"] = "bridge_status"
    connection: str = Field(max_length=200)
    vehicle_alive: bool
    heartbeat_age_s: float | None = Field(None, ge=0)
    poses_published: int = Field(ge=0)
    commanding: bool
    commands_sent: int = Field(ge=0)
    commands_refused: int = Field(ge=0)
    reason: str | None = Field(None, max_length=500)


_KINDS = {m.model_fields["kind"].default: m for m in (UavPose, UserPosition, Advice,
                                                       BridgeStatus)}


def encode_ingest(msg: _Ingest) -> bytes:
    return msg.model_dump_json().encode()


def decode_ingest(payload: bytes | str, model: type[_Ingest]) -> _Ingest:
    """Parse one sample; MessageError (naming the field) if it is not a valid ``model``."""
    try:
        return model.model_validate_json(payload)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "payload"
        raise MessageError(f"invalid {model.__name__}: {where}: {first.get('msg')}") from None
    except Exception as exc:  # noqa: BLE001 - only MessageError escapes
        raise MessageError(f"invalid {model.__name__}: {type(exc).__name__}: {exc}") from None


class _Feed:
    def __init__(self) -> None:
        self.sample: UavPose | UserPosition | None = None
        self.received_at: float | None = None  # monitor clock
        self.stale = True


class IngestMonitor:
    """Newest valid UAV pose and user positions of one twin (see the module docstring).

    Args:
        bus: a ``uavris_common.bus.Bus`` (None: feed samples with :meth:`on_uav` /
            :meth:`on_user` yourself).
        twin: the twin's id (a key chunk).
        num_users: K of the scenario; a user id outside ``0 .. K-1`` is invalid.
        stale_after_s: a feed without a sample for this long is stale.
        on_change: called with one line when a feed goes stale or comes back.
        clock: the monitor's time (tests pass a fake).
    """

    def __init__(self, bus, twin: str, num_users: int, *,
                 stale_after_s: float = DEFAULT_STALE_AFTER_S,
                 on_change: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s must be > 0, got {stale_after_s!r}")
        self.twin = topics.validate_id(twin, "twin")
        self.num_users = int(num_users)
        self.stale_after_s = float(stale_after_s)
        self.on_change = on_change
        self.clock = clock
        self._lock = threading.Lock()
        self._uav = _Feed()
        self._users = [_Feed() for _ in range(self.num_users)]
        self.counters = {"uav_samples": 0, "user_samples": 0, "invalid": 0,
                         "out_of_order": 0, "went_stale": 0}
        self._handles = []
        if bus is not None:
            self._handles.append(bus.subscribe(topics.ingest_uav(twin), self.on_uav))
            self._handles.append(bus.subscribe(topics.ingest_users(twin), self.on_user))

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles = []

    # -- samples ------------------------------------------------------------------------
    def _invalid(self, key: str, why: str) -> None:
        self.counters["invalid"] += 1
        n = self.counters["invalid"]
        if n <= _WARN_FIRST or n % _WARN_EVERY == 0:
            log.warning("twin %s: sample on %s dropped (#%d): %s", self.twin, key, n, why)

    def _take(self, feed: _Feed, msg, what: str) -> None:
        now = self.clock()
        with self._lock:
            if feed.sample is not None and msg.t_s < feed.sample.t_s:
                self.counters["out_of_order"] += 1
                return
            feed.sample, feed.received_at = msg, now
            back = feed.stale
            feed.stale = False
        if back:
            self._say(f"{what} feed live (t = {msg.t_s:.3f} s)")

    def on_uav(self, key: str, payload: bytes) -> None:
        try:
            msg = decode_ingest(payload, UavPose)
            if msg.twin != self.twin:
                raise MessageError(f"twin {msg.twin!r} on the key of twin {self.twin!r}")
        except MessageError as exc:
            self._invalid(key, str(exc))
            return
        self.counters["uav_samples"] += 1
        self._take(self._uav, msg, "uav")

    def on_user(self, key: str, payload: bytes) -> None:
        try:
            msg = decode_ingest(payload, UserPosition)
            if msg.twin != self.twin:
                raise MessageError(f"twin {msg.twin!r} on the key of twin {self.twin!r}")
            if msg.user_id >= self.num_users:
                raise MessageError(f"user_id {msg.user_id} is not one of the scenario's "
                                   f"{self.num_users} users")
            if key != topics.ingest_user(self.twin, msg.user_id):
                raise MessageError(f"user_id {msg.user_id} on key {key!r}")
        except MessageError as exc:
            self._invalid(key, str(exc))
            return
        self.counters["user_samples"] += 1
        self._take(self._users[msg.user_id], msg, f"user {msg.user_id}")

    # -- state --------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        log.info("twin %s: %s", self.twin, text)
        if self.on_change is not None:
            self.on_change(text)

    def check(self) -> list[str]:
        """Mark feeds without a recent sample stale; the names that just went stale."""
        now = self.clock()
        gone = []
        with self._lock:
            feeds = [("uav", self._uav)] + [(f"user {i}", f) for i, f in enumerate(self._users)]
            for name, feed in feeds:
                if not feed.stale and feed.received_at is not None \
                        and now - feed.received_at > self.stale_after_s:
                    feed.stale = True
                    self.counters["went_stale"] += 1
                    gone.append(name)
        for name in gone:
            self._say(f"{name} feed stale (no sample for {self.stale_after_s:g} s)")
        return gone

    def uav(self) -> UavPose | None:
        """The newest UAV pose, or None while the feed is stale (see :meth:`check`)."""
        self.check()
        with self._lock:
            return None if self._uav.stale else self._uav.sample

    def users(self) -> list[UserPosition | None]:
        """Newest position of each user (None for a stale or silent one)."""
        self.check()
        with self._lock:
            return [None if f.stale else f.sample for f in self._users]

    def stale_feeds(self) -> list[str]:
        self.check()
        with self._lock:
            names = ["uav"] if self._uav.stale else []
            return names + [f"user {i}" for i, f in enumerate(self._users) if f.stale]

