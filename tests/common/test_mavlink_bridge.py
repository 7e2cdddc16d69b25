"""`uavris mavlink` against a pymavlink peer on loopback that plays the vehicle.

The peer sends heartbeats and positions over UDP like an autopilot (or SITL) talking to
a ground station; the bridge publishes UavPoses on the twin's ingest key, turns advice
into SET_POSITION_TARGET_LOCAL_NED inside the geofence only, reports a vehicle that
goes silent and stops commanding it. Replays of a .tlog and a CSV go through the same
conversion."""

from __future__ import annotations

import queue
import socket
import struct
import threading
import time

import pytest

pytest.importorskip("pymavlink")  # the [live] extra, in [dev]
from pymavlink import mavutil  # noqa: E402

from uavris_common import topics  # noqa: E402
from uavris_common.bus import InMemoryBus, InMemoryNetwork  # noqa: E402
from uavris_common.config import load_scenario  # noqa: E402
from uavris_common.geo import LocalFrame  # noqa: E402
from uavris_common.ingest import (  # noqa: E402
    Advice,
    BridgeStatus,
    UavPose,
    decode_ingest,
    encode_ingest,
)
from uavris_common.mavlink_bridge import (  # noqa: E402
    POSITION_ONLY_MASK,
    Geofence,
    MavlinkBridge,
    replay,
)

pytestmark = pytest.mark.timeout(60)
MAV = mavutil.mavlink


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout=10.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


class Vehicle:
    """A quadrotor autopilot: heartbeats at 10 Hz and one position message per beat,
    until ``silent`` is set; records the position targets it receives."""

    def __init__(self, port: int, kind: str = "local"):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=7,
                                               source_component=1, dialect="common")
        self.kind = kind
        self.silent = threading.Event()
        self.stop = threading.Event()
        self.targets: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self):
        boot = time.monotonic()
        while not self.stop.is_set():
            if not self.silent.is_set():
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR,
                                             MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
                ms = int((time.monotonic() - boot) * 1000)
                if self.kind == "local":  # 10 m north, 20 m east, 50 m up of home
                    self.conn.mav.local_position_ned_send(ms, 10.0, 20.0, -50.0, 1.0, 2.0, -0.5)
                else:  # 0.001 deg north, 0.002 deg east of (60, 25), 45 m above home
                    self.conn.mav.global_position_int_send(ms, 600_010_000, 250_020_000,
                                                           100_000, 45_000, 100, 200, -50, 0)
            msg = self.conn.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True,
                                       timeout=0.1)
            if msg is not None:
                self.targets.put(msg)

    def close(self):
        self.stop.set()
        self._thread.join(2)
        self.conn.close()


@pytest.fixture
def rig():
    net = InMemoryNetwork()
    port = free_udp_port()
    made = []

    def make(kind="local", frame=None, **kw):
        bus = InMemoryBus(net)
        seen = {"poses": [], "status": []}
        bus.subscribe(topics.ingest_uav("t1"),
                      lambda k, p: seen["poses"].append(decode_ingest(p, UavPose)))
        bus.subscribe(topics.ingest_bridge("t1"),
                      lambda k, p: seen["status"].append(decode_ingest(p, BridgeStatus)))
        frame = frame or LocalFrame(ned_origin_m=(100.0, 200.0, 0.0))
        fence = Geofence.of_scenario(load_scenario("paper-default"))
        bridge = MavlinkBridge(bus, "t1", frame, connect=f"udpin:127.0.0.1:{port}",
                               geofence=fence, **kw).start()
        vehicle = Vehicle(port, kind)
        made.append((bridge, vehicle))
        return bus, bridge, vehicle, seen

    yield make
    for bridge, vehicle in made:
        vehicle.close()
        bridge.close()


def test_local_positions_become_poses_in_the_scenario_frame(rig):
    bus, bridge, vehicle, seen = rig()
    wait_for(lambda: len(seen["poses"]) >= 3, what="poses")
    p = seen["poses"][-1]
    assert p.twin == "t1" and p.position_m == [120.0, 210.0, 50.0]  # home + (east, north, up)
    assert p.velocity_mps == [2.0, 1.0, 0.5]  # (east, north, up) of NED (1, 2, -0.5)
    assert p.source.startswith("mavlink:udpin:127.0.0.1:")
    wait_for(lambda: any(s.vehicle_alive for s in seen["status"]), what="alive status")


def test_global_positions_with_a_wgs84_origin(rig):
    frame = LocalFrame(60.0, 25.0, 0.0, ned_origin_m=(0.0, 0.0, 2.0))
    bus, bridge, vehicle, seen = rig("global", frame)
    wait_for(lambda: len(seen["poses"]) >= 2, what="poses")
    x, y, z = seen["poses"][-1].position_m
    # 0.001 deg of latitude / 0.002 deg of longitude at 60 deg N (WGS84, see test_geo.py)
    assert y == pytest.approx(111.412, abs=0.01) and x == pytest.approx(111.600, abs=0.01)
    assert z == pytest.approx(47.0)  # 45 m above home, home 2 m up in the scenario
    assert seen["poses"][-1].velocity_mps == pytest.approx([2.0, 1.0, 0.5])


def test_advice_inside_the_fence_is_sent_outside_refused(rig):
    bus, bridge, vehicle, seen = rig(command=True)
    wait_for(lambda: bridge.alive, what="heartbeat")
    bus.publish(topics.advice("t1"), encode_ingest(Advice(
        twin="t1", t_s=1.0, target_position_m=[250.0, 300.0, 100.0])), reliable_block=True)
    target = vehicle.targets.get(timeout=5)
    assert target.coordinate_frame == MAV.MAV_FRAME_LOCAL_NED
    assert target.type_mask == POSITION_ONLY_MASK
    assert (target.target_system, target.target_component) == (7, 1)
    assert (target.x, target.y, target.z) == (100.0, 150.0, -100.0)  # north, east, down of home
    bus.publish(topics.advice("t1"), encode_ingest(Advice(
        twin="t1", t_s=2.0, target_position_m=[250.0, 900.0, 100.0])), reliable_block=True)
    wait_for(lambda: bridge.counters["commands_refused"] == 1, what="refusal")
    with pytest.raises(queue.Empty):
        vehicle.targets.get(timeout=0.5)
    assert bridge.counters["commands_sent"] == 1


def test_without_command_advice_is_never_sent(rig):
    bus, bridge, vehicle, seen = rig(command=False)
    wait_for(lambda: bridge.alive, what="heartbeat")
    bus.publish(topics.advice("t1"), encode_ingest(Advice(
        twin="t1", t_s=1.0, target_position_m=[250.0, 300.0, 100.0])), reliable_block=True)
    with pytest.raises(queue.Empty):
        vehicle.targets.get(timeout=0.5)


def test_a_silent_vehicle_is_reported_and_no_longer_commanded(rig):
    bus, bridge, vehicle, seen = rig(command=True, silent_after_s=0.5)
    wait_for(lambda: bridge.alive, what="heartbeat")
    vehicle.silent.set()
    wait_for(lambda: not bridge.alive, what="silence")
    wait_for(lambda: any((not s.vehicle_alive) and s.reason and "silent" in s.reason
                         for s in seen["status"]), what="a status saying so")
    assert not seen["status"][-1].commanding
    bus.publish(topics.advice("t1"), encode_ingest(Advice(
        twin="t1", t_s=3.0, target_position_m=[250.0, 300.0, 100.0])), reliable_block=True)
    wait_for(lambda: bridge.counters["commands_refused"] == 1, what="refusal")
    with pytest.raises(queue.Empty):
        vehicle.targets.get(timeout=0.5)
    vehicle.silent.clear()  # heartbeats again: commanding resumes
    wait_for(lambda: bridge.alive, what="back")


def _bus_and_poses():
    net = InMemoryNetwork()
    bus = InMemoryBus(net)
    got = []
    bus.subscribe(topics.ingest_uav("t1"), lambda k, p: got.append(decode_ingest(p, UavPose)))
    return bus, got


def test_replay_of_a_tlog_goes_through_the_live_conversion(tmp_path):
    """A .tlog is 8 bytes of big-endian microseconds, then the MAVLink packet."""
    mav = MAV.MAVLink(None, srcSystem=7, srcComponent=1)
    path = tmp_path / "flight.tlog"
    with open(path, "wb") as f:
        for i in range(5):
            t_us = 1_700_000_000_000_000 + i * 500_000
            for msg in (MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, 3, 0, 0, 0, 3),
                        MAV.MAVLink_local_position_ned_message(i * 500, float(i), 0.0, -40.0,
                                                               2.0, 0.0, 0.0)):
                f.write(struct.pack(">Q", t_us) + msg.pack(mav))
    bus, got = _bus_and_poses()
    waits, now = [], [0.0]

    def sleep(s):
        waits.append(s)
        now[0] += s

    n = replay(path, bus, "t1", LocalFrame(ned_origin_m=(10.0, 20.0, 0.0)), speed=2.0,
               sleep=sleep, clock=lambda: now[0])
    assert n == 5 and [p.position_m for p in got] == [[10.0, 20.0 + i, 40.0] for i in range(5)]
    assert [p.t_s for p in got] == pytest.approx([1.7e9 + 0.5 * i for i in range(5)])
    assert waits == pytest.approx([0.25] * 4)  # 0.5 s apart in the log, twice real time
    assert got[0].source == "tlog:flight.tlog"


def test_replay_of_a_csv_and_its_errors(tmp_path):
    path = tmp_path / "poses.csv"
    path.write_text("t_s,x_m,y_m,z_m\n0.0,1,2,50\n1.0,2,3,50\n")
    bus, got = _bus_and_poses()
    assert replay(path, bus, "t1", LocalFrame(), speed=0) == 2
    assert [p.position_m for p in got] == [[1.0, 2.0, 50.0], [2.0, 3.0, 50.0]]
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_m,y_m\n0,1,2\n")
    with pytest.raises(ValueError, match="needs columns"):
        replay(bad, bus, "t1", LocalFrame(), speed=0)
    bad.write_text("t_s,x_m,y_m,z_m\n0,1,2,nan\n")
    with pytest.raises(ValueError, match="line 2"):
        replay(bad, bus, "t1", LocalFrame(), speed=0)


def test_the_cli_names_bad_input(capsys):
    from uavris_common.mavlink_bridge import main, replay_main

    with pytest.raises(SystemExit) as exc:
        main(["--twin", "a/b"])
    assert exc.value.code == 2 and "twin" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--twin", "t1", "--origin", "60"])
    assert "--origin" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        replay_main(["/nonexistent.tlog", "--twin", "t1"])
    assert "no such file" in capsys.readouterr().err


def test_the_stand_in_vehicle_script_circles_and_obeys_the_bridge(tmp_path):
    """scripts/mavlink_vehicle.py (what docs/telemetry.md has a user run instead of a
    drone) reaches the bridge, circles its home, and flies to a commanded target."""
    import math
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "mavlink_vehicle.py"
    port = free_udp_port()
    net = InMemoryNetwork()
    bus = InMemoryBus(net)
    poses = []
    bus.subscribe(topics.ingest_uav("t1"), lambda k, p: poses.append(decode_ingest(p, UavPose)))
    bridge = MavlinkBridge(bus, "t1", LocalFrame(ned_origin_m=(250.0, 250.0, 0.0)),
                           connect=f"udpin:127.0.0.1:{port}", command=True,
                           geofence=Geofence.of_scenario(load_scenario("paper-default")))
    bridge.start()
    proc = subprocess.Popen([sys.executable, str(script), "--port", str(port), "--seconds",
                             "20", "--speed-mps", "20", "--rate-hz", "20"])
    try:
        wait_for(lambda: len(poses) >= 10, 15, "poses from the script")
        r = [math.dist(p.position_m[:2], (250.0, 250.0)) for p in poses[:10]]
        # MAVLink carries float32 metres: equal to ~1e-5 m
        assert all(abs(v - 40.0) < 1e-3 for v in r) and poses[0].position_m[2] == 100.0, r
        bus.publish(topics.advice("t1"), encode_ingest(Advice(
            twin="t1", t_s=1.0, target_position_m=[300.0, 250.0, 100.0])), reliable_block=True)
        wait_for(lambda: bridge.counters["commands_sent"] == 1, 5, "the command")
        wait_for(lambda: math.dist(poses[-1].position_m, (300.0, 250.0, 100.0)) < 0.5, 15,
                 "the vehicle at the target")
    finally:
        proc.terminate()
        proc.wait(5)
        bridge.close()
