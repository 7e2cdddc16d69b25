"""Request/reply on the bus (queryables): InMemoryBus and real zenoh sessions."""

import queue
import socket
import threading
import time

import pytest

from uavris_common.bus import Bus, InMemoryBus, InMemoryNetwork, QueueSubscription, ZenohBus
from uavris_common.bus import open_router
from uavris_common.settings import Settings

pytestmark = pytest.mark.timeout(30)


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def query_until(bus, key, payload=b"q", timeout=10.0):
    """Ask again while nobody answers: a declaration propagates asynchronously."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        replies = bus.query(key, payload, timeout_s=1.0)
        if replies:
            return replies
        time.sleep(0.02)
    raise AssertionError(f"no reply on {key}")


# --- in memory -------------------------------------------------------------------------


def test_inmemory_query_reaches_every_matching_queryable():
    net = InMemoryNetwork()
    a, b, c = InMemoryBus(net), InMemoryBus(net), InMemoryBus(net)
    assert isinstance(a, Bus)
    a.declare_queryable("ctl/sim/s1", lambda k, p: b"s1:" + p)
    b.declare_queryable("ctl/sim/s2", lambda k, p: b"s2:" + p)
    b.declare_queryable("ctl/agent/a1", lambda k, p: b"a1:" + p)
    got = sorted(c.query("ctl/sim/*", b"ping"))
    assert got == [("ctl/sim/s1", b"s1:ping"), ("ctl/sim/s2", b"s2:ping")]
    assert c.query("ctl/agent/a1", b"x") == [("ctl/agent/a1", b"a1:x")]
    assert c.query("ctl/nobody/*", b"x") == []


def test_inmemory_none_and_failing_handlers_give_no_reply(caplog):
    net = InMemoryNetwork()
    a, c = InMemoryBus(net), InMemoryBus(net)
    a.declare_queryable("k/none", lambda k, p: None)

    def boom(k, p):
        raise RuntimeError("handler bug")
    a.declare_queryable("k/boom", boom)
    a.declare_queryable("k/str", lambda k, p: "not bytes")
    assert c.query("k/*", b"x") == []
    assert "handler bug" in caplog.text


def test_inmemory_closing_removes_queryables():
    net = InMemoryNetwork()
    a, c = InMemoryBus(net), InMemoryBus(net)
    h = a.declare_queryable("k/1", lambda k, p: b"1")
    a.declare_queryable("k/2", lambda k, p: b"2")
    h.close()
    assert c.query("k/*", b"") == [("k/2", b"2")]
    a.close()
    assert c.query("k/*", b"") == []


@pytest.mark.parametrize("key", ["k/*", "k/**", "", "a//b"])
def test_queryable_key_must_be_concrete(key):
    with pytest.raises(ValueError):
        InMemoryBus().declare_queryable(key, lambda k, p: b"")


def test_query_timeout_must_be_positive():
    with pytest.raises(ValueError):
        InMemoryBus().query("k", b"", timeout_s=0)


# --- zenoh -----------------------------------------------------------------------------


@pytest.fixture
def router_and_clients():
    ep = free_endpoint()
    router = open_router(ep)
    buses = [ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[ep])) for _ in range(2)]
    try:
        yield buses
    finally:
        for b in buses:
            b.close()
        router.close()


def test_zenoh_query_reply_and_wildcard(router_and_clients):
    node, client = router_and_clients
    node.declare_queryable("uavris/control/sim/s1", lambda k, p: b"s1 got " + p)
    node.declare_queryable("uavris/control/sim/s2", lambda k, p: b"s2 got " + p)
    query_until(client, "uavris/control/sim/s2")
    got = sorted(client.query("uavris/control/sim/*", b"ping", timeout_s=2.0))
    assert got == [("uavris/control/sim/s1", b"s1 got ping"),
                   ("uavris/control/sim/s2", b"s2 got ping")]
    assert client.query("uavris/control/agent/*", b"ping", timeout_s=2.0) == []


def test_zenoh_handler_runs_off_the_transport_thread_and_may_publish(router_and_clients):
    node, client = router_and_clients
    threads = []

    def handler(key, payload):
        threads.append(threading.current_thread().name)
        node.publish("side/effect", payload, reliable_block=True)  # would be unsafe in a callback
        return b"done"
    node.declare_queryable("q/1", handler)
    with QueueSubscription(client, "side/effect") as side:
        assert query_until(client, "q/1", b"hello") == [("q/1", b"done")]
        assert side.get(timeout=5) == ("side/effect", b"hello")
    assert threads and all(name.startswith("queryable") for name in threads)


def test_zenoh_slow_handler_times_out_and_closing_stops_answers(router_and_clients):
    node, client = router_and_clients
    release = threading.Event()

    def slow(key, payload):
        release.wait(5)
        return b"late"
    h = node.declare_queryable("q/slow", slow)
    node.declare_queryable("q/fast", lambda k, p: b"fast")
    query_until(client, "q/fast")
    assert client.query("q/slow", b"", timeout_s=0.3) == []
    release.set()
    h.close()
    assert client.query("q/slow", b"", timeout_s=0.5) == []
    assert client.query("q/fast", b"", timeout_s=2.0) == [("q/fast", b"fast")]


def test_zenoh_failing_handler_gives_no_reply(router_and_clients):
    node, client = router_and_clients
    node.declare_queryable("q/ok", lambda k, p: b"ok")

    def boom(k, p):
        raise ValueError("bad")
    node.declare_queryable("q/boom", boom)
    query_until(client, "q/ok")
    assert client.query("q/boom", b"", timeout_s=1.0) == []
    assert client.query("q/ok", b"", timeout_s=1.0) == [("q/ok", b"ok")]


def test_zenoh_bus_close_with_queryables_is_clean():
    ep = free_endpoint()
    router = open_router(ep)
    try:
        bus = ZenohBus(Settings(zenoh_mode="client", zenoh_connect=[ep]))
        got: queue.Queue = queue.Queue()
        bus.declare_queryable("q/x", lambda k, p: got.put(p) or b"")
        bus.close()
        bus.close()
        with pytest.raises(RuntimeError):
            bus.query("q/x", b"")
    finally:
        router.close()
