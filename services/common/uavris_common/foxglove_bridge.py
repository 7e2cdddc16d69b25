"""``uavris foxglove``: a run's live Zenoh telemetry, served to Foxglove / Lichtblick.

Subscribes to ``uavris/runs/*/telemetry`` (or one run's) and serves it over the Foxglove
WebSocket protocol with the official ``foxglove-sdk`` on ``ws://127.0.0.1:8765``:

* ``/scene`` - ``foxglove.SceneUpdate`` (Foxglove's own JSON schema, vendored) of env 0,
  built by the same function as the MCAP files' ``/scene`` (``uavris_common.scene.
  telemetry_scene``); the static entities (buildings, RIS) come from the gateway's
  ``GET /runs/{id}/scene`` and are sent with the first scene of each episode and again
  whenever a client subscribes to ``/scene`` (lifetime 0: they stay until replaced);
* ``/rates`` (per-user rate and R_min, bit/s and Mbit/s), ``/power`` (propulsion and
  radiated power, W; energy of the slot, J) and ``/reward`` - small JSON messages of
  env 0 for Foxglove's Plot panel (e.g. ``/rates.rates_mbps[0]``).

The bridge follows one run: ``--run``, else the first run whose telemetry arrives, and
then a newer one once the followed run has been silent for ``--switch-after`` seconds.
The Zenoh callback only queues the raw sample (bounded, the oldest dropped: telemetry is
lossy by design and the bridge must never hold up the router); a worker thread decodes
and publishes. Scenes go out at most ``--max-scene-hz`` per second (plots get every
sample); the log time of a live message is the wall clock.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from . import topics
from .messages import MessageError, Telemetry, decode_json
from .scene import advice_entity, scene_update_schema, telemetry_scene

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
QUEUE_SIZE = 256

_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": _NUM}
_HEAD = {"run_id": {"type": "string"}, "episode": {"type": "integer"},
         "step": {"type": "integer"}}


def _plot_schema(title: str, description: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object",
            "properties": {**_HEAD, **props}, "required": [*_HEAD, *props]}


RATES_SCHEMA = _plot_schema("uavris.Rates", "Per-user rate of env 0 against R_min", {
    "rates_bps": _NUMS, "rates_mbps": _NUMS, "rate_min_bps": _NUM, "rate_min_mbps": _NUM,
    "satisfied": {"type": "array", "items": {"type": "boolean"}},
    "satisfied_fraction": _NUM})
POWER_SCHEMA = _plot_schema("uavris.Power", "UAV power of env 0 in the slot", {
    "propulsion_power_w": _NUM, "tx_power_w": _NUM, "energy_j": _NUM})
REWARD_SCHEMA = _plot_schema("uavris.Reward", "Reward of env 0 for the slot's action", {
    "reward": _NUM})
ADVICE_SCHEMA = {"title": "uavris.Advice", "type": "object",
                 "description": "A shadow run's advice and its predicted next slot",
                 "properties": {"run_id": {"type": "string"}, "twin": {"type": "string"},
                                "target_position_m": _NUMS, "satisfied_fraction": _NUM,
                                "sum_rate_mbps": _NUM, "energy_j": _NUM,
                                "propulsion_power_w": _NUM},
                 "required": ["run_id", "twin", "target_position_m"]}

StaticFetch = Callable[[str], "list[dict[str, Any]] | None"]


def gateway_static_fetch(api_url: str, timeout_s: float = 5.0) -> StaticFetch:
    """``run_id -> static entities`` from the gateway's ``GET /runs/{id}/scene``."""
    import httpx

    base = api_url.rstrip("/")

    def fetch(run_id: str) -> list[dict[str, Any]] | None:
        try:
            r = httpx.get(f"{base}/runs/{topics.validate_id(run_id, 'run_id')}/scene",
                          timeout=timeout_s)
            r.raise_for_status()
            return list(r.json()["entities"])
        except (httpx.HTTPError, ValueError, KeyError) as exc:
            log.warning("no static scene for run %s from %s: %s", run_id, base, exc)
            return None
    return fetch


class Bridge:
    """Telemetry samples in (any thread), Foxglove channels out (the worker thread).

    ``context``: the foxglove ``Context`` the channels log to (the server's).
    ``static_fetch``: run id -> static entities (None: not available now; retried).
    """

    def __init__(self, context: Any, static_fetch: StaticFetch | None, *,
                 run_id: str | None = None, max_scene_hz: float = 20.0,
                 switch_after_s: float = 3.0, retry_static_s: float = 10.0):
        import foxglove

        if max_scene_hz <= 0:
            raise ValueError(f"max_scene_hz must be > 0, got {max_scene_hz!r}")
        self.fixed_run = topics.validate_id(run_id, "run_id") if run_id else None
        self.static_fetch = static_fetch
        self.min_scene_gap_s = 1.0 / float(max_scene_hz)
        self.switch_after_s = float(switch_after_s)
        self.retry_static_s = float(retry_static_s)
        self.scene = foxglove.Channel("/scene", schema=scene_update_schema(), context=context)
        self.rates = foxglove.Channel("/rates", schema=RATES_SCHEMA, context=context)
        self.power = foxglove.Channel("/power", schema=POWER_SCHEMA, context=context)
        self.reward = foxglove.Channel("/reward", schema=REWARD_SCHEMA, context=context)
        self.advice = foxglove.Channel("/advice", schema=ADVICE_SCHEMA, context=context)
        self._advice: dict[str, list[float]] = {}  # run id -> its newest advised position
        self._queue: deque[bytes] = deque(maxlen=QUEUE_SIZE)
        self._ready = threading.Event()
        self._stop = threading.Event()
        self.dropped = 0
        self.published = {"scene": 0, "plots": 0}
        self.run_id: str | None = self.fixed_run
        self._last_seen = 0.0
        self._static: list[dict[str, Any]] | None = None
        self._static_tried = -float("inf")
        self._send_static = True
        self._last_scene = -float("inf")
        self._thread = threading.Thread(target=self._work, name="foxglove-bridge", daemon=True)

    # -- input (zenoh thread) ----------------------------------------------------------

    def on_advice(self, _key: str, payload: bytes) -> None:
        """A shadow run's advice (uavris/advice/*): drawn into that run's next scenes, and
        logged on /advice for plots (the predicted slot)."""
        from .ingest import Advice, decode_ingest

        try:
            adv = decode_ingest(payload, Advice)
        except MessageError as exc:
            log.warning("malformed advice dropped: %s", exc)
            return
        if adv.run_id is None:
            return
        if len(self._advice) > 64 and adv.run_id not in self._advice:
            self._advice.clear()  # bounded: old runs are forgotten
        self._advice[adv.run_id] = list(adv.target_position_m)
        if adv.run_id == self.run_id:
            self.advice.log({"run_id": adv.run_id, "twin": adv.twin,
                             "target_position_m": list(adv.target_position_m),
                             **(adv.predicted or {})}, log_time=time.time_ns())

    def on_sample(self, _key: str, payload: bytes) -> None:
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append(payload)
        self._ready.set()

    def resend_static(self) -> None:
        """A client subscribed to /scene: the next scene carries the static entities."""
        self._send_static = True

    # -- worker ------------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._ready.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def _work(self) -> None:
        while not self._stop.is_set():
            self._ready.wait(0.5)
            self._ready.clear()
            while self._queue and not self._stop.is_set():
                payload = self._queue.popleft()
                try:
                    self.handle(decode_json(payload, Telemetry))
                except MessageError as exc:
                    log.warning("malformed telemetry dropped: %s", exc)
                except Exception:  # noqa: BLE001 - one bad sample must not end the bridge
                    log.exception("telemetry sample not published")

    def _follow(self, tel: Telemetry, now: float) -> bool:
        if self.fixed_run is not None:
            return tel.run_id == self.fixed_run
        if self.run_id != tel.run_id:
            if self.run_id is not None and now - self._last_seen < self.switch_after_s:
                return False  # the followed run is still going
            log.info("following run %s", tel.run_id)
            self.run_id = tel.run_id
            self._static = None
            self._static_tried = -float("inf")
            self._send_static = True
        self._last_seen = now
        return True

    def _static_entities(self, now: float) -> list[dict[str, Any]] | None:
        if self._static is None and self.static_fetch is not None \
                and now - self._static_tried >= self.retry_static_s:
            self._static_tried = now
            self._static = self.static_fetch(self.run_id)
            if self._static is not None:
                self._send_static = True
        return self._static

    def handle(self, tel: Telemetry) -> None:
        """Publish one Telemetry sample (worker thread; tests call it directly)."""
        now = time.monotonic()
        if not self._follow(tel, now):
            return
        t_ns = time.time_ns()
        head = {"run_id": tel.run_id, "episode": tel.episode, "step": tel.step}
        rates = [float(r) for r in tel.rates_bps[0]]
        sat = [bool(s) for s in tel.satisfied[0]]
        self.rates.log({**head, "rates_bps": rates, "rates_mbps": [r / 1e6 for r in rates],
                        "rate_min_bps": tel.rate_min_bps, "rate_min_mbps": tel.rate_min_bps / 1e6,
                        "satisfied": sat,
                        "satisfied_fraction": sum(sat) / len(sat) if sat else 0.0},
                       log_time=t_ns)
        self.power.log({**head, "propulsion_power_w": tel.propulsion_power_w[0],
                        "tx_power_w": tel.tx_power_w[0], "energy_j": tel.energy_j[0]},
                       log_time=t_ns)
        self.reward.log({**head, "reward": tel.reward[0]}, log_time=t_ns)
        self.published["plots"] += 1
        static = self._static_entities(now)
        with_static = static is not None and (self._send_static or tel.step == 0)
        if not with_static and tel.step != 0 and now - self._last_scene < self.min_scene_gap_s:
            return
        self._last_scene = now
        if with_static:
            self._send_static = False
        scene = telemetry_scene(tel, timestamp_ns=t_ns, static=static if with_static else None)
        target = self._advice.get(tel.run_id)
        if target is not None:
            scene["entities"].append(advice_entity(tel.uav_position_m[0], target,
                                                   timestamp_ns=t_ns))
        self.scene.log(scene, log_time=t_ns)
        self.published["scene"] += 1


def _listener(bridge: Bridge) -> Any:
    from foxglove import ServerListener

    class _Listener(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            if channel.topic == "/scene":
                bridge.resend_static()
    return _Listener()


def main(argv: list[str] | None = None) -> int:
    from .settings import Settings

    p = argparse.ArgumentParser(
        prog="uavris foxglove", description="Serve a run's live Zenoh telemetry to Foxglove "
        "or Lichtblick over the Foxglove WebSocket protocol (connection to Zenoh: the "
        "UAVRIS_ZENOH_* variables).")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port ({DEFAULT_PORT}; "
                   "0 = any free one, printed)")
    p.add_argument("--run", default=None, help="follow this run only (default: the latest "
                   "run that publishes telemetry)")
    p.add_argument("--api", default=None, help="gateway URL for the static scene (default: "
                   "http://UAVRIS_API_HOST:UAVRIS_API_PORT); 'none' to draw no buildings")
    p.add_argument("--max-scene-hz", type=float, default=20.0)
    p.add_argument("--switch-after", type=float, default=3.0, metavar="S",
                   help="seconds of silence before following another run")
    p.add_argument("--exit-with-parent", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    parent = os.getppid()
    if not 0 <= args.port <= 65535:
        p.error(f"--port must be in [0, 65535], got {args.port}")
    if args.max_scene_hz <= 0:
        p.error(f"--max-scene-hz must be > 0, got {args.max_scene_hz}")
    try:
        settings = Settings()
    except ValueError as exc:
        p.error(f"bad UAVRIS_* setting: {exc}")
    if args.run:
        try:
            topics.validate_id(args.run, "--run")
        except ValueError as exc:
            p.error(str(exc))
    logging.basicConfig(level=settings.log_level,
                        format="%(asctime)s foxglove %(levelname)s %(name)s: %(message)s")
    try:
        import foxglove
    except ImportError:
        print("uavris foxglove: needs the foxglove-sdk package "
              "(pip install 'uavris-twin[foxglove]')", file=sys.stderr)
        return 3
    from .control import open_bus

    api = args.api or f"http://{settings.api_host}:{settings.api_port}"
    fetch = None if api.lower() == "none" else gateway_static_fetch(api)
    context = foxglove.Context()
    bridge = Bridge(context, fetch, run_id=args.run, max_scene_hz=args.max_scene_hz,
                    switch_after_s=args.switch_after)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if args.exit_with_parent:  # a child of `uavris up`: never outlive it
        from .parent import die_with_parent

        die_with_parent(parent)
    try:
        server = foxglove.start_server(name="uavris-twin", host=args.host, port=args.port,
                                       context=context, server_listener=_listener(bridge))
    except Exception as exc:  # noqa: BLE001 - e.g. the port is taken
        print(f"uavris foxglove: cannot listen on {args.host}:{args.port}: {exc}",
              file=sys.stderr)
        return 3
    bus = sub = advice_sub = None
    try:
        bus = open_bus(settings, retry_s=10.0)
        key = topics.telemetry(args.run) if args.run else topics.RUNS_ALL_TELEMETRY
        bridge.start()
        sub = bus.subscribe(key, bridge.on_sample)
        advice_sub = bus.subscribe(topics.ADVICE_ALL, bridge.on_advice)
        print(f"foxglove bridge on ws://{args.host}:{server.port} (telemetry {key}; static "
              f"scene from {api if fetch else 'nowhere'})", flush=True)
        while not stop.wait(0.5):
            if args.exit_with_parent and os.getppid() != parent:
                break
    finally:
        for handle in (sub, advice_sub):
            if handle is not None:
                handle.close()
        bridge.close()
        if bus is not None:
            bus.close()
        server.stop()
    return 0
