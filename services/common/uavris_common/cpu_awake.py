"""Keep CPUs from idling while lockstep runs are active (``UAVRIS_SPIN_CPUS``, opt-in).

Why: on a VM whose idle vCPUs halt (a Firecracker guest has cpuidle driver "none"),
waking a halted vCPU costs hundreds of µs, and a lockstep run sleeps and wakes once per
message. Measured on such a VM: a Zenoh ping-pong where each side does >= 100 µs of CPU
work before answering lost ~700 µs per round trip to wake-ups; with one ``SCHED_IDLE``
busy loop per CPU the loss disappeared (back to the raw round trip) and in-process
compute was not slowed; the real sim <-> agent loop ran 1.3-1.5x faster. It is the same
idea as the kernel's ``idle=poll``, for the duration of a run only (docs/performance.md,
"Idle CPUs and wake-up latency").

:class:`CpuKeepAwake` runs ``cpus`` spinner processes while at least one user holds it
(reference-counted). A spinner (``python -m uavris_common.cpu_awake --parent PID``)
moves itself to ``SCHED_IDLE`` (the kernel runs it only when nothing else wants the
CPU) and loops on ``sched_yield``; where ``SCHED_IDLE`` is unavailable or refused (not
Linux) it lowers itself to nice 19 instead and says so once on stderr. It exits when its
parent is gone: ``PR_SET_PDEATHSIG`` on Linux, and a ``getppid`` check every few
thousand iterations everywhere. Cost: each spinner shows as 100 % CPU in ``top`` and,
on a laptop, burns power. Nothing here imports anything beyond the standard library.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["CpuKeepAwake", "main"]

CHECK_EVERY = 4096  # sched_yield iterations between two looks at getppid (a few ms)
TERM_WAIT_S = 1.0  # SIGTERM -> SIGKILL
KILL_WAIT_S = 5.0  # a SCHED_IDLE process on a busy CPU may take a while to be scheduled
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class CpuKeepAwake:
    """``cpus`` low-priority busy loops, running while at least one user holds them.

    :meth:`acquire` / :meth:`release` are reference-counted and thread-safe: the first
    acquire starts the spinners, the last release stops them (SIGTERM, then SIGKILL) and
    reaps them. ``cpus == 0`` never starts anything. :meth:`close` stops everything and
    makes later acquires no-ops (a run that outlives its node's shutdown can still
    release). A spinner that cannot be started is logged, never raised: the run goes on
    without it.

    The spinners are started from one thread of this object that lives until
    :meth:`close`: Linux sends ``PR_SET_PDEATHSIG`` when the *thread* that started a
    process exits, so starting them from a run's own thread would kill them when that
    run ends while another run still holds them.
    """

    def __init__(self, cpus: int):
        if isinstance(cpus, bool) or not isinstance(cpus, int) or cpus < 0:
            raise ValueError(f"cpus must be an integer >= 0, got {cpus!r}")
        self.cpus = cpus
        self._lock = threading.Lock()
        self._count = 0
        self._closed = False
        self._procs: list[subprocess.Popen] = []
        self._jobs: queue.SimpleQueue | None = None
        self._spawner: threading.Thread | None = None

    @property
    def active(self) -> bool:
        """True while spinners were started and not yet stopped."""
        return bool(self._procs)

    @property
    def pids(self) -> list[int]:
        """Process ids of the current set of spinners; empty while stopped (for tests)."""
        return [p.pid for p in self._procs]

    @property
    def holders(self) -> int:
        """Current reference count."""
        return self._count

    def acquire(self) -> None:
        with self._lock:
            if self._closed:
                return
            if self._count == 0 and self.cpus > 0:
                self._procs = self._on_spawner(self._spawn)
            self._count += 1

    def release(self) -> None:
        """Drop one reference; the last one stops the spinners. After :meth:`close`
        this does nothing; a release without an acquire raises RuntimeError."""
        with self._lock:
            if self._closed:
                return
            if self._count == 0:
                raise RuntimeError("CpuKeepAwake.release() without acquire()")
            self._count -= 1
            if self._count == 0:
                self._stop()

    def close(self) -> None:
        """Stop the spinners and the starting thread; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._count = 0
            self._stop()
            if self._spawner is not None:
                self._jobs.put(None)
                self._spawner.join(5.0)
                self._spawner = None

    def __enter__(self) -> CpuKeepAwake:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------------------
    def _on_spawner(self, fn: Any) -> Any:
        """Run ``fn`` on this object's long-lived thread and return its result."""
        if self._spawner is None:
            self._jobs = queue.SimpleQueue()
            self._spawner = threading.Thread(target=self._serve, args=(self._jobs,),
                                             daemon=True, name="cpu keep-awake")
            self._spawner.start()
        done: Future = Future()
        self._jobs.put((fn, done))
        return done.result()

    @staticmethod
    def _serve(jobs: queue.SimpleQueue) -> None:
        while (job := jobs.get()) is not None:
            fn, done = job
            try:
                done.set_result(fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                done.set_exception(exc)

    def _spawn(self) -> list[subprocess.Popen]:
        cmd = [sys.executable, "-m", "uavris_common.cpu_awake", "--parent", str(os.getpid())]
        # the child imports this very package, whatever put it on the parent's sys.path
        here = str(Path(__file__).resolve().parent.parent)
        path = os.environ.get("PYTHONPATH")
        env = {**os.environ, "PYTHONPATH": here + (os.pathsep + path if path else "")}
        procs: list[subprocess.Popen] = []
        try:
            for _ in range(self.cpus):
                procs.append(subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL,
                                              stdout=subprocess.DEVNULL, close_fds=True))
        except OSError as exc:
            log.warning("cannot start CPU spinners (%s): running without them", exc)
            _stop_all(procs)
            return []
        log.debug("keeping %d CPU(s) awake: spinner pids %s", len(procs),
                  [p.pid for p in procs])
        return procs

    def _stop(self) -> None:
        procs, self._procs = self._procs, []
        _stop_all(procs)


def _stop_all(procs: list[subprocess.Popen]) -> None:
    """SIGTERM every process, wait briefly, SIGKILL the rest; reap them all."""
    for p in procs:
        _signal(p, signal.SIGTERM)
    alive = _wait_all(procs, TERM_WAIT_S)
    for p in alive:
        _signal(p, signal.SIGKILL)
    for p in _wait_all(alive, KILL_WAIT_S):
        log.warning("CPU spinner %d did not exit after SIGKILL", p.pid)


def _signal(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        try:
            proc.send_signal(sig)
        except OSError:
            pass


def _wait_all(procs: list[subprocess.Popen], timeout_s: float) -> list[subprocess.Popen]:
    """Reap what exits within ``timeout_s`` (one deadline for all); return the rest."""
    deadline = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.wait(max(deadline - time.monotonic(), 0.0))
        except subprocess.TimeoutExpired:
            pass
    return [p for p in procs if p.poll() is None]


# --- the spinner process ---------------------------------------------------------------


def _set_parent_death_signal() -> None:
    """SIGKILL this process when the thread that started it exits (Linux only)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError, ValueError):
        pass  # the getppid check still ends the loop


def _lower_priority() -> str | None:
    """Move to SCHED_IDLE, else nice 19; returns a note when it fell back, raises
    OSError when neither is possible."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return None
    except (AttributeError, OSError) as exc:
        why = "not available here" if isinstance(exc, AttributeError) else f"refused: {exc}"
    if not hasattr(os, "nice"):
        raise OSError(f"SCHED_IDLE {why} and no os.nice: not spinning at normal priority")
    os.nice(19)  # a niceness above 19 is clamped
    return f"SCHED_IDLE {why}; running at nice 19 instead"


def spin(parent: int, check_every: int = CHECK_EVERY) -> None:
    """Yield the CPU in a loop until ``parent`` is no longer this process's parent."""
    yield_cpu = getattr(os, "sched_yield", None) or (lambda: None)
    while os.getppid() == parent:
        for _ in range(check_every):
            yield_cpu()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uavris_common.cpu_awake",
                                     description="A lowest-priority busy loop that keeps "
                                                 "one CPU from idling (see the module doc).")
    parser.add_argument("--parent", type=int, required=True,
                        help="exit when this process is no longer the parent")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # Ctrl-C in a terminal: exit quietly
    _set_parent_death_signal()
    if os.getppid() != args.parent:  # it died before the death signal was set
        return 0
    try:
        note = _lower_priority()
    except OSError as exc:
        print(f"uavris cpu_awake: {exc}", file=sys.stderr)
        return 1
    if note:
        print(f"uavris cpu_awake: {note}", file=sys.stderr, flush=True)
    spin(args.parent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
