"""Live events: bounded per-client queues (drop oldest) and the SSE stream of a run."""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest
from uavris_common import topics
from uavris_common.bus import InMemoryBus, InMemoryNetwork

from uavris_api.gateway import ApiOptions
from uavris_api.live import ClientQueue, LiveHub, TooManyClients

from .conftest import FAST, client_for
from .fakes import wait_for

pytestmark = pytest.mark.timeout(60)

SMALL = {"scenario": "small", "episodes": 2, "num_envs": 2}
BURST = 2000  # events published faster than one client reads them


def test_queue_drops_oldest_and_counts():
    async def main():
        q = ClientQueue("r", maxsize=4)
        for i in range(10):
            q.put(("telemetry", str(i)))
        assert q.dropped == 6
        assert [d for _, d in await q.get_batch(0.01)] == ["6", "7", "8", "9"]
        assert await q.get_batch(0.01) == []  # empty: times out quietly
    asyncio.run(main())


def test_hub_fans_out_from_other_threads_and_limits_clients():
    async def main():
        hub = LiveHub(asyncio.get_running_loop(), queue_size=8, max_clients=2)
        a, b = hub.open("r1"), hub.open("r2")
        with pytest.raises(TooManyClients):
            hub.open("r1")
        # From a "zenoh" thread: handed to the loop, each event only to its run's clients.
        t = threading.Thread(target=lambda: [hub.publish_threadsafe("r1", "status", str(i))
                                             for i in range(3)])
        t.start()
        t.join()
        assert [d for _, d in await a.get_batch(1.0)] == ["0", "1", "2"]
        assert len(b) == 0
        hub.close(a)
        hub.close(a)  # idempotent
        assert hub.client_count() == 1 and not hub.has_clients("r1")
        hub.publish_threadsafe("r1", "status", "x")  # nobody listening: nothing queued
        hub.open("r3")
    asyncio.run(main())


class Events:
    """Reads one SSE response; ``read(until=...)`` can be called again to go on."""

    def __init__(self, response):
        self._lines = response.iter_lines()

    def read(self, until: str, limit: int = 10_000) -> list[tuple[str, dict]]:
        return read_events(self._lines, until, limit)


def read_events(lines, until: str, limit: int = 10_000) -> list[tuple[str, dict]]:
    events, name, data = [], None, []
    for line in lines:
        if line.startswith("event: "):
            name = line[7:]
        elif line.startswith("data: "):
            data.append(line[6:])
        elif line == "" and name is not None:
            events.append((name, json.loads("\n".join(data))))
            if name == until or len(events) >= limit:
                return events
            name, data = None, []
    return events


def test_sse_follows_a_run_to_its_end(twin, twin_client):
    c = twin_client
    rid = c.post("/runs", json=SMALL).json()["id"]
    with c.stream("GET", f"/runs/{rid}/events") as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        ev = Events(r)
        first = ev.read(until="run", limit=1)
        assert first[0][0] == "run" and first[0][1]["id"] == rid
        twin.sim.advance(2)
        twin.agent.advance(2)
        events = ev.read(until="end")
    names = [n for n, _ in events]
    assert names[-1] == "end" and events[-1][1]["status"] == "completed"
    statuses = [d for n, d in events if n == "status"]
    assert {s["node_kind"] for s in statuses} == {"sim", "agent"}
    assert all(s["run_id"] == rid for s in statuses)
    assert any(n == "run" and d["progress"]["episode"] >= 1 for n, d in events)


def test_sse_relays_telemetry_and_a_slow_client_loses_oldest(settings, twin):
    options = ApiOptions(**{**FAST.__dict__, "sse_queue_size": 3})
    with client_for(settings, bus=twin.gateway_bus, options=options) as c:
        rid = c.post("/runs", json=SMALL).json()["id"]
        pub = InMemoryBus(twin.network)
        with c.stream("GET", f"/runs/{rid}/events") as r:
            ev = Events(r)
            ev.read(until="run", limit=1)
            # A burst the client cannot take in time: the hub keeps the newest 3.
            for i in range(BURST):
                pub.publish(topics.telemetry(rid), json.dumps({"step": i}).encode(),
                            reliable_block=False)
            events = ev.read(until="telemetry")
            while events[-1][0] != "telemetry" or events[-1][1]["step"] != BURST - 1:
                events += ev.read(until="telemetry")
        dropped = [d["dropped"] for n, d in events if n == "dropped"]
        steps = [d["step"] for n, d in events if n == "telemetry"]
        assert dropped and dropped[-1] > 0
        assert steps[-1] == BURST - 1 and steps == sorted(steps)
        # Every step is either delivered or counted as dropped (heartbeat Status events
        # of the nodes may be among the dropped ones too).
        assert len(steps) < BURST and len(steps) + dropped[-1] >= BURST
        # Leaving the stream frees the client's slot and its relay subscriptions.
        gw = c.app.state.gateway
        wait_for(lambda: gw.hub.client_count() == 0 and gw._relays == {}, 5.0, "cleanup")


def test_sse_of_finished_and_unknown_runs(client):
    rid = client.post("/runs", json=SMALL).json()["id"]
    client.post(f"/runs/{rid}/stop")
    with client.stream("GET", f"/runs/{rid}/events") as r:
        events = Events(r).read(until="end")
    assert [n for n, _ in events] == ["run", "end"] and events[1][1]["status"] == "stopped"
    assert client.get("/runs/nope/events").status_code == 404


def test_sse_client_limit(settings):
    options = ApiOptions(**{**FAST.__dict__, "sse_max_clients": 1})
    with client_for(settings, options=options) as c:
        rid = c.post("/runs", json=SMALL).json()["id"]
        with c.stream("GET", f"/runs/{rid}/events") as r:
            Events(r).read(until="run", limit=1)
            assert c.get(f"/runs/{rid}/events").status_code == 503


def test_sse_telemetry_thinned_to_a_rate_keeps_the_newest(settings, twin):
    """``?telemetry_hz=``: one client's telemetry at most that often, the newest kept;
    other events are untouched. 200 samples in two bursts a gap apart."""
    with client_for(settings, bus=twin.gateway_bus) as c:
        rid = c.post("/runs", json=SMALL).json()["id"]
        pub = InMemoryBus(twin.network)
        with c.stream("GET", f"/runs/{rid}/events", params={"telemetry_hz": 2}) as r:
            ev = Events(r)
            ev.read(until="run", limit=1)
            t0 = time.monotonic()
            got = []
            for burst in range(2):
                for i in range(100):
                    pub.publish(topics.telemetry(rid),
                                json.dumps({"step": 100 * burst + i}).encode(),
                                reliable_block=False)
                events = ev.read(until="telemetry")
                while events[-1][0] != "telemetry" or events[-1][1]["step"] != 100 * burst + 99:
                    events += ev.read(until="telemetry")
                got += [d["step"] for n, d in events if n == "telemetry"]
            elapsed = time.monotonic() - t0
        # The newest of each burst arrives; at 2 per second, few others can.
        assert got[-1] == 199 and 99 in got and got == sorted(got)
        assert len(got) <= 2 * elapsed + 2, (got, elapsed)
        assert c.get(f"/runs/{rid}/events", params={"telemetry_hz": 0}).status_code == 422


def test_sse_of_a_queued_run_says_why_it_waits_and_ends_when_it_is_stopped(settings):
    """No run control: the run can never start. The stream says so while it is queued
    (``queued`` events) and ends with ``end`` once the run is final."""
    options = ApiOptions(**{**FAST.__dict__, "sse_queued_every_s": 0.1})
    with client_for(settings, options=options) as c:
        rid = c.post("/runs", json={"scenario": "small", "episodes": 1}).json()["id"]
        with c.stream("GET", f"/runs/{rid}/events") as r:
            ev = Events(r)
            first = ev.read(until="queued")
            assert [n for n, _ in first] == ["run", "queued"]
            note = first[1][1]
            assert note["run_id"] == rid and note["position"] == 1
            assert "no run control" in note["reason"]
            again = ev.read(until="queued")  # and again while it waits
            assert again[-1][0] == "queued"
            assert c.post(f"/runs/{rid}/stop").status_code == 200
            rest = ev.read(until="end")
        assert rest[-1][0] == "end" and rest[-1][1]["status"] == "stopped"


def test_sse_queued_note_names_missing_nodes(settings):
    """With run control but no nodes: the reason says which nodes are missing."""
    bus = InMemoryBus(InMemoryNetwork())
    options = ApiOptions(**{**FAST.__dict__, "sse_queued_every_s": 0.1})
    try:
        with client_for(settings, bus=bus, options=options) as c:
            rid = c.post("/runs", json={"scenario": "small", "episodes": 1}).json()["id"]
            with c.stream("GET", f"/runs/{rid}/events") as r:
                note = Events(r).read(until="queued")[-1][1]
            assert "live: 0 sim, 0 agent" in note["reason"]
    finally:
        bus.close()


def test_sse_of_a_shadow_run_relays_its_twins_advice_and_bridge(settings):
    """A run with shadow_twin: its stream also carries the twin's advice and the MAVLink
    bridge's status; another twin's advice is not relayed."""
    from uavris_common.ingest import Advice, BridgeStatus, encode_ingest

    net = InMemoryNetwork()
    with client_for(settings, bus=InMemoryBus(net), options=FAST) as c:
        rid = c.post("/runs", json={**SMALL, "num_envs": 1, "shadow_twin": "tw1"}).json()["id"]
        pub = InMemoryBus(net)
        gw = c.app.state.gateway
        with c.stream("GET", f"/runs/{rid}/events") as r:
            ev = Events(r)
            ev.read(until="run", limit=1)
            wait_for(lambda: rid in gw._relays, 5.0, "the relay")
            pub.publish(topics.advice("other"), encode_ingest(Advice(
                twin="other", t_s=1.0, target_position_m=[9.0, 9.0, 9.0])), reliable_block=True)
            pub.publish(topics.advice("tw1"), encode_ingest(Advice(
                twin="tw1", t_s=2.0, target_position_m=[1.0, 2.0, 100.0], run_id=rid)),
                reliable_block=True)
            pub.publish(topics.ingest_bridge("tw1"), encode_ingest(BridgeStatus(
                twin="tw1", t_s=3.0, connection="udpin:127.0.0.1:14550", vehicle_alive=False,
                poses_published=0, commanding=False, commands_sent=0, commands_refused=0,
                reason="vehicle silent")), reliable_block=True)
            events = ev.read(until="bridge")
        advice = [d for n, d in events if n == "advice"]
        assert [a["target_position_m"] for a in advice] == [[1.0, 2.0, 100.0]]
        assert events[-1][1]["reason"] == "vehicle silent"
