"""Fan-out of live run events to server-sent-event clients.

Zenoh callbacks run on zenoh threads; they hand each sample to the event loop with
``loop.call_soon_threadsafe`` and return at once. On the loop, every client of that run
has its own bounded queue: when a client reads slower than events arrive the OLDEST
events are dropped (and counted), so a slow client never holds memory without bound and
never slows the publishers or the other clients.

An event is ``(event_name, json_text)``; the text is relayed as it came off the bus
(no decode / re-encode on the hot path).
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable

log = logging.getLogger(__name__)

Event = tuple[str, str]


class ClientQueue:
    """Bounded queue of one SSE client; only touched on the event loop thread."""

    def __init__(self, run_id: str, maxsize: int):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.run_id = run_id
        self._items: deque[Event] = deque(maxlen=maxsize)
        self._ready = asyncio.Event()
        self.dropped = 0  # total events dropped for this client
        self.closed = False

    def put(self, item: Event) -> None:
        if self.closed:
            return
        if len(self._items) == self._items.maxlen:
            self.dropped += 1  # deque(maxlen) drops the oldest on append
        self._items.append(item)
        self._ready.set()

    def close(self) -> None:
        self.closed = True
        self._ready.set()

    async def get_batch(self, timeout: float) -> list[Event]:
        """Everything queued now; waits up to ``timeout`` s when empty ([] on timeout)."""
        if not self._items and not self.closed:
            try:
                # asyncio.timeout, not wait_for: Python 3.11's wait_for can swallow a
                # cancellation (a client gone) that arrives as the event is set
                async with asyncio.timeout(timeout):
                    await self._ready.wait()
            except TimeoutError:
                return []
        items = list(self._items)
        self._items.clear()
        self._ready.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)


class TooManyClients(Exception):
    pass


class LiveHub:
    """Per-run client registry; ``publish_threadsafe`` may be called from any thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop, *, queue_size: int = 256,
                 max_clients: int = 100):
        self.loop = loop
        self.queue_size = queue_size
        self.max_clients = max_clients
        self._clients: dict[str, set[ClientQueue]] = {}
        self._count = 0
        self.delivered = 0

    # -- clients (loop thread) ---------------------------------------------------------

    def open(self, run_id: str) -> ClientQueue:
        if self._count >= self.max_clients:
            raise TooManyClients(f"{self._count} live clients already (limit {self.max_clients})")
        q = ClientQueue(run_id, self.queue_size)
        # Copy-on-write: zenoh threads read self._clients without a lock.
        clients = dict(self._clients)
        clients[run_id] = {*clients.get(run_id, ()), q}
        self._clients = clients
        self._count += 1
        return q

    def close(self, q: ClientQueue) -> None:
        q.close()
        group = self._clients.get(q.run_id, set())
        if q not in group:
            return
        clients = dict(self._clients)
        rest = group - {q}
        if rest:
            clients[q.run_id] = rest
        else:
            del clients[q.run_id]
        self._clients = clients
        self._count -= 1

    def client_count(self, run_id: str | None = None) -> int:
        if run_id is None:
            return self._count
        return len(self._clients.get(run_id, ()))

    # -- publishing --------------------------------------------------------------------

    def has_clients(self, run_id: str) -> bool:
        """Cheap check from any thread (a dict lookup on an immutable snapshot)."""
        return run_id in self._clients

    def publish(self, run_id: str, event: str, data: str) -> None:
        """Queue an event for every client of ``run_id`` (loop thread only)."""
        for q in self._clients.get(run_id, ()):
            q.put((event, data))
            self.delivered += 1

    def publish_threadsafe(self, run_id: str, event: str, data: str) -> None:
        """From a zenoh (or worker) thread: hand over to the loop and return at once."""
        if not self.has_clients(run_id):
            return  # nobody listening: do not wake the loop at all
        try:
            self.loop.call_soon_threadsafe(self.publish, run_id, event, data)
        except RuntimeError:
            pass  # loop closed during shutdown

    def call_threadsafe(self, fn: Callable[..., None], *args: object) -> None:
        try:
            self.loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:
            pass

    def shutdown(self) -> None:
        for group in self._clients.values():
            for q in group:
                q.close()
        self._clients = {}
        self._count = 0
