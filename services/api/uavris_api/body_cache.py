"""Response bodies of the polled read endpoints, kept while their inputs are unchanged.

Dashboards poll ``GET /runs/{id}/episodes`` many times a second; building its body
(hundreds of pydantic rows) costs milliseconds, answering from here microseconds. The
key holds everything the body depends on (for the episode list: the run folder's
mtime, the page and the stamp of the stored metric rows of that page), so a stale body
is never served: a change of any input is a new key.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable


class BodyCache:
    """A small thread-safe LRU of ``key -> bytes``."""

    def __init__(self, max_entries: int = 256):
        if max_entries < 1:
            raise ValueError(f"max_entries must be >= 1, got {max_entries}")
        self.max_entries = max_entries
        self._items: OrderedDict[Hashable, bytes] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable) -> bytes | None:
        with self._lock:
            body = self._items.get(key)
            if body is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return body

    def put(self, key: Hashable, body: bytes) -> None:
        with self._lock:
            self._items[key] = body
            self._items.move_to_end(key)
            while len(self._items) > self.max_entries:
                self._items.popitem(last=False)

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)
