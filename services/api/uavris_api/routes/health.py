"""GET /health: liveness of the gateway and the nodes it sees on Zenoh."""

from __future__ import annotations

import anyio
from fastapi import APIRouter

from ..deps import GatewayDep
from ..schemas import Health, NodeInfo

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, summary="Gateway and node health")
async def health(gw: GatewayDep) -> Health:
    nodes: list[NodeInfo] = []
    if gw.tracker is not None:
        nodes = [NodeInfo(kind=n.kind, node_id=n.node_id, state=n.state, run_id=n.run_id)
                 for n in gw.tracker.nodes()]
    counts = await anyio.to_thread.run_sync(gw.store.count_runs)
    return Health(status="ok", zenoh="connected" if gw.bus is not None else "disabled",
                  nodes=nodes, runs=counts, run_control=gw.run_control,
                  live_clients=gw.hub.client_count() if gw.hub is not None else 0)
