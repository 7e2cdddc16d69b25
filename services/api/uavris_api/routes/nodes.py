"""GET /nodes: the fleet of sim and agent nodes the gateway sees."""

from __future__ import annotations

import anyio
from fastapi import APIRouter

from ..deps import GatewayDep
from ..fleet import list_nodes
from ..schemas import FleetNode, NodeList, _utc

router = APIRouter(tags=["fleet"])


@router.get("/nodes", response_model=NodeList,
            summary="The fleet: every live node, its host, capacity and run")
async def nodes(gw: GatewayDep) -> NodeList:
    if gw.controller is None:
        return NodeList(nodes=[])
    ctl = gw.controller
    replies = await anyio.to_thread.run_sync(ctl.nodes)
    seen = {(n.kind, n.node_id): n for n in gw.tracker.nodes()} if gw.tracker else {}
    entries = list_nodes(replies, ctl.live_nodes(), seen)
    return NodeList(nodes=[FleetNode(**{**e, "last_seen": _utc(e["last_seen"])})
                           for e in entries])
