"""Rows of a large batch on several threads: a serial compiled kernel (``nogil``) run on
chunks of rows at once, each chunk a slice of every per-row argument.

Every kernel computes each row on its own, so a chunk's rows are the whole batch's bit
for bit (tested): threads change the time, never the numbers. Threads, not numba's
``prange``: the chunks run the same compiled (and cached) serial kernel, with no second
parallel compilation of the whole slot; the per-step cost of handing two chunks to a
pool (~tens of us) only pays for large batches (:data:`MIN_ROWS_PER_THREAD`).

``UAVRIS_KERNEL_THREADS``: the number of threads (default: the CPUs this process may
use; 1 turns it off).
"""

from __future__ import annotations

import itertools
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

ENV_VAR = "UAVRIS_KERNEL_THREADS"
# rows per thread below which a batch stays on one thread (measured: benchmarks/
# bench_env.py: at B = 256 two threads measured no faster here, at 1024 ~1.1-1.4x)
MIN_ROWS_PER_THREAD = 256

# the roles of a kernel's arguments: constant, per-row with the batch first or innermost,
# outputs likewise, a per-row move table and its index (e.g. slot_nb.ACT_GROUPS)
CONST, FIRST, INNER, OUT_FIRST, OUT_INNER, TABLE, TABLE_INDEX = range(7)

_pool: ThreadPoolExecutor | None = None
_threads: int | None = None


def _forget_pool_in_child() -> None:
    # a forked child has none of the parent's threads: a new pool on first use
    global _pool
    _pool = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)


def configured_threads() -> int:
    """``UAVRIS_KERNEL_THREADS``, or the CPUs available to this process."""
    global _threads
    if _threads is None:
        raw = os.environ.get(ENV_VAR, "").strip()
        if raw:
            try:
                n = int(raw)
            except ValueError:
                raise ValueError(f"{ENV_VAR} must be a positive integer, got {raw!r}") from None
            if n < 1:
                raise ValueError(f"{ENV_VAR} must be a positive integer, got {raw!r}")
        else:
            n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
                os.cpu_count() or 1)
        _threads = n
    return _threads


def set_threads(n: int | None) -> None:
    """Set the thread count of this process (None: back to the environment's)."""
    global _threads, _pool
    if n is not None and int(n) < 1:
        raise ValueError(f"threads must be >= 1, got {n}")
    _threads = None if n is None else int(n)
    if _pool is not None:
        _pool.shutdown(wait=True)
        _pool = None


def threads_for(rows: int) -> int:
    """How many threads a batch of ``rows`` rows is run on."""
    n = configured_threads()
    if n <= 1:
        return 1
    return max(1, min(n, rows // MIN_ROWS_PER_THREAD))


def _chunk_args(args, roles_, lo: int, hi: int, temps: list):
    # a per-row table (its index not empty) is sliced with its rows; the compass is shared
    index = next((a for a, r in zip(args, roles_) if r == TABLE_INDEX), None)
    per_row_table = index is not None and index.shape[0] > 0
    out = []
    for a, r in zip(args, roles_):
        if r == CONST:
            out.append(a)
        elif r in (FIRST, OUT_FIRST):
            out.append(a[lo:hi] if a.shape[0] else a)
        elif r == INNER:
            out.append(np.ascontiguousarray(a[..., lo:hi]))
        elif r == OUT_INNER:
            t = np.empty(a.shape[:-1] + (hi - lo,), dtype=a.dtype)
            temps.append((a, t, lo, hi))
            out.append(t)
        elif r == TABLE:
            out.append(a[lo:hi] if per_row_table else a)
        else:  # TABLE_INDEX
            out.append(np.arange(hi - lo, dtype=np.int64) if per_row_table else a)
    return out


def run_in_chunks(kernel, args, roles_, rows: int, threads: int) -> None:
    """``kernel(*args)`` (results in its output arguments) as ``threads`` chunks of rows
    at once. Inputs with the batch innermost are copied per chunk (contiguous), and so
    are outputs with the batch innermost (written back after)."""
    global _pool
    if _pool is None or _pool._max_workers < threads:  # the pool's size
        if _pool is not None:
            _pool.shutdown(wait=True)
        _pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="uavris-kernel")
    edges = [rows * i // threads for i in range(threads + 1)]
    temps: list = []
    chunks = [_chunk_args(args, roles_, lo, hi, temps) for lo, hi in itertools.pairwise(edges)]
    futures = [_pool.submit(kernel, *c) for c in chunks[1:]]
    kernel(*chunks[0])  # this thread takes the first chunk
    for f in futures:
        f.result()
    for full, part, lo, hi in temps:
        full[..., lo:hi] = part
