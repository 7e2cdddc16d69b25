"""``uavris up``'s processes: the port check, restarts with back-off, giving up."""

from __future__ import annotations

import socket
import sys

import pytest

from uavris_common.supervisor import Child, GaveUp, RestartPolicy, Supervisor, port_free

pytestmark = pytest.mark.timeout(60)


def _time_wait_port() -> int:
    """A port that has just been served and closed by the server first, so the kernel
    keeps a TIME-WAIT socket on it (for a minute on Linux), as a stopped twin leaves."""
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as zenoh and uvicorn do
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    cli = socket.create_connection(("127.0.0.1", port))
    conn, _ = srv.accept()
    conn.close()  # the server side closes first: its end goes to TIME-WAIT
    cli.recv(1)
    cli.close()
    srv.close()
    return port


def test_a_port_in_time_wait_is_free_for_a_server():
    port = _time_wait_port()
    plain = socket.socket()  # the old check: bind without SO_REUSEADDR
    try:
        plain.bind(("127.0.0.1", port))
        in_time_wait = False
    except OSError:
        in_time_wait = True
    finally:
        plain.close()
    assert in_time_wait, "the kernel did not keep the TIME-WAIT socket; test is moot"
    assert port_free("127.0.0.1", port)


def test_a_listening_port_is_in_use_even_with_reuseaddr():
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    try:
        assert not port_free("127.0.0.1", srv.getsockname()[1])
    finally:
        srv.close()


def test_backoff_doubles_up_to_the_cap():
    p = RestartPolicy(first_delay_s=1, max_delay_s=30)
    assert [p.delay(n) for n in (1, 2, 3, 4, 5, 6, 7)] == [1, 2, 4, 8, 16, 30, 30]


class FakeClock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def _crashing(tmp_path, name="sim", code=3):
    return Child(name, [sys.executable, "-c", f"import sys; sys.exit({code})"], {},
                 tmp_path / f"{name}.log")


def _wait_dead(child):
    child.proc.wait(20)


def test_a_crashed_child_is_restarted_after_its_backoff_with_a_log_line(tmp_path):
    said, clock = [], FakeClock()
    sup = Supervisor(RestartPolicy(first_delay_s=1, max_delay_s=8, stable_s=60,
                                   max_quick_crashes=3), say=said.append, clock=clock)
    child = sup.add(_crashing(tmp_path))
    first_pid = child.proc.pid
    _wait_dead(child)
    assert sup.poll() == []  # noticed, due in 1 s
    assert "sim" in said[-1] and "exit code 3" in said[-1] and "restarting it in 1 s" in said[-1]
    clock.t += 0.5
    assert sup.poll() == []
    clock.t += 0.6
    assert sup.poll() == [child]
    assert child.proc.pid != first_pid and "restarted" in said[-1]
    # it crashes quickly again: the next back-off is doubled
    _wait_dead(child)
    sup.poll()
    assert "restarting it in 2 s" in said[-1]


def test_a_child_that_ran_long_enough_starts_again_at_the_first_delay(tmp_path):
    said, clock = [], FakeClock()
    sup = Supervisor(RestartPolicy(first_delay_s=1, stable_s=60), say=said.append,
                     clock=clock)
    child = sup.add(_crashing(tmp_path))
    for _ in range(3):
        _wait_dead(child)
        clock.t += 100  # each run lasted longer than stable_s
        sup.poll()
        assert "restarting it in 1 s" in said[-1]
        clock.t += 1
        assert sup.poll() == [child]


def test_quick_crashes_in_a_row_give_up_naming_the_child(tmp_path):
    clock = FakeClock()
    sup = Supervisor(RestartPolicy(first_delay_s=1, max_delay_s=1, stable_s=60,
                                   max_quick_crashes=2), say=lambda _t: None, clock=clock)
    child = sup.add(_crashing(tmp_path, "api", 1))
    (tmp_path / "api.log").write_text("address already in use\n")
    for _ in range(2):
        _wait_dead(child)
        sup.poll()
        clock.t += 1
        sup.poll()
    _wait_dead(child)
    with pytest.raises(GaveUp, match="(?s)api crashed 3 times.*address already in use"):
        sup.poll()


def test_a_child_that_must_not_restart_ends_the_supervision(tmp_path):
    sup = Supervisor(say=lambda _t: None)
    child = sup.add(Child("once", [sys.executable, "-c", "pass"], {}, tmp_path / "o.log",
                          restart=False))
    _wait_dead(child)
    with pytest.raises(GaveUp, match="once exited"):
        sup.poll()
