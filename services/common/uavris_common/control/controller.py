"""Client side of run control (``RunController``): discover nodes, start/stop runs,
watch their Status and Telemetry. Used by ``uavris run`` / ``uavris up`` and the gateway."""

from __future__ import annotations

import itertools
import logging
import queue
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any

from .. import topics
from ..bus import Bus, Handle
from ..messages import (
    Control,
    ControlReply,
    MessageError,
    Status,
    Telemetry,
    decode_json,
    encode_json,
)
from ..topics import validate_id
from .pairing import node_label, pair_agents
from .protocol import (
    CONTROL_ATTEMPTS,
    CONTROL_TIMEOUT_S,
    FINAL_STATES,
    NODE_KINDS,
    PING_TIMEOUT_S,
    RETRY_PAUSE_S,
    Assignment,
    NoIdleNodes,
    RunOutcome,
    RunRequest,
    RunStartError,
    new_run_id,
)

log = logging.getLogger(__package__)  # "uavris_common.control", as before the split


def _new_assignment_id() -> str:
    return f"a{secrets.token_hex(6)}"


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
