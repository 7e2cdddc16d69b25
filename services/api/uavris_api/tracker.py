"""Turn what the nodes say (Status, liveliness) into stored run state.

Rules (docs/protocol.md, ``RunController.outcome``):

* ``failed`` / ``stopped`` from either node ends the run at once, with the node's reason;
* ``completed`` needs both the sim and the agent (each node's last state is stored, so
  this also holds across a gateway restart);
* ``queued`` / ``running`` from a node means the run lives on that node: ``running``;
* progress is ``metrics["episodes_done"]`` (both nodes report it), and each node's
  metrics of a finished episode are merged into that episode's row;
* a node whose liveliness token disappears fails the runs it carries;
* with a ``requeue`` policy (the gateway's fleet: ``fleet.Requeue``), a run that ends
  because a node was lost goes back to the queue instead of failing, and the Status of
  its superseded attempt is ignored from then on (``on_stale`` hears of one that is
  still running, e.g. on a host whose link came back);
* a Status of a run the store does not know, or of an attempt other than the stored
  one while that attempt is active (a resume started elsewhere), is *foreign*: it is
  kept, and ``on_foreign(msg)`` asks for the run to be adopted or reopened once a node
  has confirmed it (``dispatch.Dispatcher``); :meth:`replay` then applies what was kept.

Terminal runs never change again (the store refuses), so late or repeated Status
messages are harmless. Work is done on one thread of the tracker: the callers (the
RunController's dispatcher thread) only enqueue.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from uavris_common.messages import Status

from .store import TERMINAL, RunRecord, RunUpdate, Store

log = logging.getLogger(__name__)

OnChange = Callable[[RunRecord], None]


@dataclass
class NodeSeen:
    kind: str
    node_id: str
    alive: bool
    state: str | None = None
    run_id: str | None = None
    seen_at: float = 0.0


class RunTracker:
    def __init__(self, store: Store, on_change: OnChange | None = None,
                 on_foreign: Callable[[Status], None] | None = None, *,
                 requeue: Callable[[RunRecord, str], RunRecord | None] | None = None,
                 superseded: Callable[[str, str], bool] | None = None,
                 on_stale: Callable[[Status], None] | None = None):
        self.store = store
        self.on_change = on_change
        self.on_foreign = on_foreign
        self.requeue = requeue
        self.superseded = superseded
        self.on_stale = on_stale
        self._foreign: dict[str, dict[str, Status]] = {}  # run -> node kind -> last Status
        self._nodes: dict[tuple[str, str], NodeSeen] = {}
        self._nodes_lock = threading.Lock()
        self._recorded: dict[tuple[str, str], int] = {}  # (run, kind) -> last episode row
        self._queue: queue.Queue = queue.Queue(maxsize=100_000)
        self._idle_listeners: list[Callable[[], None]] = []
        self._thread = threading.Thread(target=self._work, name="run-tracker", daemon=True)
        self._thread.start()

    # -- input (any thread) ------------------------------------------------------------

    def on_status(self, msg: Status) -> None:
        with self._nodes_lock:
            key = (msg.node_kind, msg.node_id)
            seen = self._nodes.get(key) or NodeSeen(msg.node_kind, msg.node_id, True)
            seen.state, seen.run_id, seen.seen_at = msg.state, msg.run_id, time.time()
            self._nodes[key] = seen
        self._queue.put(("status", msg))

    def on_node(self, kind: str, node_id: str, alive: bool) -> None:
        with self._nodes_lock:
            seen = self._nodes.get((kind, node_id)) or NodeSeen(kind, node_id, alive)
            seen.alive = alive
            self._nodes[(kind, node_id)] = seen
        self._queue.put(("node", kind, node_id, alive))

    def add_idle_listener(self, fn: Callable[[], None]) -> None:
        """``fn()`` (on the tracker thread) whenever a node may have become free."""
        self._idle_listeners.append(fn)

    def nodes(self) -> list[NodeSeen]:
        with self._nodes_lock:
            return sorted((NodeSeen(**vars(n)) for n in self._nodes.values() if n.alive),
                          key=lambda n: (n.kind, n.node_id))

    def is_alive(self, kind: str, node_id: str) -> bool:
        with self._nodes_lock:
            seen = self._nodes.get((kind, node_id))
            return seen is not None and seen.alive

    def drain(self, timeout: float = 5.0) -> None:
        """Wait until everything enqueued so far is applied (tests)."""
        done = threading.Event()
        self._queue.put(("call", done.set))
        if not done.wait(timeout):
            raise TimeoutError("run tracker did not drain")

    def close(self) -> None:
        self._queue.put(("stop",))
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)

    # -- work (tracker thread) -----------------------------------------------------------

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item[0] == "stop":
                    return
                if item[0] == "status":
                    self._apply_status(item[1])
                elif item[0] == "node":
                    self._apply_node(*item[1:])
                elif item[0] == "call":
                    item[1]()
            except Exception:  # noqa: BLE001 - one bad message must not stop tracking
                log.exception("run tracker failed on %r", item[0])

    def _changed(self, run: RunRecord | None) -> None:
        if run is not None and self.on_change is not None:
            self.on_change(run)
        if run is not None and run.terminal:
            self._wake_dispatch()

    def _wake_dispatch(self) -> None:
        for fn in self._idle_listeners:
            try:
                fn()
            except Exception:  # noqa: BLE001
                log.exception("idle listener failed")

    def _apply_status(self, msg: Status) -> None:
        if msg.state in TERMINAL or msg.state == "idle":
            self._wake_dispatch()  # that node may take a queued run now
        run = self.store.get_run(msg.run_id)
        if run is not None and msg.assignment_id and self.superseded is not None \
                and self.superseded(run.id, msg.assignment_id):
            if msg.state in ("queued", "running") and self.on_stale is not None:
                self.on_stale(msg)
            return  # an attempt that was requeued: the run lives on elsewhere
        other_attempt = run is not None and bool(run.assignment_id and msg.assignment_id
                                                 and msg.assignment_id != run.assignment_id)
        if run is None or (other_attempt and msg.state in ("queued", "running")):
            self._keep_foreign(msg)
            return
        if run.terminal or other_attempt:
            return  # finished, or from an earlier attempt of this run id
        if run.status == "queued" and msg.state in ("failed", "stopped") \
                and self.requeue is not None:
            # An attempt the dispatcher rolled back (the sim did not take it after the
            # agent had): the run stays queued. A real end of a started attempt is also
            # in the node's ping reply, which reconciliation applies once it is running.
            return
        kind = msg.node_kind
        upd = RunUpdate(**{f"{kind}_state": msg.state})
        if kind == "sim" and run.sim_node is None:
            upd.sim_node = msg.node_id
        if kind == "agent" and run.agent_node is None:
            upd.agent_node = msg.node_id
        if msg.metrics:
            upd.metrics = msg.metrics
        done = msg.metrics.get("episodes_done")
        if done is not None and 0 < done <= run.episodes and float(done).is_integer():
            upd.episode = int(done)
            if self._recorded.get((run.id, kind)) != int(done):
                self.store.record_episode(run.id, int(done) - 1, msg.metrics)
                self._recorded[(run.id, kind)] = int(done)
        if msg.state in ("failed", "stopped"):
            reason = f"{kind} node {msg.node_id}: {msg.reason or msg.state}"
            if self._requeued(run, reason):
                return
            upd.status = msg.state
            upd.reason = reason
        elif msg.state == "completed":
            other = run.agent_state if kind == "sim" else run.sim_state
            if other == "completed":
                upd.status = "completed"
                upd.episode = run.episodes
        elif msg.state in ("queued", "running"):
            upd.status = "running"
            if run.started_at is None:
                upd.started_at = time.time()
        after = self.store.update_run(run.id, upd)
        if after is not None and after.updated_at != run.updated_at:
            self._changed(after)

    def _keep_foreign(self, msg: Status) -> None:
        kept = self._foreign.setdefault(msg.run_id, {})
        kept[msg.node_kind] = msg
        if len(self._foreign) > 256:  # runs nobody adopts (a node of another gateway...)
            self._foreign.pop(next(iter(self._foreign)))
        if self.on_foreign is not None:
            try:
                self.on_foreign(msg)
            except Exception:  # noqa: BLE001
                log.exception("on_foreign failed")

    def replay(self, run_id: str) -> None:
        """Apply the kept foreign Status of ``run_id`` (tracker thread, after the run was
        adopted or reopened with the attempt they belong to)."""
        for msg in self._foreign.pop(run_id, {}).values():
            self._apply_status(msg)

    def _apply_node(self, kind: str, node_id: str, alive: bool) -> None:
        if alive:
            self._wake_dispatch()
            return
        self.fail_runs_of(kind, node_id, f"{kind} node {node_id} lost (liveliness token gone)")

    def fail_runs_of(self, kind: str, node_id: str, reason: str) -> None:
        """Fail (or requeue) every active run assigned to that node (tracker thread or
        tests)."""
        for run in self.store.runs_with_status("running", "queued"):
            if (kind == "sim" and run.sim_node == node_id) or \
                    (kind == "agent" and run.agent_node == node_id):
                if getattr(run, f"{kind}_state") == "completed":
                    continue  # it had finished its part: the peer's Status ends the run
                if self._requeued(run, reason):
                    continue
                self._changed(self.store.update_run(
                    run.id, RunUpdate(status="failed", reason=reason)))

    def _requeued(self, run: RunRecord, reason: str) -> bool:
        """Whether the requeue policy put ``run`` back in the queue (tracker thread)."""
        if self.requeue is None or run.status != "running":
            return False
        after = self.requeue(run, reason)
        if after is None:
            return False
        log.warning("run %s requeued: %s", run.id, reason)
        self._changed(after)
        self._wake_dispatch()
        return True

    def submit(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the tracker thread (keeps store updates in one order)."""
        self._queue.put(("call", fn))
