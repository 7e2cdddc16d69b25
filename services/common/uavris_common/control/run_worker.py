"""Node side of run control: ``RunWorker``, one run on one node (its thread, inbox,
state and counters), and ``RunEnded``, which ends it."""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from .. import topics
from ..bus import Handle
from ..messages import Status
from ..topics import validate_id
from .protocol import ACTIVE_STATES, PEER_APPEAR_TIMEOUT_S, RunRequest

if TYPE_CHECKING:
    from .run_node import RunNode

log = logging.getLogger(__package__)  # "uavris_common.control", as before the split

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
        # a running node's latest one-line note (the disk guard pausing or resuming
        # episode logs), sent as Status.reason while the run is active
        self.notice: str | None = None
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
                      reason=self.notice if self.reason is None and self.active
                      else self.reason,
                      wall_time_s=time.monotonic() - self.created,
                      assignment_id=self.assignment_id)
