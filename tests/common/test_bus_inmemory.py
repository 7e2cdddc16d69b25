"""InMemoryBus: key matching (checked against zenoh's own algebra), liveliness, queues."""

import queue
import threading

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from uavris_common.bus import (
    Bus,
    InMemoryBus,
    InMemoryNetwork,
    QueueSubscription,
    check_key,
    key_matches,
)

chunk = st.sampled_from(["a", "b", "c"])
expr_chunk = st.sampled_from(["a", "b", "c", "*", "**"])


@settings(max_examples=400, deadline=None)
@given(expr=st.lists(expr_chunk, min_size=1, max_size=5),
       key=st.lists(chunk, min_size=1, max_size=5))
def test_key_matches_agrees_with_zenoh(expr, key):
    e, k = "/".join(expr), "/".join(key)
    # zenoh refuses non-canonical "**/**"; autocanonize gives the equivalent expression.
    reference = zenoh.KeyExpr.autocanonize(e).intersects(zenoh.KeyExpr(k))
    assert key_matches(e, k) == reference, (e, k)


@pytest.mark.parametrize("expr,key,expected", [
    ("uavris/runs/*/status", "uavris/runs/r1/status", True),
    ("uavris/runs/*/status", "uavris/runs/r1/x/status", False),
    ("uavris/nodes/**", "uavris/nodes", True),
    ("uavris/nodes/**", "uavris/nodes/sim/s1", True),
    ("uavris/**/status", "uavris/runs/r1/status", True),
    ("a/*", "a", False),
])
def test_key_matches_examples(expr, key, expected):
    assert key_matches(expr, key) is expected


@pytest.mark.parametrize("key", ["", "/a", "a/", "a//b", "a/*", "a/b*", "a?", "a#b", "$*"])
def test_publish_rejects_bad_keys(key):
    with pytest.raises(ValueError):
        check_key(key, wildcards=False)
    with pytest.raises(ValueError):
        InMemoryBus().publish(key, b"x", reliable_block=True)


def test_protocol_conformance():
    assert isinstance(InMemoryBus(), Bus)


def test_two_nodes_on_one_network_see_each_other():
    net = InMemoryNetwork()
    sim, agent = InMemoryBus(net), InMemoryBus(net)
    got = []
    agent.subscribe("uavris/runs/*/state", lambda k, p: got.append((k, p)))
    sim.publish("uavris/runs/r1/state", b"s0", reliable_block=True)
    sim.publish("uavris/runs/r1/telemetry", b"t0", reliable_block=False)
    assert got == [("uavris/runs/r1/state", b"s0")]
    # separate networks are isolated
    InMemoryBus().publish("uavris/runs/r1/state", b"other", reliable_block=True)
    assert len(got) == 1


def test_unsubscribe_and_close_stop_delivery():
    net = InMemoryNetwork()
    a, b = InMemoryBus(net), InMemoryBus(net)
    got = []
    h = b.subscribe("k/**", lambda k, p: got.append(p))
    a.publish("k/1", b"1", reliable_block=True)
    h.close()
    h.close()  # idempotent
    a.publish("k/1", b"2", reliable_block=True)
    b.subscribe("k/**", lambda k, p: got.append(p))
    b.close()
    a.publish("k/1", b"3", reliable_block=True)
    assert got == [b"1"]
    with pytest.raises(RuntimeError):
        b.publish("k/1", b"x", reliable_block=True)


def test_liveliness_history_put_delete_and_close():
    net = InMemoryNetwork()
    sim, watcher = InMemoryBus(net), InMemoryBus(net)
    events = []
    early = sim.declare_token("uavris/nodes/sim/s1")
    watcher.watch_tokens("uavris/nodes/**", lambda k, alive: events.append((k, alive)))
    assert events == [("uavris/nodes/sim/s1", True)]  # history
    sim.declare_token("uavris/nodes/sim/s2")
    early.close()
    sim.close()  # remaining token goes with the bus
    assert events == [("uavris/nodes/sim/s1", True), ("uavris/nodes/sim/s2", True),
                      ("uavris/nodes/sim/s1", False), ("uavris/nodes/sim/s2", False)]
    assert net.alive_tokens() == []

    quiet = []
    InMemoryBus(net).declare_token("uavris/nodes/agent/a1")
    watcher.watch_tokens("uavris/nodes/**", lambda k, alive: quiet.append(k), history=False)
    assert quiet == []


def test_failing_callback_does_not_break_delivery():
    bus = InMemoryBus()
    got = []
    bus.subscribe("x", lambda k, p: 1 / 0)
    bus.subscribe("x", lambda k, p: got.append(p))
    bus.publish("x", b"ok", reliable_block=True)
    assert got == [b"ok"]


@pytest.mark.timeout(30)
def test_threaded_network_lockstep_with_queue_subscriptions():
    # A sim and an agent thread ping-pong 200 steps through QueueSubscriptions.
    net = InMemoryNetwork(threaded=True)
    sim, agent = InMemoryBus(net), InMemoryBus(net)
    states = QueueSubscription(agent, "run/state")
    actions = QueueSubscription(sim, "run/action")

    def agent_loop():
        for _ in range(200):
            _, payload = states.get(timeout=5)
            agent.publish("run/action", payload + b"!", reliable_block=True)

    t = threading.Thread(target=agent_loop)
    t.start()
    for i in range(200):
        sim.publish("run/state", str(i).encode(), reliable_block=True)
        assert actions.get(timeout=5) == ("run/action", f"{i}!".encode())
    t.join(5)
    assert states.dropped == 0 and actions.dropped == 0
    net.drain()


def test_queue_subscription_drops_oldest_or_newest():
    bus = InMemoryBus()
    oldest = QueueSubscription(bus, "t", maxsize=2)
    newest = QueueSubscription(bus, "t", maxsize=2, overflow="drop_newest")
    for i in range(5):
        bus.publish("t", bytes([i]), reliable_block=False)
    assert [oldest.get_nowait()[1] for _ in range(2)] == [b"\3", b"\4"]
    assert [newest.get_nowait()[1] for _ in range(2)] == [b"\0", b"\1"]
    assert oldest.dropped == newest.dropped == 3
    with pytest.raises(queue.Empty):
        oldest.get(timeout=0.01)
    oldest.close()
    bus.publish("t", b"x", reliable_block=False)
    assert oldest.qsize() == 0
    with pytest.raises(ValueError):
        QueueSubscription(bus, "t", maxsize=0)


def test_publisher_for_binds_one_key():
    from uavris_common.bus import publisher_for

    net = InMemoryNetwork()
    a, b = InMemoryBus(net), InMemoryBus(net)
    got = []
    b.subscribe("k/x", lambda k, p: got.append((k, p)))
    put = publisher_for(a, "k/x", reliable_block=True, express=True)
    put(b"1")
    put(bytearray(b"2"))
    assert got == [("k/x", b"1"), ("k/x", b"2")]
    with pytest.raises(ValueError):
        publisher_for(a, "k/*", reliable_block=True)

    class PlainBus:  # a Bus without publisher(): falls back to publish()
        def __init__(self):
            self.sent = []

        def publish(self, key, payload, *, reliable_block):
            self.sent.append((key, payload, reliable_block))
    plain = PlainBus()
    publisher_for(plain, "k/y", reliable_block=False)(b"3")
    assert plain.sent == [("k/y", b"3", False)]
    a.close()
    with pytest.raises(RuntimeError):
        put(b"4")
