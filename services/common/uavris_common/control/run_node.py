"""Node side of run control: ``RunNode``, the base of the sim and agent nodes (control
queryable, liveliness token, Status heartbeat, up to ``max_runs`` RunWorkers)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from .. import topics
from ..bus import Bus, Handle
from ..messages import Control, ControlReply, MessageError, decode_json, encode_json
from ..topics import validate_id
from .protocol import STATUS_PERIOD_S, RunRequest
from .run_worker import RunWorker

log = logging.getLogger(__package__)  # "uavris_common.control", as before the split

_FINISHED_KEPT = 16  # finished runs a node still reports in ping replies (and keeps in memory)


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
    def configure(self, settings: Any) -> None:
        """Take what this kind of node reads from ``UAVRIS_*`` settings (``serve_node``
        calls it before ``start``); nothing by default."""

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
