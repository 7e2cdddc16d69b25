"""Run control over the bus: the protocol, the client (``RunController``) and the node side.

The protocol is written down in docs/protocol.md; in short:

* every node declares a queryable on ``uavris/control/{kind}/{node_id}`` and THEN a
  liveliness token on ``uavris/nodes/{kind}/{node_id}`` (so a visible token means the
  queryable is declared; a query can still beat the declaration, hence retries);
* a client asks ``ping`` (JSON :class:`~uavris_common.messages.Control`) and gets a
  :class:`~uavris_common.messages.ControlReply` with the node's runs and capacity;
* ``start_run`` goes to an idle agent first (it subscribes and, for a resumed run,
  reports the episode its checkpoint reached), then to an idle sim, which owns the
  clock: it re-publishes the EnvSpec until the agent's ``running`` Status (the
  handshake ack) arrives, then publishes State (episode e, step k) and waits for the
  Action with the same run/episode/step;
* ``stop_run`` goes to every node; Status (``uavris/runs/{run_id}/status``) tells how a
  run is going, a vanished liveliness token tells that a node died.

Used by ``uavris run`` / ``uavris up`` and by the API gateway. Nothing here imports the
simulator or torch.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import queue
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue, ValidationError, field_validator

from . import topics
from .bus import Bus, Handle
from .memory import keep_freed_memory
from .messages import (
    Control,
    ControlReply,
    MessageError,
    Status,
    Telemetry,
    decode_json,
    encode_json,
)
from .topics import ID_PATTERN, validate_id

log = logging.getLogger(__name__)

__all__ = [
    "NODE_KINDS", "RunRequest", "Assignment", "RunOutcome", "ControlError", "NoIdleNodes",
    "RunStartError", "RunController", "RunNode", "RunWorker", "new_run_id", "open_bus",
    "PING_TIMEOUT_S", "CONTROL_TIMEOUT_S", "CONTROL_ATTEMPTS", "STATUS_PERIOD_S",
    "SPEC_RESEND_S", "HANDSHAKE_TIMEOUT_S", "PEER_APPEAR_TIMEOUT_S", "serve_node",
]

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
_FINISHED_KEPT = 16  # finished runs a node still reports in ping replies (and keeps in memory)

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


def _new_assignment_id() -> str:
    return f"a{secrets.token_hex(6)}"


class RunRequest(BaseModel):
    """Everything a run needs; the ``request`` entry of a start_run Control payload.

    ``scenario`` is a full ScenarioConfig dump (overrides already applied; ``overrides``
    is kept for the record). Node-side knobs: ``checkpoint_every`` (agent checkpoint and
    sim checkpoints kept), ``log_episodes`` / ``log_envs`` (MCAP files, rows logged),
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


def open_bus(settings: Any, *, retry_s: float = 30.0) -> Bus:
    """A ZenohBus from Settings, retrying while the router is not up yet (client mode
    fails at once without one). Raises the last error after ``retry_s`` seconds."""
    import zenoh

    from .bus import ZenohBus

    deadline = time.monotonic() + retry_s
    while True:
        try:
            return ZenohBus(settings)
        except zenoh.ZError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.2)


# --- client ----------------------------------------------------------------------------


def node_label(reply: ControlReply, name: str) -> str | None:
    """``host`` or ``pair`` label a node gives in its ping reply (None: not given)."""
    value = reply.payload.get(name)
    return value if isinstance(value, str) and value else None


def pair_agents(sim: ControlReply, agents: list[ControlReply]) -> list[ControlReply]:
    """The agents ``sim`` may run with, best first: a sim and its agent stay on one host
    (they keep their direct peer link; docs/fleet.md), so an agent that names another
    host is left out; the agent of the sim's own pair (``uavris worker``) comes first.
    Nodes without labels (older nodes, tests) pair with anyone."""
    host, pair = node_label(sim, "host"), node_label(sim, "pair")
    same = [a for a in agents
            if host is None or node_label(a, "host") in (None, host)]
    return sorted(same, key=lambda a: pair is None or node_label(a, "pair") != pair)



class _Watchers:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[int, Callable[..., None]] = {}
        self._ids = itertools.count()

    def add(self, fn: Callable[..., None]) -> Handle:
        with self._lock:
            wid = next(self._ids)
            self._items[wid] = fn
        watchers = self

        class _H:
            def close(self) -> None:
                with watchers._lock:
                    watchers._items.pop(wid, None)
        return _H()

    def call(self, *args: Any) -> None:
        with self._lock:
            fns = list(self._items.values())
        for fn in fns:
            try:
                fn(*args)
            except Exception:  # noqa: BLE001 - one bad watcher must not stop the others
                log.exception("watcher %r failed", fn)


class RunController:
    """Client side of run control: discover nodes, start/stop runs, watch progress.

    Callbacks given to :meth:`watch` and :meth:`watch_nodes` run on one dispatcher
    thread of this controller (never on a transport thread), in arrival order.
    Loss of a node that carries a run this controller started is reported to
    :meth:`watch` as a ``failed`` Status made up by the controller.
    """

    def __init__(self, bus: Bus, *, ping_timeout_s: float = PING_TIMEOUT_S,
                 control_timeout_s: float = CONTROL_TIMEOUT_S,
                 attempts: int = CONTROL_ATTEMPTS, telemetry: bool = True):
        """``telemetry=False``: watchers get Status only, and Telemetry is not even
        subscribed to (a gateway that only tracks progress would otherwise take every
        run's per-step samples off the network and decode them for nothing)."""
        self.bus = bus
        self.ping_timeout_s = ping_timeout_s
        self.control_timeout_s = control_timeout_s
        self.attempts = attempts
        self._lock = threading.Condition()
        self._alive: dict[tuple[str, str], bool] = {}
        self._assignments: dict[str, Assignment] = {}
        self._attempts: dict[str, set[str]] = {}  # run -> assignment ids we made
        self._latest: dict[str, dict[str, Status]] = {}  # run -> node kind -> Status
        self._status_watchers = _Watchers()
        self._node_watchers = _Watchers()
        self._events: queue.Queue = queue.Queue(maxsize=10_000)
        self._closed = False
        self._dispatcher = threading.Thread(target=self._dispatch, name="run-controller",
                                            daemon=True)
        self._dispatcher.start()
        self._handles = [
            bus.watch_tokens(topics.NODES_ALL, self._on_token, history=True),
            bus.subscribe(topics.RUNS_ALL_STATUS, self._on_sample),
        ]
        if telemetry:
            self._handles.append(bus.subscribe(topics.RUNS_ALL_TELEMETRY, self._on_sample))

    # -- transport callbacks (quick: hand over to the dispatcher) --------------------------
    def _enqueue(self, item: tuple) -> None:
        try:
            self._events.put_nowait(item)
        except queue.Full:
            if item[0] != "sample":  # telemetry may go; node events must not
                self._events.put(item)

    def _on_token(self, key: str, alive: bool) -> None:
        try:
            kind, node_id = topics.parse_node_token(key)
        except ValueError:
            return
        self._enqueue(("token", kind, node_id, alive))

    def _on_sample(self, key: str, payload: bytes) -> None:
        self._enqueue(("sample", key, payload))

    def _dispatch(self) -> None:
        while True:
            item = self._events.get()
            if item[0] == "stop":
                return
            try:
                if item[0] == "token":
                    self._handle_token(*item[1:])
                elif item[0] == "sample":
                    self._handle_sample(*item[1:])
                elif item[0] == "call":
                    item[1]()
            except Exception:  # noqa: BLE001
                log.exception("run controller event %r failed", item[0])

    def _handle_token(self, kind: str, node_id: str, alive: bool) -> None:
        with self._lock:
            self._alive[(kind, node_id)] = alive
            lost = []
            if not alive:
                for a in self._assignments.values():
                    if (kind == "sim" and a.sim_node == node_id) or \
                            (kind == "agent" and a.agent_node == node_id):
                        latest = self._latest.get(a.run_id, {}).get(kind)
                        if latest is None or latest.state not in FINAL_STATES:
                            lost.append(a)
            self._lock.notify_all()
        self._node_watchers.call(kind, node_id, alive)
        for a in lost:
            self._deliver(Status(run_id=a.run_id, node_id=node_id, node_kind=kind,
                                 state="failed", assignment_id=a.assignment_id,
                                 reason=f"{kind} node {node_id} lost (liveliness token gone)"))

    def _handle_sample(self, key: str, payload: bytes) -> None:
        try:
            _, channel = topics.parse_run_key(key)
        except ValueError:
            return
        try:
            msg = decode_json(payload, Status if channel == "status" else Telemetry)
        except MessageError as exc:
            log.debug("ignoring undecodable %s sample: %s", channel, exc)
            return
        self._deliver(msg)

    def _deliver(self, msg: Status | Telemetry) -> None:
        if isinstance(msg, Status):
            with self._lock:
                a = self._assignments.get(msg.run_id)
                if a is not None and msg.assignment_id not in (None, a.assignment_id):
                    if msg.assignment_id in self._attempts.get(msg.run_id, ()):
                        return  # an earlier attempt of ours: stale
                    # An attempt another client made (e.g. `uavris run --resume` of a
                    # run we started): the watchers hear of it, our outcome does not.
                else:
                    self._latest.setdefault(msg.run_id, {})[msg.node_kind] = msg
                    self._lock.notify_all()
        self._status_watchers.call(msg)

    # -- discovery ---------------------------------------------------------------------
    def live_nodes(self, kind: str | None = None) -> list[tuple[str, str]]:
        """``(kind, node_id)`` of the nodes whose liveliness token is present."""
        with self._lock:
            return sorted(k for k, alive in self._alive.items()
                          if alive and (kind is None or k[0] == kind))

    def wait_for_nodes(self, sims: int = 1, agents: int = 1, timeout_s: float = 30.0) -> None:
        """Block until at least ``sims`` sim and ``agents`` agent nodes are live AND answer
        a ping; TimeoutError naming what is missing otherwise."""
        deadline = time.monotonic() + timeout_s
        while True:
            live = set(self.live_nodes())
            # Both, as promised: a ping can be answered before this controller's
            # dispatcher has seen the node's liveliness token.
            replies = [r for r in self.nodes() if (r.node_kind, r.node_id) in live]
            have = {k: sum(r.node_kind == k for r in replies) for k in NODE_KINDS}
            if have["sim"] >= sims and have["agent"] >= agents:
                return
            if time.monotonic() >= deadline:
                raise TimeoutError(f"waited {timeout_s:g} s for {sims} sim and {agents} agent "
                                   f"node(s); answering: {have['sim']} sim, {have['agent']} "
                                   f"agent; live tokens: {self.live_nodes()}")
            with self._lock:
                self._lock.wait(0.1)

    def _ask(self, key_expr: str, msg: Control, timeout_s: float) -> list[ControlReply]:
        out = []
        for key, payload in self.bus.query(key_expr, encode_json(msg), timeout_s=timeout_s):
            try:
                reply = decode_json(payload, ControlReply)
            except MessageError as exc:
                log.warning("bad control reply on %s: %s", key, exc)
                continue
            out.append(reply)
        return out

    def nodes(self, kind: str | None = None) -> list[ControlReply]:
        """Ping reply of every live node (of ``kind``), asking again those whose token is
        visible but whose queryable did not answer yet."""
        kinds = NODE_KINDS if kind is None else (kind,)
        found: dict[tuple[str, str], ControlReply] = {}
        for attempt in range(self.attempts):
            for k in kinds:
                for r in self._ask(topics.control_kind(k), Control(command="ping"),
                                   self.ping_timeout_s):
                    found[(r.node_kind, r.node_id)] = r
            missing = [n for n in self.live_nodes() if n[0] in kinds and n not in found]
            if not missing:
                break
            time.sleep(RETRY_PAUSE_S)
        return sorted(found.values(), key=lambda r: (r.node_kind, r.node_id))

    def command(self, kind: str, node_id: str, msg: Control,
                timeout_s: float | None = None) -> ControlReply | None:
        """Send one Control to one node, asking again while nobody answers."""
        key = topics.control_node(kind, node_id)
        for attempt in range(self.attempts):
            replies = self._ask(key, msg, timeout_s or self.control_timeout_s)
            if replies:
                return replies[0]
            time.sleep(RETRY_PAUSE_S * (attempt + 1))
        return None

    # -- runs ----------------------------------------------------------------------------
    def start_run(self, request: RunRequest | dict, *, sim_node: str | None = None,
                  agent_node: str | None = None) -> Assignment:
        """Hand a run to an idle agent, then to an idle sim; returns where it runs.

        Raises NoIdleNodes (no live node with a free slot), RunStartError (a node refused
        the request or did not answer; the agent is told to drop the run again).
        """
        req = request if isinstance(request, RunRequest) else RunRequest.model_validate(request)
        run_id = req.run_id or new_run_id()
        req = req.model_copy(update={"run_id": run_id})
        replies = self.nodes()
        for r in replies:
            if run_id in r.active_runs:
                raise RunStartError(f"run {run_id} is already active on {r.node_kind} node "
                                    f"{r.node_id}")
        sims = self._candidates("sim", replies, sim_node)
        agents = self._candidates("agent", replies, agent_node)
        sims = [s for s in sims if pair_agents(s, agents)] or sims
        assignment_id = _new_assignment_id()
        base = {"request": req.model_dump(mode="json"), "assignment_id": assignment_id}
        with self._lock:  # statuses of earlier attempts of this run id are stale from now on
            self._assignments[run_id] = Assignment(run_id, assignment_id, "", "", 0, req)
            self._attempts.setdefault(run_id, set()).add(assignment_id)
            self._latest.pop(run_id, None)
        problems: list[str] = []
        try:
            for sim in sims:
                mates = pair_agents(sim, agents)
                if not mates:
                    problems.append(f"sim node {sim.node_id}: no idle agent on host "
                                    f"{node_label(sim, 'host')}")
                    continue
                agent_id, start_episode = self._start_agent(mates, run_id, base, sim.node_id)
                reply = self.command("sim", sim.node_id, Control(
                    command="start_run", run_id=run_id,
                    payload={**base, "peer": agent_id, "start_episode": start_episode}))
                if reply is not None and reply.ok:
                    a = Assignment(run_id, assignment_id, sim.node_id, agent_id,
                                   start_episode, req)
                    with self._lock:
                        self._assignments[run_id] = a
                    return a
                self.command("agent", agent_id, Control(
                    command="stop_run", run_id=run_id,
                    payload={"assignment_id": assignment_id,
                             "reason": f"sim node {sim.node_id} did not take the run"}))
                if reply is None:
                    problems.append(f"sim node {sim.node_id} did not answer")
                    continue
                if reply.payload.get("busy") is True:
                    problems.append(f"sim node {sim.node_id} busy")
                    continue
                raise RunStartError(f"sim node {sim.node_id} refused run {run_id}: "
                                    f"{reply.reason}")
        except BaseException:
            with self._lock:
                self._assignments.pop(run_id, None)
            raise
        with self._lock:
            self._assignments.pop(run_id, None)
        raise NoIdleNodes(f"no sim node took run {run_id}: {'; '.join(problems)}")

    def _start_agent(self, agents: list[ControlReply], run_id: str, base: dict[str, Any],
                     sim_id: str) -> tuple[str, int]:
        """First agent accepting the run: ``(node_id, start_episode)``."""
        problems = []
        for cand in agents:
            reply = self.command("agent", cand.node_id, Control(
                command="start_run", run_id=run_id, payload={**base, "peer": sim_id}))
            if reply is None:
                problems.append(f"agent node {cand.node_id} did not answer")
                continue
            if reply.ok:
                start = reply.payload.get("start_episode", 0)
                if isinstance(start, bool) or not isinstance(start, int) or start < 0:
                    raise RunStartError(f"agent node {cand.node_id} sent start_episode "
                                        f"{start!r}")
                return cand.node_id, start
            if reply.payload.get("busy") is True:
                problems.append(f"agent node {cand.node_id} busy")
                continue
            raise RunStartError(f"agent node {cand.node_id} refused run {run_id}: "
                                f"{reply.reason}")
        raise NoIdleNodes(f"no agent node took run {run_id}: {'; '.join(problems)}")

    def _candidates(self, kind: str, replies: list[ControlReply],
                    wanted: str | None) -> list[ControlReply]:
        pool = [r for r in replies if r.node_kind == kind]
        if wanted is not None:
            pool = [r for r in pool if r.node_id == wanted]
            if not pool:
                raise NoIdleNodes(f"{kind} node {wanted!r} is not live (live {kind} nodes: "
                                  f"{[r.node_id for r in replies if r.node_kind == kind]})")
        idle = [r for r in pool if r.free_slots > 0]
        if not idle:
            busy = ", ".join(f"{r.node_id} (runs: {', '.join(r.active_runs) or '-'})"
                             for r in pool) or "none live"
            raise NoIdleNodes(f"no idle {kind} node: {busy}")
        return sorted(idle, key=lambda r: (len(r.active_runs), r.node_id))

    def describe_run(self, kind: str, node_id: str, run_id: str) -> ControlReply | None:
        """The node's account of ``run_id`` (``payload``: request, assignment_id, peer,
        state, episode) when ``ok``; None when the node did not answer."""
        validate_id(run_id, "run_id")
        return self.command(kind, node_id, Control(command="describe_run", run_id=run_id),
                            self.ping_timeout_s)

    def stop_run(self, run_id: str, reason: str = "stopped by request") -> dict[str, bool]:
        """Ask every node to stop ``run_id``; ``{"kind/node_id": stopped}``."""
        validate_id(run_id, "run_id")
        msg = Control(command="stop_run", run_id=run_id, payload={"reason": reason})
        out: dict[str, bool] = {}
        for k in NODE_KINDS:
            for r in self._ask(topics.control_kind(k), msg, self.control_timeout_s):
                out[f"{r.node_kind}/{r.node_id}"] = r.ok
        return out

    def watch(self, callback: Callable[[Status | Telemetry], None]) -> Handle:
        """``callback(msg)`` for every Status and (unless made with ``telemetry=False``)
        Telemetry of every run."""
        return self._status_watchers.add(callback)

    def watch_nodes(self, callback: Callable[[str, str, bool], None]) -> Handle:
        """``callback(kind, node_id, alive)`` when a node appears or disappears."""
        return self._node_watchers.add(callback)

    def latest(self, run_id: str) -> dict[str, Status]:
        """Last Status per node kind seen for ``run_id``."""
        with self._lock:
            return dict(self._latest.get(run_id, {}))

    def outcome(self, run_id: str) -> RunOutcome | None:
        """Final outcome if known: failed/stopped as soon as one node says so, completed
        when both the sim and the agent say so."""
        with self._lock:
            return self._outcome_locked(run_id)

    def _outcome_locked(self, run_id: str) -> RunOutcome | None:
        st = dict(self._latest.get(run_id, {}))
        for kind in NODE_KINDS:
            s = st.get(kind)
            if s is not None and s.state in ("failed", "stopped"):
                return RunOutcome(run_id, s.state, s.reason, st)
        if all(st.get(k) is not None and st[k].state == "completed" for k in NODE_KINDS):
            return RunOutcome(run_id, "completed", None, st)
        return None

    def wait_run(self, run_id: str, timeout_s: float | None = None) -> RunOutcome:
        """Block until the run completes, fails or is stopped (TimeoutError otherwise)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._lock:
            while True:
                out = self._outcome_locked(run_id)
                if out is not None:
                    return out
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise TimeoutError(f"run {run_id} did not finish within {timeout_s:g} s")
                self._lock.wait(0.5 if left is None else min(left, 0.5))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for h in self._handles:
            try:
                h.close()
            except Exception:  # noqa: BLE001 - the bus may be closed already
                pass
        self._events.put(("stop",))
        if threading.current_thread() is not self._dispatcher:
            self._dispatcher.join(timeout=5.0)

    def __enter__(self) -> RunController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- node side -------------------------------------------------------------------------

INBOX_SIZE = 4096  # a lockstep peer has one or two messages in flight; garbage floods drop


class RunEnded(Exception):
    """Raised inside a worker to end its run in ``state`` with ``reason``."""

    def __init__(self, state: str, reason: str | None):
        super().__init__(reason or state)
        self.state = state
        self.reason = reason


def _finite_metrics(values: dict[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        v = float(v)
        if math.isfinite(v):
            out[k] = v
    return out


class RunWorker:
    """One run on one node: its own thread, inbox, state and counters.

    Subclasses implement :meth:`run` (raise :class:`RunEnded`, or return for
    ``completed``) and may extend :meth:`cleanup`. Transport callbacks only ``post``
    into the inbox; everything else happens on the worker thread, so runs on one node
    never share state and never mix messages (every key carries the run id).
    """

    peer_kind: str = "agent"

    def __init__(self, node: RunNode, run_id: str, assignment_id: str, request: RunRequest,
                 peer_id: str):
        self.node = node
        self.bus = node.bus
        self.run_id = validate_id(run_id, "run_id")
        self.assignment_id = validate_id(assignment_id, "assignment_id")
        self.request = request
        self.peer_id = validate_id(peer_id, "peer")
        self.state: str = "queued"
        self.reason: str | None = None
        self.episode = 0
        self.step = 0
        self.metrics: dict[str, float] = {}
        self.counters: dict[str, int] = {}
        self.reply_payload: dict[str, Any] = {}
        self.created = time.monotonic()
        self.inbox: queue.Queue = queue.Queue(maxsize=INBOX_SIZE)
        self._stop_reason: tuple[str, str] | None = None
        self._peer_seen = False
        self._peer_lost: str | None = None
        self._handles: list[Handle] = []
        # Lockstep hot path (subscribe_hot): the run's state is shared by the transport
        # callback and the worker thread under this lock; _hot once the run is running.
        self._lock = threading.Lock()
        self._hot = False
        self.thread = threading.Thread(target=self._main, daemon=True,
                                       name=f"{node.kind} run {run_id}")

    # -- plumbing used by subclasses --------------------------------------------------
    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def post(self, item: tuple) -> None:
        """Hand an item to the worker thread (never blocks; a full inbox drops it)."""
        try:
            self.inbox.put_nowait(item)
        except queue.Full:
            self.count("dropped_messages")

    def subscribe(self, key: str, tag: str) -> None:
        self._handles.append(self.bus.subscribe(key, lambda _k, p: self.post((tag, p))))

    def subscribe_hot(self, key: str, tag: str, handle_locked: Callable[[bytes], None]) -> None:
        """Subscribe the lockstep key: once ``_hot``, ``handle_locked(payload)`` runs right
        in the transport callback under ``_lock`` (no thread hop); before that, or when
        the lock is taken (the worker holds it, or a synchronous bus delivers
        re-entrantly), ``(tag, payload)`` goes to the worker instead. The callback never
        waits for the lock, so it can never deadlock against a publisher."""
        def on_sample(_key: str, payload: bytes) -> None:
            if not self._hot or not self._lock.acquire(blocking=False):
                self.post((tag, payload))
                return
            try:
                handle_locked(payload)
            finally:
                self._lock.release()
        self._handles.append(self.bus.subscribe(key, on_sample))

    def watch_peer(self) -> None:
        key = topics.node_token(self.peer_kind, self.peer_id)
        self._handles.append(self.bus.watch_tokens(key, self._on_peer, history=True))

    def _on_peer(self, _key: str, alive: bool) -> None:
        if alive:
            self._peer_seen = True
        else:
            self._peer_lost = (f"{self.peer_kind} node {self.peer_id} lost "
                               f"(liveliness token gone)")
            self.post(("wake", b""))

    def check(self) -> None:
        """Raise RunEnded if the run was stopped or the peer is gone."""
        if self._stop_reason is not None:
            raise RunEnded(*self._stop_reason)
        if self._peer_lost is not None:
            raise RunEnded("failed", self._peer_lost)
        if not self._peer_seen and time.monotonic() - self.created > PEER_APPEAR_TIMEOUT_S:
            raise RunEnded("failed", f"{self.peer_kind} node {self.peer_id} not seen "
                                     f"(no liveliness token after {PEER_APPEAR_TIMEOUT_S:g} s)")

    def next_item(self, timeout_s: float) -> tuple | None:
        """Next inbox item, or None after ``timeout_s``; raises RunEnded when ended."""
        self.check()
        try:
            item = self.inbox.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            self.check()
            return None
        self.check()
        return None if item[0] == "wake" else item

    def publish_status(self) -> None:
        self.node.publish_status(self)

    # -- lifecycle ---------------------------------------------------------------------
    @property
    def active(self) -> bool:
        return self.state in ACTIVE_STATES

    def start(self) -> None:
        self.thread.start()

    def stop(self, reason: str, state: str = "stopped") -> None:
        if self._stop_reason is None:
            self._stop_reason = (state, reason)
        self.post(("wake", b""))

    def join(self, timeout_s: float | None = None) -> None:
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.thread.join(timeout_s)

    def run(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def cleanup(self) -> None:
        """Release what the run holds (files...); called once on the worker thread."""

    def _main(self) -> None:
        state, reason = "completed", None
        try:
            self.run()
        except RunEnded as ended:
            state, reason = ended.state, ended.reason
        except Exception as exc:  # noqa: BLE001 - a broken run must not take the node down
            log.exception("%s run %s crashed", self.node.kind, self.run_id)
            state, reason = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            for h in self._handles:
                try:
                    h.close()
                except Exception:  # noqa: BLE001
                    pass
            try:
                self.cleanup()
            except Exception:  # noqa: BLE001
                log.exception("cleanup of run %s failed", self.run_id)
        self.state, self.reason = state, reason
        log.log(logging.INFO if state == "completed" else logging.WARNING,
                "%s run %s %s%s", self.node.kind, self.run_id, state,
                f": {reason}" if reason else "")
        try:
            self.publish_status()
        except Exception:  # noqa: BLE001 - e.g. the bus closed during shutdown
            pass

    def status(self) -> Status:
        return Status(run_id=self.run_id, node_id=self.node.node_id, node_kind=self.node.kind,
                      state=self.state, episode=self.episode,
                      episodes_total=self.request.episodes, step=self.step,
                      metrics=_finite_metrics(self.metrics), counters=dict(self.counters),
                      reason=self.reason, wall_time_s=time.monotonic() - self.created,
                      assignment_id=self.assignment_id)


class RunNode:
    """A long-running sim or agent node: control queryable, liveliness token, runs.

    Subclasses set ``kind`` and implement :meth:`create_worker`. Up to ``max_runs`` runs
    are active at once; each has its own :class:`RunWorker`.
    """

    kind: str = "sim"

    def __init__(self, bus: Bus, node_id: str, data_dir: Any, *, max_runs: int = 1,
                 status_period_s: float = STATUS_PERIOD_S, health_file: str | None = None,
                 host: str | None = None, pair: str | None = None,
                 before_start: Callable[[RunRequest], None] | None = None):
        """``host`` / ``pair``: labels given in ping replies (the controller pairs a sim
        with an agent of the same host, its own pair first); ``before_start(request)``
        runs before a run's worker is built, outside the node's lock (e.g. fetching the
        checkpoints of a resumed run from the gateway, ``shipping.fetch_run``)."""
        if isinstance(max_runs, bool) or int(max_runs) != max_runs or max_runs < 1:
            raise ValueError(f"max_runs must be an integer >= 1, got {max_runs!r}")
        self.bus = bus
        self.node_id = validate_id(node_id, "node_id")
        self.data_dir = data_dir
        self.max_runs = int(max_runs)
        self.status_period_s = status_period_s
        self.health_file = health_file
        self.labels = {k: validate_id(v, k) for k, v in (("host", host), ("pair", pair))
                       if v is not None}
        self.before_start = before_start
        self._lock = threading.RLock()
        self.runs: dict[str, RunWorker] = {}
        self._handles: list[Handle] = []
        self._stopped = threading.Event()
        self._heartbeat = threading.Thread(target=self._beat, daemon=True,
                                           name=f"{self.kind} node heartbeat")

    # -- to implement ------------------------------------------------------------------
    def create_worker(self, run_id: str, assignment_id: str, request: RunRequest,
                      payload: dict[str, Any]) -> RunWorker:
        """Build (not start) the worker; raise ValueError with a reason to refuse."""
        raise NotImplementedError  # pragma: no cover

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Declare the control queryable, then the liveliness token (in that order: a
        visible token promises a declared queryable)."""
        self._handles.append(self.bus.declare_queryable(
            topics.control_node(self.kind, self.node_id), self._on_query))
        self._handles.append(self.bus.declare_token(topics.node_token(self.kind, self.node_id)))
        self._heartbeat.start()
        log.info("%s node %s up (max %d runs)", self.kind, self.node_id, self.max_runs)

    def shutdown(self, reason: str = "node shutting down", timeout_s: float = 10.0) -> None:
        """Stop every active run (state ``stopped``), wait for them, undeclare."""
        self._stopped.set()
        with self._lock:
            workers = list(self.runs.values())
        for w in workers:
            if w.thread.is_alive():  # active, or finished but still answering re-requests
                w.stop(reason)
        deadline = time.monotonic() + timeout_s
        for w in workers:
            w.join(max(deadline - time.monotonic(), 0.1))
        for h in reversed(self._handles):
            try:
                h.close()
            except Exception:  # noqa: BLE001
                pass
        self._handles.clear()

    def active_runs(self) -> list[RunWorker]:
        with self._lock:
            return [w for w in self.runs.values() if w.active]

    def _beat(self) -> None:
        while not self._stopped.wait(self.status_period_s):
            for w in self.active_runs():
                try:
                    self.publish_status(w)
                except Exception:  # noqa: BLE001
                    log.debug("status of %s not published", w.run_id, exc_info=True)
            if self.health_file:
                try:
                    with open(self.health_file, "w") as f:
                        f.write(f"{time.time():.0f}\n")
                except OSError:
                    pass

    def publish_status(self, worker: RunWorker) -> None:
        self.bus.publish(topics.status(worker.run_id), encode_json(worker.status()),
                         reliable_block=True)

    # -- control -----------------------------------------------------------------------
    def _reply(self, command: str, ok: bool, run_id: str | None = None,
               reason: str | None = None, payload: dict[str, Any] | None = None) -> bytes:
        with self._lock:
            runs = {rid: w.state for rid, w in self.runs.items()}
        return encode_json(ControlReply(node_id=self.node_id, node_kind=self.kind,
                                        command=command, ok=ok, run_id=run_id, reason=reason,
                                        max_runs=self.max_runs, runs=runs,
                                        payload=payload or {}))

    def _on_query(self, _key: str, payload: bytes) -> bytes:
        try:
            msg = decode_json(payload, Control)
        except MessageError as exc:
            return self._reply("ping", False, reason=f"bad control message: {exc}")
        if msg.command == "ping":
            return self._reply("ping", True, payload=dict(self.labels))
        if msg.command == "describe_run":
            return self._describe_run(msg)
        if self._stopped.is_set():
            return self._reply(msg.command, False, msg.run_id, "node is shutting down",
                               {"busy": True})
        if msg.command == "stop_run":
            return self._stop_run(msg)
        return self._start_run(msg)

    def _stop_run(self, msg: Control) -> bytes:
        with self._lock:
            w = self.runs.get(msg.run_id)
        wanted = msg.payload.get("assignment_id")
        if w is None or not w.active or (wanted is not None and wanted != w.assignment_id):
            return self._reply("stop_run", False, msg.run_id, "run not active on this node")
        reason = msg.payload.get("reason")
        w.stop(reason if isinstance(reason, str) else "stopped by request")
        return self._reply("stop_run", True, msg.run_id)

    def _describe_run(self, msg: Control) -> bytes:
        """What this node knows of one of its runs (active or among the finished ones it
        keeps): how it was started, which attempt, with which peer, how far it is. Lets
        a gateway that did not start the run (or restarted) show it."""
        with self._lock:
            w = self.runs.get(msg.run_id)
        if w is None:
            return self._reply("describe_run", False, msg.run_id, "run not known to this node")
        return self._reply("describe_run", True, msg.run_id, payload={
            "request": w.request.model_dump(mode="json"), "assignment_id": w.assignment_id,
            "peer": w.peer_id, "state": w.state, "episode": w.episode})

    def _start_run(self, msg: Control) -> bytes:
        run_id = msg.run_id
        try:
            request = RunRequest.model_validate(msg.payload.get("request"))
            assignment_id = validate_id(msg.payload.get("assignment_id"), "assignment_id")
            validate_id(msg.payload.get("peer"), "peer")
        except (ValidationError, ValueError) as exc:
            return self._reply("start_run", False, run_id, f"bad start_run payload: {exc}")
        if request.run_id != run_id:
            return self._reply("start_run", False, run_id,
                               f"request.run_id {request.run_id!r} != run_id {run_id!r}")
        if self.before_start is not None:
            try:
                self.before_start(request)
            except Exception as exc:  # noqa: BLE001 - refused with the reason
                log.warning("run %s: before_start failed: %s", run_id, exc)
                return self._reply("start_run", False, run_id, f"cannot prepare run: {exc}")
        with self._lock:
            existing = self.runs.get(run_id)
            if existing is not None and existing.active:
                if existing.assignment_id == assignment_id:  # a retried query: same answer
                    return self._reply("start_run", True, run_id,
                                       payload=existing.reply_payload)
                return self._reply("start_run", False, run_id,
                                   f"run {run_id} is already active on this node")
            if len(self.active_runs()) >= self.max_runs:
                return self._reply("start_run", False, run_id,
                                   f"node busy ({self.max_runs} run(s) active)", {"busy": True})
            try:
                worker = self.create_worker(run_id, assignment_id, request, msg.payload)
            except (ValueError, OSError) as exc:
                return self._reply("start_run", False, run_id, str(exc))
            if existing is not None:  # a finished attempt of this run: let it go
                existing.stop("replaced by a new start_run")
                self.runs.pop(run_id, None)
            self.runs[run_id] = worker
            finished = [r for r, w in self.runs.items() if not w.active]
            for r in finished[:-_FINISHED_KEPT] if len(finished) > _FINISHED_KEPT else []:
                del self.runs[r]
            worker.start()
        log.info("%s node %s took run %s (assignment %s, peer %s)", self.kind, self.node_id,
                 run_id, assignment_id, worker.peer_id)
        return self._reply("start_run", True, run_id, payload=worker.reply_payload)


def node_id_for(kind: str, configured: str | None) -> str:
    """The configured node id, or ``{kind}-{8 hex}`` (unique per process)."""
    return configured if configured else f"{kind}-{secrets.token_hex(4)}"


def write_json_atomic(path: Any, data: Any) -> None:
    """Write JSON to ``path`` through a temporary file and ``os.replace``."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def node_options(kind: str, argv: list[str] | None = None):
    """The command line and ``UAVRIS_*`` settings of a node, checked: returns
    ``(args, settings, node_id, max_runs)``; a bad value exits with status 2 and a
    message that names it."""
    import argparse

    from .settings import Settings

    parser = argparse.ArgumentParser(prog=f"uavris {kind}",
                                     description=f"Run a {kind} node (settings: UAVRIS_* "
                                                 f"environment variables).")
    parser.add_argument("--node-id", help="node id (default: UAVRIS_NODE_ID or a random one)")
    parser.add_argument("--max-runs", type=int, default=None,
                        help="runs served at once (default: UAVRIS_MAX_RUNS or 1)")
    parser.add_argument("--health-file", help="file touched every second while healthy")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="stop when the parent process goes away (used by uavris up)")
    args = parser.parse_args(argv)
    try:
        settings = Settings()
    except ValueError as exc:  # pydantic's ValidationError names the UAVRIS_ setting
        parser.error(f"bad UAVRIS_* setting: {exc}")
    max_runs = settings.max_runs if args.max_runs is None else args.max_runs
    try:
        node_id = validate_id(node_id_for(kind, args.node_id or settings.node_id), "node_id")
        if max_runs < 1:
            raise ValueError(f"--max-runs must be >= 1, got {max_runs}")
    except ValueError as exc:
        parser.error(str(exc))
    return args, settings, node_id, max_runs


def serve_node(node_cls: type[RunNode], argv: list[str] | None = None) -> int:
    """Shared main of the sim and agent nodes: settings from UAVRIS_*, run until
    SIGTERM/SIGINT, then stop the runs cleanly."""
    import signal

    kind = node_cls.kind
    args, settings, node_id, max_runs = node_options(kind, argv)
    logging.basicConfig(level=settings.log_level,
                        format=f"%(asctime)s {kind} %(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    parent = os.getppid()
    if args.exit_with_parent:
        from .parent import die_with_parent

        die_with_parent(parent)  # SIGTERM from the kernel when the launcher dies
    keep_freed_memory()  # before the session's threads: see uavris_common.memory
    bus = open_bus(settings)
    try:
        fetch = None
        if settings.ship:
            from .shipping import Shipper

            shipper = Shipper(bus, settings.data_dir, kind, node_id)
            fetch = shipper.fetch_for
        node = node_cls(bus, node_id, settings.data_dir, max_runs=max_runs,
                        health_file=args.health_file, host=settings.host,
                        pair=settings.pair, before_start=fetch)
        if settings.ship:
            shipper.attach(node)
        node.start()
        while not stop.wait(0.5):
            if args.exit_with_parent and os.getppid() != parent:
                log.warning("parent process gone: stopping")
                break
        log.info("%s node %s stopping", kind, node_id)
        node.shutdown("node shutting down")
        if settings.ship:
            shipper.close()
    finally:
        bus.close()
    return 0
