"""Which agent a sim runs with: the ``host`` / ``pair`` labels of ping replies."""

from __future__ import annotations

from ..messages import ControlReply


def node_label(reply: ControlReply, name: str) -> str | None:
    """``host`` or ``pair`` label a node gives in its ping reply (None: not given)."""
    value = reply.payload.get(name)
    return value if isinstance(value, str) and value else None


def pair_agents(sim: ControlReply, agents: list[ControlReply]) -> list[ControlReply]:
    """The agents ``sim`` may run with, best first: a sim and its agent stay on one host
    (they keep their direct peer link; docs/fleet.md), so an agent that names another
    host is left out; the agent of the sim's own pair (``uavris worker``) comes first.
    Nodes without labels (older nodes, tests) pair with anyone."""
    host, pair = node_label(sim, "host"), node_label(sim, "pair")
    same = [a for a in agents
            if host is None or node_label(a, "host") in (None, host)]
    return sorted(same, key=lambda a: pair is None or node_label(a, "pair") != pair)
