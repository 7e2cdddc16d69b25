"""Keep freed heap memory in the process (glibc), for the long-running nodes.

The nodes step and encode in zenoh's callback threads. glibc gives those threads their
own arenas and hands the top of an arena back to the kernel as soon as it is free, so
every step's large temporaries (a 1024-row batch: arrays of 100 KB to 1 MB) came back
as fresh pages: ~300 page faults per step at B = 1024 on ``small``, and the same step
took ~1.4x the time it takes in a main thread (which keeps its heap). Fixed thresholds
keep that memory for reuse (measured with ``/proc/<pid>/stat`` in
``docs/performance.md``). Elsewhere (not glibc) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

# mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

# Allocations up to this size come from the heap, not from their own mmap (glibc's cap
# for this setting on 64-bit is 32 MiB; its adaptive default stops growing in threads).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
# Free memory at the top of a heap kept before it is handed back.
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024


def keep_freed_memory(mmap_threshold_bytes: int = MMAP_THRESHOLD_BYTES,
                      trim_threshold_bytes: int = TRIM_THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds; True if the C library took both."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = (mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold_bytes)) == 1
          and mallopt(_M_TRIM_THRESHOLD, int(trim_threshold_bytes)) == 1)
    if not ok:
        log.debug("mallopt refused the memory thresholds")
    return ok
