"""CpuKeepAwake with real spinner processes: policy, reference counting, clean-up.

No wall-time assertions: every wait polls with a generous deadline (a loaded 2-CPU
machine runs SCHED_IDLE processes late).
"""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from uavris_common.cpu_awake import CpuKeepAwake

pytestmark = [
    pytest.mark.timeout(120),
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc"),
]

DEADLINE_S = 30.0


def alive(pid: int) -> bool:
    """A running spinner (not a zombie, not a reused pid)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmdline = f.read()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X") and b"uavris_common.cpu_awake" in cmdline


def wait_for(pred, what: str, timeout: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def lowered(pid: int) -> bool:
    try:
        return (os.sched_getscheduler(pid) == os.SCHED_IDLE
                or os.getpriority(os.PRIO_PROCESS, pid) == 19)
    except (ProcessLookupError, PermissionError):
        return False


@pytest.fixture(scope="module")
def sched_idle_works() -> bool:
    """Whether this machine lets a process move itself to SCHED_IDLE (else the spinners
    fall back to nice 19)."""
    code = "import os; os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True,
                          timeout=60).returncode == 0


@pytest.fixture
def keeper():
    made = []

    def make(cpus):
        k = CpuKeepAwake(cpus)
        made.append(k)
        return k
    yield make
    for k in made:
        k.close()


def test_acquire_spawns_live_idle_priority_spinners(keeper, sched_idle_works):
    k = keeper(2)
    assert not k.active and k.pids == []
    k.acquire()
    pids = k.pids
    assert len(pids) == 2 and len(set(pids)) == 2 and k.active
    wait_for(lambda: all(alive(p) and lowered(p) for p in pids), "spinners at low priority")
    if sched_idle_works:
        assert all(os.sched_getscheduler(p) == os.SCHED_IDLE for p in pids)
    else:  # the fallback
        assert all(os.getpriority(os.PRIO_PROCESS, p) == 19 for p in pids)
    k.release()
    assert not k.active and not any(alive(p) for p in pids)


def test_reference_counting(keeper):
    k = keeper(1)
    k.acquire()
    pids = k.pids
    k.acquire()
    assert k.pids == pids and k.holders == 2  # the second holder starts nothing new
    wait_for(lambda: all(alive(p) for p in pids), "spinner up")
    k.release()
    assert k.active and k.pids == pids and k.holders == 1
    assert all(alive(p) for p in pids)
    k.release()
    assert not k.active and k.holders == 0
    # reaped: the pid is no longer our child
    for pid in pids:
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
    assert not any(alive(p) for p in pids)
    with pytest.raises(RuntimeError, match="without acquire"):
        k.release()
    k.acquire()  # and a new first acquire starts a fresh set
    assert len(k.pids) == 1 and k.pids != pids
    k.release()


def test_zero_cpus_spawns_nothing(keeper):
    k = keeper(0)
    k.acquire()
    k.acquire()
    assert not k.active and k.pids == [] and k.holders == 2
    k.release()
    k.release()
    k.close()


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_bad_cpu_counts_are_refused(bad):
    with pytest.raises(ValueError, match="cpus"):
        CpuKeepAwake(bad)


def test_close_is_idempotent_and_ends_everything(keeper):
    k = keeper(2)
    k.acquire()
    k.acquire()
    pids = k.pids
    k.close()
    assert not k.active and not any(alive(p) for p in pids)
    k.close()
    k.release()  # a holder that outlived close() may still release
    k.acquire()  # and nothing starts again
    assert not k.active and k.pids == []


def test_spinners_survive_the_thread_that_started_them(keeper):
    """PR_SET_PDEATHSIG fires when the starting *thread* exits: a run's thread that
    acquired first must not take the spinners down when it ends while others hold on."""
    k = keeper(1)
    up = []

    def first_holder():  # like a run's worker thread
        k.acquire()
        pid, = k.pids
        # the spinner has set its death signal once it has lowered its priority
        wait_for(lambda: alive(pid) and lowered(pid), "spinner up")
        up.append(pid)
    t = threading.Thread(target=first_holder)
    t.start()
    t.join()
    pid, = up
    k.acquire()  # a second run, then the first one's release from yet another thread
    t = threading.Thread(target=k.release)
    t.start()
    t.join()
    time.sleep(0.5)  # a death signal would have been sent when those threads exited
    assert alive(pid), "the spinner died with the thread that started it"
    k.release()
    assert not alive(pid) and not k.active


def test_concurrent_acquire_release_is_balanced(keeper):
    k = keeper(1)
    barrier = threading.Barrier(8)

    def cycle():
        barrier.wait()
        for _ in range(5):
            k.acquire()
            k.release()
    threads = [threading.Thread(target=cycle) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(DEADLINE_S)
    assert k.holders == 0 and not k.active


CHILD = """
import sys, time
from uavris_common.cpu_awake import CpuKeepAwake
k = CpuKeepAwake(2)
k.acquire()
print(" ".join(map(str, k.pids)), flush=True)
time.sleep(600)
"""


def test_spinners_exit_when_their_parent_is_killed():
    proc = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) == 2
        wait_for(lambda: all(alive(p) for p in pids), "spinners up")
    finally:
        proc.kill()  # SIGKILL: no clean-up of any kind in the parent
        proc.wait(DEADLINE_S)
        proc.stdout.close()
    wait_for(lambda: not any(alive(p) for p in pids), "spinners gone after the parent")


def test_spinner_exits_at_once_when_started_by_someone_else():
    """The getppid check (the path taken where there is no death signal)."""
    out = subprocess.run([sys.executable, "-m", "uavris_common.cpu_awake", "--parent",
                          str(os.getpid() + 10**7)], stdin=subprocess.DEVNULL,
                         capture_output=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_spinner_stops_on_sigterm(keeper):
    k = keeper(1)
    k.acquire()
    pid, = k.pids
    wait_for(lambda: alive(pid) and lowered(pid), "spinner up")
    os.kill(pid, signal.SIGTERM)
    wait_for(lambda: not alive(pid), "spinner gone on SIGTERM")
    k.release()  # reaps the exited process without complaint
    assert not k.active
