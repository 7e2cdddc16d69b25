"""GET /runs/{run_id}/events: server-sent events of one run.

Events (``event:`` name, ``data:`` JSON):

* ``run`` - the gateway's view of the run (the ``Run`` body of GET /runs/{id}); sent
  first and whenever it changes;
* ``status`` - a node's Status message, relayed as published on Zenoh;
* ``telemetry`` - a Telemetry message (physics of the logged envs after a step), relayed;
* ``dropped`` - ``{"dropped": n}``: this client fell behind and lost its n oldest events;
* ``queued`` - ``{"run_id", "position", "reason"}``: the run is still waiting for nodes,
  and why; first after the snapshot, then every ``ApiOptions.sse_queued_every_s``
  while it waits (a stream of a run that never starts is not silent);
* ``advice``, ``bridge`` - a shadow run's twin: the controller's Advice and the MAVLink
  bridge's BridgeStatus (``uavris_common.ingest``), relayed;
* ``end`` - the run is completed, failed or stopped (the ``Run`` body); the stream ends.

Each client has a bounded queue (``ApiOptions.sse_queue_size``): a slow reader loses
its oldest events, it never slows the run or the other clients. ``?telemetry_hz=``
thins this client's telemetry to at most that rate, the newest kept: a browser pays a
few ms of CPU per event it receives, and a live map needs only a few frames a second.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, Query
from fastapi.sse import EventSourceResponse, ServerSentEvent

from ..deps import GatewayDep, RunDep
from ..errors import INVALID, NOT_FOUND, UNAVAILABLE, as_json, http_error, responses
from ..live import ClientQueue, TooManyClients
from ..schemas import Run
from ..store import TERMINAL

router = APIRouter(tags=["live"])


def queued_note(gw, run_id: str) -> dict | None:
    """Where a queued run stands and why it waits; None once it is not queued."""
    queued = [r.id for r in gw.store.runs_with_status("queued")]
    if run_id not in queued:
        return None
    position = queued.index(run_id) + 1
    if gw.controller is None:
        reason = ("this gateway has no run control (no Zenoh session): the run waits "
                  "until a gateway with one takes it")
    else:
        nodes = gw.tracker.nodes() if gw.tracker is not None else []
        sims = sum(n.kind == "sim" for n in nodes)
        agents = sum(n.kind == "agent" for n in nodes)
        if not sims or not agents:
            reason = (f"waiting for a sim and an agent node (live: {sims} sim, "
                      f"{agents} agent)")
        else:
            reason = (f"waiting for an idle sim/agent pair ({position - 1} queued run(s) "
                      f"ahead; live: {sims} sim, {agents} agent)")
    return {"run_id": run_id, "position": position, "reason": reason}


async def live_queue(run: RunDep, gw: GatewayDep) -> AsyncIterator[ClientQueue]:
    """The client's queue, opened before the response starts (so 503 is still possible)
    and closed when the request is over, however it ends."""
    try:
        q = gw.open_live(run.id)
    except TooManyClients as exc:
        raise http_error(503, str(exc)) from None
    try:
        yield q
    finally:
        gw.close_live(q)


@router.get("/runs/{run_id}/events", response_class=EventSourceResponse,
            summary="Live status and telemetry of a run (server-sent events)",
            responses=as_json(responses(NOT_FOUND, INVALID, UNAVAILABLE)))
async def run_events(run: RunDep, gw: GatewayDep,
                     q: Annotated[ClientQueue, Depends(live_queue)],
                     telemetry_hz: Annotated[float | None, Query(
                         gt=0, le=1000, description="At most this many telemetry events "
                         "per second (the newest kept); all when absent.")] = None,
                     ) -> AsyncIterator[ServerSentEvent]:
    reported_drops = 0
    tel_gap_s = 1.0 / telemetry_hz if telemetry_hz else 0.0
    tel_sent, tel_held = -float("inf"), None
    queued_said = -math.inf
    try:
        # Subscribed first, then the snapshot: nothing that changes after it is missed.
        current = await anyio.to_thread.run_sync(gw.store.get_run, run.id)
        if current is None:
            return
        yield ServerSentEvent(event="run", raw_data=Run.from_record(current).model_dump_json())
        if current.terminal:
            yield ServerSentEvent(event="end",
                                  raw_data=Run.from_record(current).model_dump_json())
            return
        status = current.status
        while not q.closed:
            if status == "queued" and \
                    time.monotonic() - queued_said >= gw.options.sse_queued_every_s:
                queued_said = time.monotonic()
                note = await anyio.to_thread.run_sync(queued_note, gw, run.id)
                if note is not None:
                    yield ServerSentEvent(event="queued", raw_data=json.dumps(note))
            batch = await q.get_batch(gw.options.sse_poll_s)
            dropped = q.dropped  # read once: more may be dropped while we yield
            if dropped > reported_drops:
                reported_drops = dropped
                yield ServerSentEvent(event="dropped", raw_data=json.dumps({"dropped": dropped}))
            ended = None
            for event, data in batch:
                if event == "telemetry" and tel_gap_s:
                    tel_held = data  # thinned: sent below once the gap has passed
                    continue
                yield ServerSentEvent(event=event, raw_data=data)
                if event == "run":
                    status = json.loads(data).get("status", status)
                    if status in TERMINAL:
                        ended = data
            if tel_held is not None and (ended is not None
                                         or time.monotonic() - tel_sent >= tel_gap_s):
                tel_sent = time.monotonic()
                yield ServerSentEvent(event="telemetry", raw_data=tel_held)
                tel_held = None
            if ended is None and not batch:
                # Quiet: re-check the store (the run may have changed with no event for
                # this client, e.g. through another gateway worker, or a stop while queued).
                current = await anyio.to_thread.run_sync(gw.store.get_run, run.id)
                if current is not None:
                    status = current.status
                    if current.terminal:
                        ended = Run.from_record(current).model_dump_json()
            if ended is not None:
                yield ServerSentEvent(event="end", raw_data=ended)
                return
            # A client that goes away cancels this generator (the response's disconnect
            # listener); the finally below and the dependency release its queue.
    finally:
        gw.close_live(q)
