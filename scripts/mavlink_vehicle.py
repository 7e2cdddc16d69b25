#!/usr/bin/env python3
"""A stand-in MAVLink vehicle on loopback, for trying the live twin without a drone.

It talks to a ground station the way an autopilot or SITL does (UDP to 127.0.0.1:14550
by default): heartbeats and LOCAL_POSITION_NED at ``--rate-hz``. It circles its home at
``--radius-m`` and ``--speed-mps``, ``--altitude-m`` up, until it receives a
SET_POSITION_TARGET_LOCAL_NED (what `uavris mavlink --command` sends from the twin's
advice); then it flies straight to the newest target at ``--speed-mps`` and holds there.

    python scripts/mavlink_vehicle.py                   # until Ctrl-C
    python scripts/mavlink_vehicle.py --seconds 30 --port 14550

See docs/telemetry.md (Ingest) for the whole loop with `uavris mavlink` and a shadow run.
"""

from __future__ import annotations

import argparse
import math
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--port", type=int, default=14550, help="the ground station's UDP port")
    p.add_argument("--radius-m", type=float, default=40.0)
    p.add_argument("--speed-mps", type=float, default=5.0)
    p.add_argument("--altitude-m", type=float, default=100.0)
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--seconds", type=float, default=None, help="stop after this long")
    args = p.parse_args(argv)
    if not (args.radius_m > 0 and args.speed_mps > 0 and args.rate_hz > 0):
        p.error("--radius-m, --speed-mps and --rate-hz must be > 0")
    from pymavlink import mavutil

    mav = mavutil.mavlink
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{args.port}", source_system=1,
                                      source_component=1, dialect="common")
    dt = 1.0 / args.rate_hz
    north, east, down = args.radius_m, 0.0, -args.altitude_m
    angle, target = 0.0, None
    t0 = time.monotonic()
    try:
        while args.seconds is None or time.monotonic() - t0 < args.seconds:
            msg = conn.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=False)
            if msg is not None:
                target = (msg.x, msg.y, msg.z)
            if target is None:  # circle the home
                angle += args.speed_mps * dt / args.radius_m
                new = (args.radius_m * math.cos(angle), args.radius_m * math.sin(angle), down)
            else:  # fly to the target, then hold
                d = [t - c for t, c in zip(target, (north, east, down))]
                dist = math.sqrt(sum(v * v for v in d))
                step = min(dist, args.speed_mps * dt)
                new = tuple(c + (v / dist * step if dist > 0 else 0.0)
                            for c, v in zip((north, east, down), d))
            vel = [(a - b) / dt for a, b in zip(new, (north, east, down))]
            north, east, down = new
            ms = int((time.monotonic() - t0) * 1000)
            conn.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    0, 0, mav.MAV_STATE_ACTIVE)
            conn.mav.local_position_ned_send(ms, north, east, down, *vel)
            time.sleep(dt)
    except KeyboardInterrupt:
        pass
    finally:
        conn.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
