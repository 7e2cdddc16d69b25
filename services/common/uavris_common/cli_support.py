"""What the twin's commands share (``uavris router`` / ``run`` in :mod:`.launcher`,
``uavris up`` in :mod:`.up`, ``uavris worker`` in :mod:`.worker`): exit statuses, the
usage error, the router's endpoint, the environment of a node that is a Zenoh peer.

Said once here so that those modules need not import each other's private names.
"""

from __future__ import annotations

import importlib.util

__all__ = ["DEFAULT_ROUTER", "EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_UNAVAILABLE",
           "EXIT_USAGE", "LOCAL_PEER_LISTEN", "UsageError", "api_available", "endpoint_port",
           "node_env", "peer_env"]

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNAVAILABLE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class UsageError(SystemExit):
    """Bad command-line input: the message (``str(exc)``) goes to stderr and the exit
    status is 2. A SystemExit, so a caller that does not catch it still exits."""

    def __init__(self, message: str):
        super().__init__(EXIT_USAGE)
        self.message = message

    def __str__(self) -> str:
        return self.message


def endpoint_port(endpoint: str) -> tuple[str, int]:
    """(host, port) of a ``tcp/HOST:PORT`` endpoint; UsageError otherwise."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit():
        raise UsageError(f"uavris: router endpoint must look like tcp/HOST:PORT, got {endpoint!r}")
    return host.strip("[]"), int(port)


def api_available() -> bool:
    """Whether the gateway is installed (``uavris up`` runs without it otherwise)."""
    try:
        return importlib.util.find_spec("uavris_api.__main__") is not None
    except ImportError:
        return False


#: where the nodes of a twin on one machine listen: an ephemeral loopback port each
LOCAL_PEER_LISTEN = "tcp/127.0.0.1:0"


def peer_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` for a sim or agent node of a twin on one machine: a Zenoh *peer* that
    listens on its own loopback port and connects to the router (``UAVRIS_ZENOH_CONNECT``
    as in ``env``). Peers learn each other's address from the router (gossip) and open a
    direct link, so States and Actions take one hop instead of two through the router:
    raw RTT ~250 vs ~395 µs here, and no copy of each message in the router process
    (docs/performance.md). If the direct link cannot be made, the router forwards between
    the peers (zenoh's failover brokering)."""
    return {**env, "UAVRIS_ZENOH_MODE": "peer", "UAVRIS_ZENOH_LISTEN": LOCAL_PEER_LISTEN}


def node_env(env: dict[str, str], kind: str) -> dict[str, str]:
    """The environment of ``uavris up``'s sim or agent child: a peer (:func:`peer_env`)."""
    return {**peer_env(env), "UAVRIS_NODE_ID": f"{kind}-local"}
