"""A sim node's shadow run: the world follows a live vehicle's feed, in real time.

With ``RunRequest.shadow_twin`` the simulator takes the UAV's and the users' positions
from the twin's ingest keys (``uavris_common.ingest``) instead of its mobility models:
each reset and each slot waits for the slot's due time (one ``slot_s`` after the last,
on the node's clock) and a live UAV pose, then runs ``world.shadow``'s slot at the
newest positions (a user without a live feed moves by the simulator's own mobility).
Everything else of the run is as usual: the agent answers every State, telemetry, the
MCAP episode logs, checkpoints. The agent's move is not flown; it becomes the
:class:`~uavris_common.ingest.Advice` on ``uavris/advice/{twin}`` (where it would fly
the UAV next), which ``uavris mavlink --command`` can send to the vehicle.

While no UAV pose is live the run waits (stop requests still end it) and says so once
(``on_notice``: a Status reason), and again when the feed is back.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from uavris_common import topics
from uavris_common.ingest import Advice, IngestMonitor, encode_ingest

from .physics.rng import BatchRng
from .world import WorldParams, WorldState, step_world
from .world.shadow import advised_position

__all__ = ["ShadowFeed"]

WAIT_NOTICE_AFTER_S = 2.0  # say the run waits for the vehicle after this long
POLL_S = 0.01


class ShadowFeed:
    """Positions and pacing of one shadow run (see the module docstring).

    Args:
        bus: the node's bus.
        twin: the twin whose ingest keys feed the run.
        params: the run's WorldParams (K users, the slot length).
        run_id: put in the advice.
        check: raises to end the wait (the worker's ``check``: a stop, a lost peer).
        on_notice: called with one line when the run starts or stops waiting for the feed.
    """

    def __init__(self, bus, twin: str, params: WorldParams, run_id: str, *,
                 check: Callable[[], None], on_notice: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, sleep=time.sleep):
        self.bus, self.twin, self.params, self.run_id = bus, twin, params, run_id
        self.check, self.on_notice, self.clock, self.sleep = check, on_notice, clock, sleep
        self.slot_s = float(params.slot_s)
        self.monitor = IngestMonitor(bus, twin, params.num_users,
                                     stale_after_s=max(2.0, 3 * self.slot_s))
        self._due: float | None = None
        self._waiting = False
        self.advice_sent = 0
        self.slots = 0

    def close(self) -> None:
        self.monitor.close()

    def _say(self, text: str) -> None:
        if self.on_notice is not None:
            self.on_notice(text)

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(UAV (1, 2), users (1, K, 2), NaN where not live) at the slot's due time."""
        t0 = self.clock()
        while True:
            self.check()
            now = self.clock()
            pose = self.monitor.uav()
            if pose is not None and (self._due is None or now >= self._due):
                break
            if pose is None and not self._waiting and now - t0 >= WAIT_NOTICE_AFTER_S:
                self._waiting = True
                self._say(f"shadow run waiting for the UAV feed on "
                          f"{topics.ingest_uav(self.twin)} (no live pose)")
            wait = POLL_S if self._due is None or pose is None else self._due - now
            self.sleep(min(max(wait, 0.0), POLL_S))
        if self._waiting:
            self._waiting = False
            self._say(f"shadow run following the UAV feed again (t = {pose.t_s:.3f} s)")
        self._due = now + self.slot_s if self._due is None else max(self._due + self.slot_s,
                                                                      now)
        uav = np.asarray(pose.position_m[:2], dtype=np.float64).reshape(1, 2)
        users = np.full((1, self.params.num_users, 2), np.nan)
        for k, p in enumerate(self.monitor.users()):
            if p is not None:
                users[0, k] = p.position_m[:2]
        self.slots += 1
        return uav, users

    def advise(self, state: WorldState, actions: np.ndarray, rng: BatchRng) -> None:
        """Publish where the agent's move would take the UAV from ``state``, and what
        the next slot would give if the vehicle flew it (a simulated slot on a copy of
        the streams: the shadow slot's own draws are untouched)."""
        target = advised_position(state, actions, self.params)[0]
        what_if = BatchRng(rng.keys.copy(), rng.counters.copy())
        _, out = step_world(state, actions, self.params, what_if)
        info = out.info
        sat = np.asarray(info["satisfied"], dtype=bool)
        predicted = {
            "satisfied_fraction": float(sat.mean()),
            "sum_rate_mbps": float(np.asarray(info["sum_rate_bps"])[0]) / 1e6,
            "energy_j": float(np.asarray(info["energy_j"])[0]),
            "propulsion_power_w": float(np.asarray(info["propulsion_power_w"])[0]),
        }
        msg = Advice(twin=self.twin, t_s=time.time(), target_position_m=[float(v) for v in
                                                                          target],
                     run_id=self.run_id, note=f"action {np.asarray(actions)[0].tolist()}",
                     predicted=predicted)
        self.bus.publish(topics.advice(self.twin), encode_ingest(msg), reliable_block=False)
        self.advice_sent += 1
