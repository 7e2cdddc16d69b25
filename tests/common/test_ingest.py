"""IngestMonitor: valid samples kept, bad ones counted (never raised), stale feeds."""

import json

import pytest

from uavris_common import topics
from uavris_common.bus import InMemoryBus, InMemoryNetwork
from uavris_common.ingest import IngestMonitor, UavPose, UserPosition, encode_ingest
from uavris_common.messages import MessageError


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def setup():
    net = InMemoryNetwork()
    bus = InMemoryBus(net)
    clock = Clock()
    notes = []
    mon = IngestMonitor(bus, "t1", num_users=2, stale_after_s=1.0, clock=clock,
                        on_change=notes.append)
    yield bus, mon, clock, notes
    mon.close()


def put(bus, key, payload):
    bus.publish(key, payload if isinstance(payload, bytes) else payload.encode(),
                reliable_block=True)


def pose(t, x=1.0):
    return encode_ingest(UavPose(twin="t1", t_s=t, position_m=[x, 2.0, 50.0]))


def test_valid_samples_are_the_newest_state(setup):
    bus, mon, clock, notes = setup
    put(bus, topics.ingest_uav("t1"), pose(5.0))
    put(bus, topics.ingest_user("t1", 1), encode_ingest(
        UserPosition(twin="t1", t_s=5.0, user_id=1, position_m=[3.0, 4.0, 1.5])))
    assert mon.uav().position_m == [1.0, 2.0, 50.0]
    users = mon.users()
    assert users[0] is None and users[1].position_m == [3.0, 4.0, 1.5]
    assert mon.counters["uav_samples"] == 1 and mon.counters["user_samples"] == 1
    assert notes == ["uav feed live (t = 5.000 s)", "user 1 feed live (t = 5.000 s)"]


@pytest.mark.parametrize("key_of,payload,why", [
    (lambda: topics.ingest_uav("t1"), b"not json", "invalid UavPose"),
    (lambda: topics.ingest_uav("t1"), json.dumps({"kind": "uav_pose", "twin": "t1",
                                                 "t_s": 1.0, "position_m": [1, 2]}),
     "position_m"),
    (lambda: topics.ingest_uav("t1"), '{"kind":"uav_pose","twin":"t1","t_s":1.0,'
     '"position_m":[1,2,NaN]}', "position_m"),
    (lambda: topics.ingest_uav("t1"), encode_ingest(UavPose(twin="other", t_s=1.0,
                                                            position_m=[0, 0, 0])), "twin"),
    (lambda: topics.ingest_user("t1", 5), encode_ingest(UserPosition(
        twin="t1", t_s=1.0, user_id=5, position_m=[0, 0, 0])), "not one of the scenario"),
    (lambda: topics.ingest_user("t1", 0), encode_ingest(UserPosition(
        twin="t1", t_s=1.0, user_id=1, position_m=[0, 0, 0])), "on key"),
])
def test_a_bad_sample_is_dropped_and_counted(setup, caplog, key_of, payload, why):
    bus, mon, clock, notes = setup
    put(bus, key_of(), payload)  # no exception reaches the transport
    assert mon.counters["invalid"] == 1
    assert mon.uav() is None and mon.users() == [None, None]
    assert why in caplog.text


def test_an_older_sample_is_dropped(setup):
    bus, mon, clock, notes = setup
    put(bus, topics.ingest_uav("t1"), pose(5.0, x=1.0))
    put(bus, topics.ingest_uav("t1"), pose(4.0, x=9.0))
    assert mon.uav().position_m[0] == 1.0 and mon.counters["out_of_order"] == 1


def test_a_silent_feed_goes_stale_once_and_comes_back(setup):
    bus, mon, clock, notes = setup
    put(bus, topics.ingest_uav("t1"), pose(5.0))
    clock.t += 0.9
    assert mon.uav() is not None and mon.stale_feeds() == ["user 0", "user 1"]
    clock.t += 0.2
    assert mon.uav() is None and mon.check() == []  # said once
    assert mon.counters["went_stale"] == 1
    assert notes[-1] == "uav feed stale (no sample for 1 s)"
    put(bus, topics.ingest_uav("t1"), pose(6.5))
    assert mon.uav().t_s == 6.5 and notes[-1].startswith("uav feed live")


def test_bad_arguments():
    with pytest.raises(ValueError, match="twin"):
        IngestMonitor(None, "a/b", 1)
    with pytest.raises(ValueError, match="stale_after_s"):
        IngestMonitor(None, "t", 1, stale_after_s=0)
    with pytest.raises(ValueError, match="user_id"):
        topics.ingest_user("t", -1)
    with pytest.raises(MessageError):
        from uavris_common.ingest import decode_ingest
        decode_ingest(b'{"kind":"uav_pose"}', UavPose)
