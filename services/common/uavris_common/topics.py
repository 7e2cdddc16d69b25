"""Zenoh key expressions: the only module that spells them.

Layout (one run = one simulator and one agent exchanging lockstep messages)::

    uavris/runs/{run_id}/state       sim -> agent, binary State (BLOCK)
    uavris/runs/{run_id}/action      agent -> sim, binary Action (BLOCK)
    uavris/runs/{run_id}/telemetry   sim -> anyone, JSON Telemetry (DROP)
    uavris/runs/{run_id}/status      sim/agent -> anyone, JSON Status
    uavris/runs/{run_id}/spec        sim -> agent, JSON EnvSpec
    uavris/control/{kind}/{node_id}  gateway -> one node, JSON Control
    uavris/nodes/{kind}/{node_id}    liveliness token of a running node
    uavris/store/files               node <-> gateway, run files shipped (query)
    uavris/ingest/{twin}/uav         vehicle -> twin, JSON UavPose (uavris_common.ingest)
    uavris/ingest/{twin}/users/{id}  receiver -> twin, JSON UserPosition
    uavris/ingest/{twin}/bridge      MAVLink bridge -> anyone, JSON BridgeStatus
    uavris/advice/{twin}             twin -> bridge/anyone, JSON Advice

Every id that becomes a key chunk (and, in ``settings``, a path component) goes
through :func:`validate_id`, so no crafted id can add chunks, wildcards or
``..`` to a key or a path.
"""

from __future__ import annotations

import re

ROOT = "uavris"

#: Allowed ids: a letter or digit, then up to 63 letters, digits, ``_`` or ``-``.
ID_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}"
_ID_RE = re.compile(ID_PATTERN)

RUNS_ALL_STATUS = f"{ROOT}/runs/*/status"
RUNS_ALL_TELEMETRY = f"{ROOT}/runs/*/telemetry"
CONTROL_ALL = f"{ROOT}/control/**"
ADVICE_ALL = f"{ROOT}/advice/*"  # every twin's advice (the Foxglove bridge)
NODES_ALL = f"{ROOT}/nodes/**"
#: the gateway's file store: nodes ship finished run files to it and fetch checkpoints
#: from it (uavris_common.shipping); one concrete key, the run id is in the request
STORE_FILES = f"{ROOT}/store/files"

_RUN_CHANNELS = ("state", "action", "telemetry", "status", "spec")


def validate_id(value: object, name: str = "id") -> str:
    """Return ``value`` if it is a safe id, else raise ValueError.

    ``re.fullmatch`` (not ``match`` with ``$``) so a trailing newline is refused too.
    """
    if not isinstance(value, str) or _ID_RE.fullmatch(value) is None:
        raise ValueError(f"{name} must match ^{ID_PATTERN}$ (letters, digits, '_', '-'; "
                         f"1-64 chars, not starting with '_' or '-'), got {value!r}")
    return value


def _run_key(run_id: str, channel: str) -> str:
    return f"{ROOT}/runs/{validate_id(run_id, 'run_id')}/{channel}"


def state(run_id: str) -> str:
    """Key of the State batches a simulator publishes for ``run_id``."""
    return _run_key(run_id, "state")


def action(run_id: str) -> str:
    """Key of the Action batches an agent publishes for ``run_id``."""
    return _run_key(run_id, "action")


def telemetry(run_id: str) -> str:
    """Key of the physics Telemetry of ``run_id`` (lossy, for dashboards)."""
    return _run_key(run_id, "telemetry")


def status(run_id: str) -> str:
    """Key of the Status messages of the nodes taking part in ``run_id``."""
    return _run_key(run_id, "status")


def spec(run_id: str) -> str:
    """Key of the EnvSpec a simulator announces for ``run_id``."""
    return _run_key(run_id, "spec")


def parse_run_key(key: str) -> tuple[str, str]:
    """Split ``uavris/runs/{run_id}/{channel}`` into ``(run_id, channel)``.

    Raises ValueError for any other key (e.g. when a wildcard subscriber gets a
    sample it cannot attribute).
    """
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) != 4 or parts[0] != ROOT or parts[1] != "runs" or parts[3] not in _RUN_CHANNELS:
        raise ValueError(f"key must look like {ROOT}/runs/<run_id>/<{'|'.join(_RUN_CHANNELS)}>, "
                         f"got {key!r}")
    return validate_id(parts[2], "run_id"), parts[3]


def control_node(kind: str, node_id: str) -> str:
    """Key a node of ``kind`` with id ``node_id`` receives Control messages on."""
    return f"{ROOT}/control/{validate_id(kind, 'kind')}/{validate_id(node_id, 'node_id')}"


def control_kind(kind: str) -> str:
    """Key expression matching the control keys of every node of ``kind``."""
    return f"{ROOT}/control/{validate_id(kind, 'kind')}/*"


def node_token(kind: str, node_id: str) -> str:
    """Liveliness token key of a node (present while its session is alive)."""
    return f"{ROOT}/nodes/{validate_id(kind, 'kind')}/{validate_id(node_id, 'node_id')}"


def nodes_of_kind(kind: str) -> str:
    """Key expression matching the liveliness tokens of every node of ``kind``."""
    return f"{ROOT}/nodes/{validate_id(kind, 'kind')}/*"


def parse_node_token(key: str) -> tuple[str, str]:
    """Split ``uavris/nodes/{kind}/{node_id}`` into ``(kind, node_id)``; ValueError otherwise."""
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) != 4 or parts[0] != ROOT or parts[1] != "nodes":
        raise ValueError(f"key must look like {ROOT}/nodes/<kind>/<node_id>, got {key!r}")
    return validate_id(parts[2], "kind"), validate_id(parts[3], "node_id")


def _ingest_key(twin: str, *chunks: str) -> str:
    return "/".join((ROOT, "ingest", validate_id(twin, "twin"), *chunks))


def ingest_uav(twin: str) -> str:
    """Key the vehicle's poses arrive on (a MAVLink bridge, a replay, any source)."""
    return _ingest_key(twin, "uav")


def ingest_user(twin: str, user_id: int) -> str:
    """Key one user's positions arrive on."""
    if isinstance(user_id, bool) or not isinstance(user_id, int) or user_id < 0:
        raise ValueError(f"user_id must be an int >= 0, got {user_id!r}")
    return _ingest_key(twin, "users", str(user_id))


def ingest_users(twin: str) -> str:
    """Key expression matching every user's position key of ``twin``."""
    return _ingest_key(twin, "users", "*")


def ingest_bridge(twin: str) -> str:
    """Key the MAVLink bridge publishes its BridgeStatus on."""
    return _ingest_key(twin, "bridge")


def advice(twin: str) -> str:
    """Key of the controller's advice (the move it would make) for ``twin``."""
    return f"{ROOT}/advice/{validate_id(twin, 'twin')}"
