"""Pub/sub and liveliness behind a small :class:`Bus` protocol.

* :class:`ZenohBus` - the real thing (zenoh-python 1.x).
* :class:`InMemoryBus` - same semantics in one process, for unit tests; buses that
  share an :class:`InMemoryNetwork` see each other like two zenoh sessions.

Callbacks: ``callback(key: str, payload: bytes)`` for samples and
``on_change(key: str, alive: bool)`` for liveliness. With zenoh they run on a zenoh
thread: they must return quickly and must not block, wait for another message or
call back into the bus synchronously in a way that waits (that stalls the session
and can deadlock a lockstep loop). Hand the data to your own thread instead, e.g.
with :class:`QueueSubscription`. Exceptions raised by callbacks are logged and dropped.

Congestion control: ``publish(..., reliable_block=True)`` (State, Action, Control)
blocks the publisher when the transmit queue is full instead of dropping - a dropped
action would deadlock the lockstep loop. ``reliable_block=False`` (Telemetry) drops.

Hot path: :func:`publisher_for` returns a ``put(payload)`` callable bound to one key
(the key is checked once, the zenoh publisher declared once), for the lockstep State
and Action. With ``express=True`` zenoh sends the message at once instead of batching
it (lower latency for one message in flight, lower throughput for floods).

Request/reply (run control): ``declare_queryable(key, handler)`` answers queries on a
concrete key with ``handler(key, payload) -> bytes | None``, called on a worker thread
owned by the bus (not the transport thread), so a handler may publish, subscribe and
take its time; ``query(key_expr, payload, timeout_s)`` returns the ``(key, payload)``
replies of every matching queryable. A query reaches only queryables whose declaration
has already arrived: an empty answer right after a peer appeared means "ask again".
"""

from __future__ import annotations

import itertools
import json
import logging
import queue
import threading
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import zenoh

from .settings import Settings, zenoh_config

log = logging.getLogger(__name__)

SampleCallback = Callable[[str, bytes], None]
TokenCallback = Callable[[str, bool], None]
QueryHandler = Callable[[str, bytes], "bytes | None"]
Put = Callable[[bytes], None]


@runtime_checkable
class Handle(Protocol):
    """Something declared on a bus (subscription, token, token watcher)."""

    def close(self) -> None: ...


@runtime_checkable
class Bus(Protocol):
    def publish(self, key: str, payload: bytes, *, reliable_block: bool) -> None:
        """Send ``payload`` on the concrete ``key`` (no wildcards)."""

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        """Call ``callback(key, payload)`` for every sample matching ``key_expr``."""

    def declare_token(self, key: str) -> Handle:
        """Declare a liveliness token, alive until ``close()`` of the handle or the bus."""

    def watch_tokens(self, key_expr: str, on_change: TokenCallback, *,
                     history: bool = True) -> Handle:
        """``on_change(key, True)`` when a matching token appears, ``(key, False)`` when it
        goes (undeclared, or its session closed or was lost); with ``history`` the tokens
        alive now are reported first."""

    def declare_queryable(self, key: str, handler: QueryHandler) -> Handle:
        """Answer queries matching the concrete ``key``: ``handler(key, payload)`` returns
        the reply payload (None: no reply). Runs on a bus worker thread, one query at a time."""

    def query(self, key_expr: str, payload: bytes, *,
              timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        """Send ``payload`` to every queryable matching ``key_expr``; their replies as
        ``(key, payload)``, after all answered or ``timeout_s`` passed (empty at once when
        no queryable is known)."""

    def close(self) -> None:
        """Undeclare everything declared through this bus and disconnect. Idempotent."""


def publisher_for(bus: Bus, key: str, *, reliable_block: bool, express: bool = False) -> Put:
    """A ``put(payload)`` callable publishing on the concrete ``key`` of ``bus``.

    Uses ``bus.publisher(...)`` when the bus has one (:class:`ZenohBus`,
    :class:`InMemoryBus`: key checked once, no per-call lookups), else wraps ``publish``.
    """
    make = getattr(bus, "publisher", None)
    if make is not None:
        return make(key, reliable_block=reliable_block, express=express)
    check_key(key, wildcards=False)

    def put(payload: bytes) -> None:
        bus.publish(key, payload, reliable_block=reliable_block)
    return put


# --- key expressions -------------------------------------------------------------------


def check_key(key: str, *, wildcards: bool) -> str:
    """Validate a key (``wildcards=False``) or key expression; ValueError if malformed.

    Accepted: non-empty ``/``-separated chunks without ``? # $``; with wildcards a chunk
    may be exactly ``*`` or ``**`` (the subset of zenoh key expressions we use).
    """
    if not isinstance(key, str) or not key:
        raise ValueError(f"key must be a non-empty string, got {key!r}")
    for chunk in key.split("/"):
        if not chunk:
            raise ValueError(f"key {key!r} has an empty chunk (leading, trailing or '//')")
        if any(c in chunk for c in "?#$"):
            raise ValueError(f"key {key!r}: characters '?', '#', '$' are not allowed")
        if "*" in chunk and not (wildcards and chunk in ("*", "**")):
            what = "a wildcard chunk must be exactly '*' or '**'" if wildcards \
                else "a concrete key cannot contain '*'"
            raise ValueError(f"key {key!r}: {what}")
    return key


def key_matches(key_expr: str, key: str) -> bool:
    """Whether concrete ``key`` is matched by ``key_expr`` (``*`` = one chunk, ``**`` = any)."""
    pattern, chunks = key_expr.split("/"), key.split("/")

    # Iterative two-pointer match with backtracking on the last '**' (like glob matching).
    p = k = 0
    star_p, star_k = -1, 0
    while k < len(chunks):
        if p < len(pattern) and pattern[p] == "**":
            star_p, star_k = p, k
            p += 1
        elif p < len(pattern) and (pattern[p] == "*" or pattern[p] == chunks[k]):
            p += 1
            k += 1
        elif star_p >= 0:
            star_k += 1
            p, k = star_p + 1, star_k
        else:
            return False
    while p < len(pattern) and pattern[p] == "**":
        p += 1
    return p == len(pattern)


# --- handles ---------------------------------------------------------------------------


class _Handle:
    """Idempotent close around a release function."""

    def __init__(self, release: Callable[[], None]):
        self._release: Callable[[], None] | None = release
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            release, self._release = self._release, None
        if release is not None:
            release()

    @property
    def closed(self) -> bool:
        return self._release is None

    def __enter__(self) -> _Handle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _safe_call(fn: Callable[..., None], *args: object) -> None:
    try:
        fn(*args)
    except Exception:  # noqa: BLE001 - a failing callback must not kill the transport thread
        log.exception("bus callback %r failed", fn)


def _answer(handler: QueryHandler, key: str, payload: bytes) -> bytes | None:
    """Run a query handler; a failure is logged and answered with no reply."""
    try:
        reply = handler(key, payload)
    except Exception:  # noqa: BLE001 - a failing handler must not kill the worker
        log.exception("query handler %r failed", handler)
        return None
    if reply is not None and not isinstance(reply, (bytes, bytearray, memoryview)):
        log.error("query handler %r returned %s, not bytes", handler, type(reply).__name__)
        return None
    return None if reply is None else bytes(reply)


class _QueryWorker:
    """One thread answering the queries of one queryable, in arrival order."""

    _STOP = object()

    def __init__(self, key: str, handler: QueryHandler):
        self.key = key
        self.handler = handler
        self.queue: queue.Queue = queue.Queue()
        self.thread = threading.Thread(target=self._run, name=f"queryable {key}", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            query = self.queue.get()
            if query is self._STOP:
                return
            try:
                with query:  # drop() on exit finalizes the query for the querier
                    payload = query.payload.to_bytes() if query.payload is not None else b""
                    reply = _answer(self.handler, str(query.key_expr), payload)
                    if reply is not None:
                        query.reply(self.key, reply)
            except Exception:  # noqa: BLE001 - e.g. the session closed meanwhile
                log.exception("answering a query on %s failed", self.key)

    def stop(self) -> None:
        self.queue.put(self._STOP)
        if threading.current_thread() is not self.thread:
            self.thread.join(timeout=5.0)


# --- zenoh -----------------------------------------------------------------------------


class ZenohBus:
    """:class:`Bus` over one zenoh session opened from ``Settings`` or a ``zenoh.Config``."""

    def __init__(self, config: Settings | zenoh.Config):
        cfg = zenoh_config(config) if isinstance(config, Settings) else config
        if not isinstance(cfg, zenoh.Config):
            raise TypeError(f"config must be Settings or zenoh.Config, got {type(config)!r}")
        self._session = zenoh.open(cfg)
        self._lock = threading.Lock()
        self._publishers: dict[tuple[str, bool, bool], zenoh.Publisher] = {}
        self._handles: set[_Handle] = set()
        self._closed = False

    @property
    def session(self) -> zenoh.Session:
        """The underlying session (for queryables and other zenoh features)."""
        return self._session

    def _publisher(self, key: str, reliable_block: bool, express: bool = False) -> zenoh.Publisher:
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            pub = self._publishers.get((key, reliable_block, express))
            if pub is None:
                pub = self._session.declare_publisher(
                    key,
                    congestion_control=(zenoh.CongestionControl.BLOCK if reliable_block
                                        else zenoh.CongestionControl.DROP),
                    reliability=zenoh.Reliability.RELIABLE,
                    express=express,
                )
                self._publishers[(key, reliable_block, express)] = pub
            return pub

    def publish(self, key: str, payload: bytes, *, reliable_block: bool) -> None:
        check_key(key, wildcards=False)
        self._publisher(key, reliable_block).put(payload)

    def publisher(self, key: str, *, reliable_block: bool, express: bool = False) -> Put:
        """``put(payload)`` on ``key`` through one declared publisher (see
        :func:`publisher_for`); raises RuntimeError once the bus is closed."""
        check_key(key, wildcards=False)
        pub = self._publisher(key, reliable_block, express)
        raw_put = pub.put

        def put(payload: bytes) -> None:
            if self._closed:
                raise RuntimeError("bus is closed")
            raw_put(payload)
        return put

    def _register(self, entity: object, undeclare: Callable[[], None]) -> _Handle:
        def release() -> None:
            with self._lock:
                self._handles.discard(handle)
            try:
                undeclare()
            except zenoh.ZError:
                pass  # already undeclared, e.g. by session close
        handle = _Handle(release)
        handle.entity = entity  # keep the zenoh object referenced: dropping it undeclares
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            self._handles.add(handle)
        return handle

    def subscribe(self, key_expr: str, callback: SampleCallback) -> _Handle:
        check_key(key_expr, wildcards=True)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                _safe_call(callback, str(sample.key_expr), sample.payload.to_bytes())

        sub = self._session.declare_subscriber(key_expr, on_sample)
        return self._register(sub, sub.undeclare)

    def declare_token(self, key: str) -> _Handle:
        check_key(key, wildcards=False)
        token = self._session.liveliness().declare_token(key)
        return self._register(token, token.undeclare)

    def watch_tokens(self, key_expr: str, on_change: TokenCallback, *,
                     history: bool = True) -> _Handle:
        check_key(key_expr, wildcards=True)

        def on_sample(sample: zenoh.Sample) -> None:
            _safe_call(on_change, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self._session.liveliness().declare_subscriber(key_expr, on_sample, history=history)
        return self._register(sub, sub.undeclare)

    def declare_queryable(self, key: str, handler: QueryHandler) -> _Handle:
        check_key(key, wildcards=False)
        worker = _QueryWorker(key, handler)
        try:
            # The zenoh callback only enqueues: the handler runs on the worker thread.
            queryable = self._session.declare_queryable(key, worker.queue.put)
        except BaseException:
            worker.stop()
            raise

        def undeclare() -> None:
            try:
                queryable.undeclare()
            finally:
                worker.stop()
        return self._register(queryable, undeclare)

    def query(self, key_expr: str, payload: bytes, *,
              timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        check_key(key_expr, wildcards=True)
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
        replies = self._session.get(
            key_expr, payload=bytes(payload), timeout=float(timeout_s),
            target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)
        out: list[tuple[str, bytes]] = []
        for reply in replies:  # ends when every queryable answered or at the timeout
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
            else:
                log.warning("query %s: error reply %r", key_expr,
                            reply.err.payload.to_bytes()[:200])
        return out

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles = list(self._handles)
            publishers = list(self._publishers.values())
            self._publishers.clear()
        for handle in handles:
            handle.close()
        for pub in publishers:
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass
        self._session.close()

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def router_config(endpoint: str = "tcp/127.0.0.1:7447",
                  connect: list[str] | tuple[str, ...] = ()) -> zenoh.Config:
    """Config of a router session listening on ``endpoint`` (multicast scouting off) and
    connecting to the routers at ``connect`` (a mesh across hosts: docs/fleet.md)."""
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("scouting/multicast/enabled", "false")
    # Measured: a router waits scouting/delay (500 ms by default) while opening even with
    # multicast off; there is nothing to scout for, so do not wait.
    config.insert_json5("scouting/delay", "0")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


def open_router(endpoint: str = "tcp/127.0.0.1:7447",
                connect: list[str] | tuple[str, ...] = ()) -> zenoh.Session:
    """Open a zenoh session in router mode listening on ``endpoint``.

    Stands in for ``zenohd`` (not on PyPI): it routes between client sessions, without
    REST or storage plugins. Keep the returned session referenced and ``close()`` it.
    """
    return zenoh.open(router_config(endpoint, connect))


# --- in memory -------------------------------------------------------------------------


class InMemoryNetwork:
    """What several :class:`InMemoryBus` instances share, like a zenoh network.

    ``threaded=False`` (default) delivers synchronously in the publisher's thread, after
    releasing the network lock, so tests are deterministic; ``threaded=True`` delivers
    from one background thread in publish order, like zenoh's receive thread.
    """

    def __init__(self, *, threaded: bool = False):
        self._lock = threading.RLock()
        self._ids = itertools.count()
        self._subs: dict[int, tuple[str, SampleCallback, InMemoryBus]] = {}
        self._watchers: dict[int, tuple[str, TokenCallback, InMemoryBus]] = {}
        self._tokens: dict[int, tuple[str, InMemoryBus]] = {}
        self._queryables: dict[int, tuple[str, QueryHandler, InMemoryBus]] = {}
        self._queue: queue.Queue | None = None
        if threaded:
            self._queue = queue.Queue()
            threading.Thread(target=self._pump, name="inmemory-bus", daemon=True).start()

    def _pump(self) -> None:
        assert self._queue is not None
        while True:
            fn, args = self._queue.get()
            _safe_call(fn, *args)

    def _deliver(self, calls: list[tuple[Callable[..., None], tuple]]) -> None:
        for fn, args in calls:
            if self._queue is not None:
                self._queue.put((fn, args))
            else:
                _safe_call(fn, *args)

    def drain(self, timeout: float = 5.0) -> None:
        """Wait until the delivery thread has handled everything queued so far."""
        if self._queue is None:
            return
        done = threading.Event()
        self._queue.put((done.set, ()))
        if not done.wait(timeout):
            raise TimeoutError("in-memory delivery did not drain")

    # Called by InMemoryBus ---------------------------------------------------------------

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            calls = [(cb, (key, payload)) for expr, cb, _ in self._subs.values()
                     if key_matches(expr, key)]
        self._deliver(calls)

    def add_sub(self, expr: str, cb: SampleCallback, bus: InMemoryBus) -> int:
        with self._lock:
            sid = next(self._ids)
            self._subs[sid] = (expr, cb, bus)
            return sid

    def remove_sub(self, sid: int) -> None:
        with self._lock:
            self._subs.pop(sid, None)

    def add_token(self, key: str, bus: InMemoryBus) -> int:
        with self._lock:
            tid = next(self._ids)
            self._tokens[tid] = (key, bus)
            calls = [(cb, (key, True)) for expr, cb, _ in self._watchers.values()
                     if key_matches(expr, key)]
        self._deliver(calls)
        return tid

    def remove_token(self, tid: int) -> None:
        with self._lock:
            entry = self._tokens.pop(tid, None)
            if entry is None:
                return
            calls = [(cb, (entry[0], False)) for expr, cb, _ in self._watchers.values()
                     if key_matches(expr, entry[0])]
        self._deliver(calls)

    def add_watcher(self, expr: str, cb: TokenCallback, bus: InMemoryBus, history: bool) -> int:
        with self._lock:
            wid = next(self._ids)
            self._watchers[wid] = (expr, cb, bus)
            calls = [(cb, (key, True)) for key, _ in self._tokens.values()
                     if key_matches(expr, key)] if history else []
        self._deliver(calls)
        return wid

    def remove_watcher(self, wid: int) -> None:
        with self._lock:
            self._watchers.pop(wid, None)

    def add_queryable(self, key: str, handler: QueryHandler, bus: InMemoryBus) -> int:
        with self._lock:
            qid = next(self._ids)
            self._queryables[qid] = (key, handler, bus)
            return qid

    def remove_queryable(self, qid: int) -> None:
        with self._lock:
            self._queryables.pop(qid, None)

    def query(self, key_expr: str, payload: bytes) -> list[tuple[str, bytes]]:
        """Call every matching handler in the caller's thread (outside the lock)."""
        with self._lock:
            targets = [(key, handler) for key, handler, _ in self._queryables.values()
                       if key_matches(key_expr, key)]
        out = []
        for key, handler in targets:
            reply = _answer(handler, key_expr, payload)
            if reply is not None:
                out.append((key, reply))
        return out

    def alive_tokens(self) -> list[str]:
        """Keys of the tokens alive now (test helper)."""
        with self._lock:
            return sorted(key for key, _ in self._tokens.values())


class InMemoryBus:
    """:class:`Bus` inside one process; pass the same ``network`` to let buses see each other.

    Like zenoh: a bus receives its own publications, ``publish`` validates the key,
    closing a bus drops its subscriptions and then its tokens (watchers elsewhere see
    ``alive=False``). ``reliable_block`` is accepted and ignored (nothing is ever dropped).
    """

    def __init__(self, network: InMemoryNetwork | None = None):
        self.network = network if network is not None else InMemoryNetwork()
        self._lock = threading.Lock()
        self._handles: list[_Handle] = []
        self._closed = False

    def _track(self, release: Callable[[], None], *, is_token: bool = False) -> _Handle:
        def untrack_then_release() -> None:
            with self._lock:
                if handle in self._handles:
                    self._handles.remove(handle)
            release()
        handle = _Handle(untrack_then_release)
        handle.is_token = is_token
        with self._lock:
            self._handles.append(handle)
        return handle

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")

    def publish(self, key: str, payload: bytes, *, reliable_block: bool) -> None:
        self._check_open()
        check_key(key, wildcards=False)
        self.network.publish(key, bytes(payload))

    def publisher(self, key: str, *, reliable_block: bool, express: bool = False) -> Put:
        """``put(payload)`` on ``key`` (``reliable_block`` and ``express`` are ignored)."""
        self._check_open()
        check_key(key, wildcards=False)
        network = self.network

        def put(payload: bytes) -> None:
            self._check_open()
            network.publish(key, bytes(payload))
        return put

    def subscribe(self, key_expr: str, callback: SampleCallback) -> _Handle:
        self._check_open()
        check_key(key_expr, wildcards=True)
        sid = self.network.add_sub(key_expr, callback, self)
        return self._track(lambda: self.network.remove_sub(sid))

    def declare_token(self, key: str) -> _Handle:
        self._check_open()
        check_key(key, wildcards=False)
        tid = self.network.add_token(key, self)
        return self._track(lambda: self.network.remove_token(tid), is_token=True)

    def watch_tokens(self, key_expr: str, on_change: TokenCallback, *,
                     history: bool = True) -> _Handle:
        self._check_open()
        check_key(key_expr, wildcards=True)
        wid = self.network.add_watcher(key_expr, on_change, self, history)
        return self._track(lambda: self.network.remove_watcher(wid))

    def declare_queryable(self, key: str, handler: QueryHandler) -> _Handle:
        """Handlers run in the querying thread (synchronously), one query at a time."""
        self._check_open()
        check_key(key, wildcards=False)
        lock = threading.Lock()

        def serialized(k: str, payload: bytes) -> bytes | None:
            with lock:
                return handler(k, payload)
        qid = self.network.add_queryable(key, serialized, self)
        return self._track(lambda: self.network.remove_queryable(qid))

    def query(self, key_expr: str, payload: bytes, *,
              timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        self._check_open()
        check_key(key_expr, wildcards=True)
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        return self.network.query(key_expr, bytes(payload))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles = list(self._handles)
        # Subscriptions and watchers first, then tokens (a session's own watchers are gone
        # by the time its tokens disappear).
        for handle in sorted(handles, key=lambda h: h.is_token):
            handle.close()

    def __enter__(self) -> InMemoryBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- queue bridge ----------------------------------------------------------------------


class QueueSubscription:
    """Subscribe on ``bus`` and collect ``(key, payload)`` in a bounded ``queue.Queue``.

    The callback never blocks the transport thread: when the queue is full the oldest
    item is dropped (``overflow="drop_oldest"``, right for telemetry/status) or the new
    one is (``"drop_newest"``); :attr:`dropped` counts them. Lockstep consumers have at
    most one or two items outstanding, so with the default size nothing is dropped.
    """

    def __init__(self, bus: Bus, key_expr: str, *, maxsize: int = 256,
                 overflow: str = "drop_oldest"):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        if overflow not in ("drop_oldest", "drop_newest"):
            raise ValueError(f"overflow must be 'drop_oldest' or 'drop_newest', got {overflow!r}")
        self._queue: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize)
        self._overflow = overflow
        self._drop_lock = threading.Lock()
        self.dropped = 0
        self._handle = bus.subscribe(key_expr, self._on_sample)

    def _on_sample(self, key: str, payload: bytes) -> None:
        item = (key, payload)
        with self._drop_lock:  # one producer at a time, so drop-then-put cannot race
            try:
                self._queue.put_nowait(item)
                return
            except queue.Full:
                self.dropped += 1
                if self._overflow == "drop_newest":
                    return
            try:
                self._queue.get_nowait()
            except queue.Empty:
                pass
            try:
                self._queue.put_nowait(item)
            except queue.Full:
                pass

    def get(self, timeout: float | None = None) -> tuple[str, bytes]:
        """Next ``(key, payload)``; raises ``queue.Empty`` after ``timeout`` seconds."""
        return self._queue.get(timeout=timeout)

    def get_nowait(self) -> tuple[str, bytes]:
        return self._queue.get_nowait()

    def qsize(self) -> int:
        return self._queue.qsize()

    def close(self) -> None:
        self._handle.close()

    def __enter__(self) -> QueueSubscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
