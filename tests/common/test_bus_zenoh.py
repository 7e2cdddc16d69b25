"""ZenohBus with real zenoh sessions on 127.0.0.1 (random free ports, multicast off)."""

import queue
import socket
import threading
import time

import numpy as np
import pytest
import zenoh

from uavris_common import topics
from uavris_common.bus import Bus, QueueSubscription, ZenohBus, open_router
from uavris_common.messages import State, decode_state, encode_state
from uavris_common.settings import Settings

pytestmark = pytest.mark.timeout(30)


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def bus(mode, listen=(), connect=()) -> ZenohBus:
    return ZenohBus(Settings(zenoh_mode=mode, zenoh_listen=list(listen),
                             zenoh_connect=list(connect)))


def wait_for(predicate, timeout=10.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def first_delivery(pub: ZenohBus, sub: QueueSubscription, key: str, timeout=10.0):
    """Publish a probe until the remote subscription is known (declarations propagate
    asynchronously: a put before that reaches nobody)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(key, b"probe", reliable_block=True)
        try:
            return sub.get(timeout=0.05)
        except queue.Empty:
            continue
    raise AssertionError(f"no delivery on {key}")


def drain(sub: QueueSubscription):
    while True:
        try:
            sub.get(timeout=0.2)
        except queue.Empty:
            return


def roundtrip(a: ZenohBus, b: ZenohBus):
    key = topics.state("r1")
    with QueueSubscription(b, key, maxsize=1024) as got:
        first_delivery(a, got, key)
        drain(got)
        # Ordered, reliable, and a B=1024 State survives byte for byte.
        rng = np.random.default_rng(1)
        s = State(run_id="r1", episode=0, step=0, observations=rng.normal(size=(1024, 40)),
                  rewards=rng.normal(size=1024), terminated=np.zeros(1024, bool),
                  truncated=np.ones(1024, bool))
        payload = encode_state(s)
        a.publish(key, payload, reliable_block=True)
        for i in range(100):
            a.publish(key, i.to_bytes(2, "little"), reliable_block=True)
        k, p = got.get(timeout=5)
        assert k == key and decode_state(p) == s
        assert [int.from_bytes(got.get(timeout=5)[1], "little") for _ in range(100)] == \
            list(range(100))
        assert got.dropped == 0


def test_peer_listen_and_peer_connect():
    ep = free_endpoint()
    with bus("peer", listen=[ep], connect=[]) as a, bus("peer", connect=[ep]) as b:
        assert isinstance(a, Bus)
        roundtrip(a, b)
        roundtrip(b, a)


def test_router_and_two_clients():
    ep = free_endpoint()
    router = open_router(ep)
    try:
        with bus("client", connect=[ep]) as a, bus("client", connect=[ep]) as b:
            roundtrip(a, b)
            roundtrip(b, a)
    finally:
        router.close()


def test_client_without_router_fails_fast():
    with pytest.raises(zenoh.ZError):
        bus("client", connect=[free_endpoint()])


def test_liveliness_put_delete_and_session_close():
    ep = free_endpoint()
    router = open_router(ep)
    events: list[tuple[str, bool]] = []
    lock = threading.Lock()

    def on_change(key, alive):
        with lock:
            events.append((key, alive))

    def seen(event):
        with lock:
            return event in events

    try:
        sim = bus("client", connect=[ep])
        early = sim.declare_token(topics.node_token("sim", "s0"))
        with bus("client", connect=[ep]) as watcher:
            watcher.watch_tokens(topics.NODES_ALL, on_change, history=True)
            s0 = topics.node_token("sim", "s0")
            wait_for(lambda: seen((s0, True)), what="history PUT")

            s1 = topics.node_token("sim", "s1")
            tok = sim.declare_token(s1)
            wait_for(lambda: seen((s1, True)), what="PUT on declare")
            tok.close()
            wait_for(lambda: seen((s1, False)), what="DELETE on undeclare")

            a1 = topics.node_token("agent", "a1")
            sim.declare_token(a1)
            wait_for(lambda: seen((a1, True)), what="PUT")
            sim.close()  # session gone: every remaining token is deleted
            wait_for(lambda: seen((a1, False)) and seen((s0, False)), what="DELETE on close")
            assert early.closed
            with lock:
                kinds = [topics.parse_node_token(k)[0] for k, _ in events]
            assert set(kinds) == {"sim", "agent"}
    finally:
        router.close()


def test_close_is_idempotent_and_final():
    ep = free_endpoint()
    b = bus("peer", listen=[ep], connect=[])
    b.subscribe("x/**", lambda k, p: None)
    b.declare_token("x/token")
    b.publish("x/y", b"1", reliable_block=False)
    b.close()
    b.close()
    assert b.session.is_closed()
    with pytest.raises(RuntimeError):
        b.publish("x/y", b"1", reliable_block=True)
    with pytest.raises(ValueError):
        ZenohBus.publish(b, "x/*", b"1", reliable_block=True)


def test_publish_rejects_wildcards_before_zenoh():
    ep = free_endpoint()
    with bus("peer", listen=[ep], connect=[]) as b:
        with pytest.raises(ValueError):
            b.publish("uavris/runs/*/state", b"", reliable_block=True)


def test_peers_meeting_through_a_router_get_a_direct_link():
    """The twin's topology (launcher.peer_env): sim and agent are peers on ephemeral
    loopback ports that connect to the router; they learn each other's address from it
    and link directly, so the lockstep messages skip the router. A client (the gateway)
    still reaches both through the router."""
    from uavris_common.cli_support import LOCAL_PEER_LISTEN

    ep = free_endpoint()
    router = open_router(ep)
    a = bus("peer", [LOCAL_PEER_LISTEN], [ep])
    b = bus("peer", [LOCAL_PEER_LISTEN], [ep])
    c = bus("client", connect=[ep])
    try:
        zid_a, zid_b = a.session.info.zid(), b.session.info.zid()
        wait_for(lambda: zid_b in list(a.session.info.peers_zid())
                 and zid_a in list(b.session.info.peers_zid()), what="a direct peer link")
        key = topics.state("p2p-run")
        at_b, at_c = QueueSubscription(b, key), QueueSubscription(c, key)
        first_delivery(a, at_b, key)
        first_delivery(a, at_c, key)
        drain(at_b)
        drain(at_c)
        a.publish(key, b"state", reliable_block=True)
        assert at_b.get(timeout=5)[1] == b"state"
        assert at_c.get(timeout=5)[1] == b"state"
        assert list(c.session.info.peers_zid()) == []  # the client has only the router
    finally:
        for x in (a, b, c):
            x.close()
        router.close()
