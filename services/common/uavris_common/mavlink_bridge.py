"""`uavris mavlink`: a MAVLink vehicle (real or SITL) as the twin's UAV feed.

The bridge reads the vehicle's position (GLOBAL_POSITION_INT with a WGS84 ``--origin``,
else LOCAL_POSITION_NED) and publishes it as a :class:`~uavris_common.ingest.UavPose`
on ``uavris/ingest/{twin}/uav``, in the scenario's frame (``uavris_common.geo``). Once
a second it publishes a :class:`~uavris_common.ingest.BridgeStatus` (is the vehicle
alive, how old its last heartbeat is, what was sent and refused).

Only with ``--command`` does it talk back: each :class:`~uavris_common.ingest.Advice`
on ``uavris/advice/{twin}`` becomes a SET_POSITION_TARGET_LOCAL_NED (position only,
MAV_FRAME_LOCAL_NED) to the vehicle, if the target lies inside the geofence (the
scenario's area, and an altitude band); one outside is refused and counted. A vehicle
whose heartbeats stop for ``--silent-after-s`` is reported (a log line, a BridgeStatus
with the reason) and nothing is sent to it until its heartbeats come back.

The replay of a recorded flight (:func:`replay`; `uavris replay-flight`) reads a
MAVLink telemetry log (``.tlog``) or a CSV of poses and publishes through the same
conversion (:func:`pose_from_mavlink`) as the live feed, paced by the log's times.

pymavlink is imported when a bridge or a replay starts (``pip install .[live]``).
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import topics
from .geo import LocalFrame
from .ingest import Advice, BridgeStatus, UavPose, decode_ingest, encode_ingest
from .messages import MessageError

log = logging.getLogger(__name__)

DEFAULT_CONNECT = "udpin:127.0.0.1:14550"
DEFAULT_SILENT_AFTER_S = 3.0
STATUS_PERIOD_S = 1.0
# SET_POSITION_TARGET_LOCAL_NED type_mask: ignore velocity (8|16|32), acceleration
# (64|128|256), yaw (1024) and yaw rate (2048): a position target only
POSITION_ONLY_MASK = 0b0000_1101_1111_1000
MAV_FRAME_LOCAL_NED = 1
POSE_TYPES = ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")


@dataclass(frozen=True)
class Geofence:
    """Where a commanded target may lie: a box in the scenario's frame (metres)."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    z_min_m: float
    z_max_m: float

    @classmethod
    def of_scenario(cls, scenario, z_min_m: float | None = None,
                    z_max_m: float | None = None) -> Geofence:
        """The scenario's area; altitudes default to UMi-AV's (22.5, 300] m band."""
        a = scenario.area
        return cls(a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m,
                   22.5 if z_min_m is None else z_min_m, 300.0 if z_max_m is None else z_max_m)

    def refuses(self, p: list[float]) -> str | None:
        """Why ``p`` is outside (None when inside)."""
        x, y, z = p
        for name, v, lo, hi in (("x", x, self.x_min_m, self.x_max_m),
                                ("y", y, self.y_min_m, self.y_max_m),
                                ("z", z, self.z_min_m, self.z_max_m)):
            if not lo <= v <= hi:
                return f"{name} = {v:g} m outside [{lo:g}, {hi:g}] m"
        return None


def pose_from_mavlink(msg: Any, frame: LocalFrame, twin: str, t_s: float,
                      source: str) -> UavPose | None:
    """The UavPose of one GLOBAL_POSITION_INT / LOCAL_POSITION_NED message (None for
    another type, or GLOBAL_POSITION_INT without a WGS84 origin).

    GLOBAL_POSITION_INT: x, y from lat/lon (degE7); z from ``relative_alt`` (mm above the
    vehicle's home) plus the home's height in the scenario (``frame.ned_origin_m[2]``);
    velocities in cm/s NED. LOCAL_POSITION_NED: metres and m/s NED from the home.
    """
    kind = msg.get_type()
    if kind == "GLOBAL_POSITION_INT":
        if not frame.has_geodetic_origin:
            return None
        x, y, _ = frame.from_wgs84(msg.lat * 1e-7, msg.lon * 1e-7, 0.0)
        z = frame.ned_origin_m[2] + msg.relative_alt * 1e-3
        vel = [msg.vy * 1e-2, msg.vx * 1e-2, -msg.vz * 1e-2]
    elif kind == "LOCAL_POSITION_NED":
        x, y, z = frame.from_ned(msg.x, msg.y, msg.z)
        vel = [msg.vy, msg.vx, -msg.vz]
    else:
        return None
    pos = [float(x), float(y), float(z)]
    if not all(math.isfinite(v) for v in pos + vel):
        return None
    return UavPose(twin=twin, t_s=float(t_s), position_m=pos,
                   velocity_mps=[float(v) for v in vel], source=source)


class MavlinkBridge:
    """One vehicle link (see the module docstring). ``start()`` runs it on a thread,
    ``close()`` stops it; ``counters`` and :meth:`status` say how it goes."""

    def __init__(self, bus, twin: str, frame: LocalFrame, *, connect: str = DEFAULT_CONNECT,
                 command: bool = False, geofence: Geofence | None = None,
                 silent_after_s: float = DEFAULT_SILENT_AFTER_S, source_system: int = 255,
                 clock=time.monotonic, wall=time.time):
        from pymavlink import mavutil

        if command and geofence is None:
            raise ValueError("--command needs a geofence (the scenario's area)")
        if not silent_after_s > 0:
            raise ValueError(f"silent_after_s must be > 0, got {silent_after_s!r}")
        self.bus, self.twin, self.frame = bus, topics.validate_id(twin, "twin"), frame
        self.connect, self.command, self.geofence = connect, bool(command), geofence
        self.silent_after_s = float(silent_after_s)
        self.clock, self.wall = clock, wall
        self.conn = mavutil.mavlink_connection(connect, source_system=source_system,
                                               dialect="common")
        self._mavutil = mavutil
        self.counters = {"poses_published": 0, "commands_sent": 0, "commands_refused": 0,
                         "advice_invalid": 0, "went_silent": 0}
        self.vehicle: tuple[int, int] | None = None  # (system, component) of its heartbeat
        self._last_heartbeat: float | None = None
        self.alive = False
        self.reason: str | None = "no heartbeat yet"
        self._advice: queue.Queue[Advice] = queue.Queue(maxsize=16)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="mavlink bridge")
        self._handles = []
        if self.command:
            self._handles.append(bus.subscribe(topics.advice(self.twin), self._on_advice))

    # -- advice (transport callback) -------------------------------------------------
    def _on_advice(self, key: str, payload: bytes) -> None:
        try:
            msg = decode_ingest(payload, Advice)
        except MessageError as exc:
            self.counters["advice_invalid"] += 1
            log.warning("advice dropped: %s", exc)
            return
        try:
            self._advice.put_nowait(msg)
        except queue.Full:  # the loop is behind: the newest advice wins
            try:
                self._advice.get_nowait()
            except queue.Empty:
                pass
            self._advice.put_nowait(msg)

    # -- the loop ----------------------------------------------------------------------
    def start(self) -> MavlinkBridge:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(5.0)
        for h in self._handles:
            h.close()
        self._handles = []
        try:
            self.conn.close()
        except OSError:
            pass

    def status(self) -> BridgeStatus:
        age = None if self._last_heartbeat is None else self.clock() - self._last_heartbeat
        return BridgeStatus(twin=self.twin, t_s=self.wall(), connection=self.connect,
                            vehicle_alive=self.alive, heartbeat_age_s=age,
                            poses_published=self.counters["poses_published"],
                            commanding=self.command and self.alive,
                            commands_sent=self.counters["commands_sent"],
                            commands_refused=self.counters["commands_refused"],
                            reason=self.reason)

    def _publish_status(self) -> None:
        self.bus.publish(topics.ingest_bridge(self.twin), encode_ingest(self.status()),
                         reliable_block=False)

    def _check_alive(self) -> None:
        if self._last_heartbeat is None:
            return
        age = self.clock() - self._last_heartbeat
        if self.alive and age > self.silent_after_s:
            self.alive = False
            self.counters["went_silent"] += 1
            self.reason = (f"vehicle silent: no heartbeat for {age:.1f} s"
                           + ("; commanding stopped" if self.command else ""))
            log.warning("%s: %s", self.connect, self.reason)
            self._publish_status()

    def _heartbeat(self, msg) -> None:
        if msg.type == self._mavutil.mavlink.MAV_TYPE_GCS:
            return  # another ground station, not the vehicle
        self.vehicle = (msg.get_srcSystem(), msg.get_srcComponent())
        self._last_heartbeat = self.clock()
        if not self.alive:
            self.alive = True
            self.reason = None
            log.info("%s: vehicle %d/%d alive", self.connect, *self.vehicle)
            self._publish_status()

    def _send_target(self, advice: Advice) -> None:
        if not self.alive or self.vehicle is None:
            self.counters["commands_refused"] += 1
            log.warning("advice not sent: %s", self.reason or "vehicle not alive")
            return
        why = self.geofence.refuses(advice.target_position_m)
        if why is not None:
            self.counters["commands_refused"] += 1
            log.warning("advice refused by the geofence: %s", why)
            return
        north, east, down = self.frame.to_ned(*advice.target_position_m)
        self.conn.mav.set_position_target_local_ned_send(
            0, self.vehicle[0], self.vehicle[1], MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            north, east, down, 0, 0, 0, 0, 0, 0, 0, 0)
        self.counters["commands_sent"] += 1

    def _loop(self) -> None:
        mav = self._mavutil.mavlink
        next_status = 0.0
        next_gcs_heartbeat = 0.0
        while not self._stop.is_set():
            now = self.clock()
            if now >= next_gcs_heartbeat:  # we are a ground station to the vehicle
                try:
                    self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                                 0, 0, 0)
                except OSError:
                    pass  # udpin before the vehicle's first packet: nowhere to send yet
                next_gcs_heartbeat = now + 1.0
            try:
                msg = self.conn.recv_match(type=["HEARTBEAT", *POSE_TYPES], blocking=True,
                                           timeout=0.1)
            except OSError as exc:
                log.warning("%s: %s", self.connect, exc)
                msg = None
            if msg is not None:
                kind = msg.get_type()
                if kind == "HEARTBEAT":
                    self._heartbeat(msg)
                elif self._wanted(kind):
                    pose = pose_from_mavlink(msg, self.frame, self.twin, self.wall(),
                                             f"mavlink:{self.connect}")
                    if pose is not None:
                        self.bus.publish(topics.ingest_uav(self.twin), encode_ingest(pose),
                                         reliable_block=False)
                        self.counters["poses_published"] += 1
            self._check_alive()
            while True:
                try:
                    advice = self._advice.get_nowait()
                except queue.Empty:
                    break
                self._send_target(advice)
            if self.clock() >= next_status:
                self._publish_status()
                next_status = self.clock() + STATUS_PERIOD_S

    def _wanted(self, kind: str) -> bool:
        # one position source: the WGS84 one when the frame has an origin for it
        return kind == ("GLOBAL_POSITION_INT" if self.frame.has_geodetic_origin
                        else "LOCAL_POSITION_NED")


# --- replay --------------------------------------------------------------------------

def _csv_poses(path: Path, twin: str):
    """(t_s, UavPose) of a CSV with columns t_s, x_m, y_m, z_m (and optional vx_mps,
    vy_mps, vz_mps), in the scenario's frame."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        need = {"t_s", "x_m", "y_m", "z_m"}
        if not need <= set(reader.fieldnames or ()):
            raise ValueError(f"{path}: needs columns {sorted(need)}, has {reader.fieldnames}")
        for n, row in enumerate(reader, start=2):
            try:
                vel = None
                if all(row.get(k) not in (None, "") for k in ("vx_mps", "vy_mps", "vz_mps")):
                    vel = [float(row[k]) for k in ("vx_mps", "vy_mps", "vz_mps")]
                pose = UavPose(twin=twin, t_s=float(row["t_s"]),
                               position_m=[float(row[k]) for k in ("x_m", "y_m", "z_m")],
                               velocity_mps=vel, source=f"csv:{path.name}")
            except (ValueError, TypeError) as exc:
                raise ValueError(f"{path} line {n}: {exc}") from None
            yield pose.t_s, pose


def _tlog_poses(path: Path, twin: str, frame: LocalFrame):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    wanted = "GLOBAL_POSITION_INT" if frame.has_geodetic_origin else "LOCAL_POSITION_NED"
    try:
        while True:
            msg = conn.recv_match(type=[wanted], blocking=False)
            if msg is None:
                return
            t_s = float(getattr(msg, "_timestamp", 0.0))
            pose = pose_from_mavlink(msg, frame, twin, t_s, f"tlog:{path.name}")
            if pose is not None:
                yield t_s, pose
    finally:
        conn.close()


def replay(path: Path | str, bus, twin: str, frame: LocalFrame, *, speed: float = 1.0,
           sleep=time.sleep, clock=time.monotonic) -> int:
    """Publish a recorded flight's poses on the ingest key at the log's pace (``speed``
    times faster; 0: as fast as possible). Returns the poses published."""
    path = Path(path)
    if not speed >= 0:
        raise ValueError(f"speed must be >= 0, got {speed!r}")
    poses = _csv_poses(path, twin) if path.suffix.lower() == ".csv" \
        else _tlog_poses(path, twin, frame)
    key = topics.ingest_uav(twin)
    start_log = start_wall = None
    n = 0
    for t_s, pose in poses:
        if start_log is None:
            start_log, start_wall = t_s, clock()
        elif speed > 0:
            wait = (t_s - start_log) / speed - (clock() - start_wall)
            if wait > 0:
                sleep(wait)
        bus.publish(key, encode_ingest(pose), reliable_block=True)
        n += 1
    return n


# --- the commands ----------------------------------------------------------------------

def _triple(text: str, flag: str, n_min: int = 2) -> tuple[float, ...]:
    try:
        parts = tuple(float(v) for v in text.split(","))
    except ValueError:
        parts = ()
    if not n_min <= len(parts) <= 3 or not all(math.isfinite(v) for v in parts):
        raise argparse.ArgumentTypeError(f"{flag} wants {n_min} or 3 comma-separated numbers, "
                                         f"got {text!r}")
    return parts


def _frame_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--twin", required=True, help="the twin's id (the ingest keys' chunk)")
    p.add_argument("--origin", metavar="LAT,LON[,ALT]",
                   type=lambda t: _triple(t, "--origin"),
                   help="WGS84 point of the scenario's (0, 0): use GLOBAL_POSITION_INT")
    p.add_argument("--home", metavar="X,Y[,Z]", type=lambda t: _triple(t, "--home"),
                   default=(0.0, 0.0), help="scenario coordinates (m) of the vehicle's home "
                   "(its NED origin); Z: the home's height")


def _frame(args) -> LocalFrame:
    home = tuple(args.home) + (0.0,) * (3 - len(args.home))
    if args.origin is None:
        return LocalFrame(ned_origin_m=home)
    lat, lon, *alt = args.origin
    return LocalFrame(lat, lon, alt[0] if alt else 0.0, ned_origin_m=home)


def _open_bus():
    from .control.process import open_bus
    from .settings import Settings

    return open_bus(Settings())


def main(argv: list[str] | None = None) -> int:
    """`uavris mavlink`: bridge a MAVLink vehicle into the twin."""
    from .config import ScenarioError, load_scenario

    p = argparse.ArgumentParser(prog="uavris mavlink", description=__doc__.split("\n")[0])
    p.add_argument("--connect", default=DEFAULT_CONNECT,
                   help=f"pymavlink connection string (default {DEFAULT_CONNECT})")
    p.add_argument("--scenario", default="paper-default",
                   help="its area is the geofence of --command")
    _frame_args(p)
    p.add_argument("--command", action="store_true",
                   help="send the advice on uavris/advice/TWIN to the vehicle")
    p.add_argument("--min-alt-m", type=float, default=None)
    p.add_argument("--max-alt-m", type=float, default=None)
    p.add_argument("--silent-after-s", type=float, default=DEFAULT_SILENT_AFTER_S)
    args = p.parse_args(argv)
    try:
        topics.validate_id(args.twin, "--twin")
        scenario = load_scenario(args.scenario)
        frame = _frame(args)
        fence = Geofence.of_scenario(scenario, args.min_alt_m, args.max_alt_m)
    except (ValueError, ScenarioError) as exc:
        p.error(str(exc))
    logging.basicConfig(level=logging.INFO,
                        format="%(asctime)s mavlink %(levelname)s %(message)s")
    bus = _open_bus()
    try:
        bridge = MavlinkBridge(bus, args.twin, frame, connect=args.connect,
                               command=args.command, geofence=fence,
                               silent_after_s=args.silent_after_s).start()
    except (ValueError, OSError) as exc:
        bus.close()
        print(f"uavris mavlink: {exc}", file=sys.stderr)
        return 1
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        return 0
    finally:
        bridge.close()
        bus.close()


def replay_main(argv: list[str] | None = None) -> int:
    """`uavris replay-flight`: publish a recorded flight as the twin's UAV feed."""
    
    p = argparse.ArgumentParser(prog="uavris replay-flight",
                                description="Publish a .tlog or CSV flight on the ingest key.")
    p.add_argument("file", type=Path, help="a MAVLink .tlog, or a CSV (t_s,x_m,y_m,z_m)")
    _frame_args(p)
    p.add_argument("--speed", type=float, default=1.0, help="times real time (0: at once)")
    args = p.parse_args(argv)
    if not args.file.is_file():
        p.error(f"{args.file}: no such file")
    try:
        topics.validate_id(args.twin, "--twin")
        frame = _frame(args)
    except ValueError as exc:
        p.error(str(exc))
    bus = _open_bus()
    try:
        n = replay(args.file, bus, args.twin, frame, speed=args.speed)
    except ValueError as exc:
        print(f"uavris replay-flight: {exc}", file=sys.stderr)
        return 1
    finally:
        bus.close()
    print(f"published {n} poses on {topics.ingest_uav(args.twin)}")
    return 0
