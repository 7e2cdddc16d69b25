"""Run control over the bus: the protocol, the client (``RunController``) and the node side.

The protocol is written down in docs/protocol.md; in short:

* every node declares a queryable on ``uavris/control/{kind}/{node_id}`` and THEN a
  liveliness token on ``uavris/nodes/{kind}/{node_id}`` (so a visible token means the
  queryable is declared; a query can still beat the declaration, hence retries);
* a client asks ``ping`` (JSON :class:`~uavris_common.messages.Control`) and gets a
  :class:`~uavris_common.messages.ControlReply` with the node's runs and capacity;
* ``start_run`` goes to an idle agent first (it subscribes and, for a resumed run,
  reports the episode its checkpoint reached), then to an idle sim, which owns the
  clock: it re-publishes the EnvSpec until the agent's ``running`` Status (the
  handshake ack) arrives, then publishes State (episode e, step k) and waits for the
  Action with the same run/episode/step;
* ``stop_run`` goes to every node; Status (``uavris/runs/{run_id}/status``) tells how a
  run is going, a vanished liveliness token tells that a node died.

Used by ``uavris run`` / ``uavris up`` and by the API gateway. Nothing here imports the
simulator or torch.

Modules: ``protocol`` (node kinds, timeouts, run states, errors, ids, RunRequest /
Assignment / RunOutcome), ``pairing`` (which agent a sim runs with), ``controller``
(RunController), ``run_worker`` (RunWorker, RunEnded), ``run_node`` (RunNode) and
``process`` (open_bus, the nodes' command line and main). Import from this package;
a test that patches a name must patch it in the module that reads it.
"""

from .controller import RunController
from .pairing import node_label, pair_agents
from .process import node_id_for, node_options, open_bus, serve_node, write_json_atomic
from .protocol import (
    ACTIVE_STATES,
    CONTROL_ATTEMPTS,
    CONTROL_TIMEOUT_S,
    DEFAULT_ACTION_TIMEOUT_S,
    DEFAULT_MAX_REREQUESTS,
    FINAL_STATES,
    HANDSHAKE_TIMEOUT_S,
    NODE_KINDS,
    PEER_APPEAR_TIMEOUT_S,
    PING_TIMEOUT_S,
    RETRY_PAUSE_S,
    SPEC_RESEND_S,
    STATUS_PERIOD_S,
    Assignment,
    ControlError,
    NoIdleNodes,
    RunOutcome,
    RunRequest,
    RunStartError,
    RunStateName,
    new_run_id,
)
from .run_node import RunNode
from .run_worker import INBOX_SIZE, RunEnded, RunWorker

__all__ = [
    "NODE_KINDS", "RunRequest", "Assignment", "RunOutcome", "ControlError", "NoIdleNodes",
    "RunStartError", "RunController", "RunNode", "RunWorker", "new_run_id", "open_bus",
    "PING_TIMEOUT_S", "CONTROL_TIMEOUT_S", "CONTROL_ATTEMPTS", "STATUS_PERIOD_S",
    "SPEC_RESEND_S", "HANDSHAKE_TIMEOUT_S", "PEER_APPEAR_TIMEOUT_S", "serve_node",
    # also imported from here by the nodes, the gateway and the tests
    "ACTIVE_STATES", "FINAL_STATES", "RunStateName", "RETRY_PAUSE_S",
    "DEFAULT_ACTION_TIMEOUT_S", "DEFAULT_MAX_REREQUESTS", "INBOX_SIZE", "RunEnded",
    "node_label", "pair_agents", "node_id_for", "node_options", "write_json_atomic",
]
