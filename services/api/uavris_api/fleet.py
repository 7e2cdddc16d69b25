"""The gateway's view of a fleet of workers: who is there, lost runs, shipped files.

* :func:`list_nodes`: ``GET /nodes`` from the nodes' ping replies (host label,
  capacity, active runs) and the tracker's last Status of each;
* :class:`Requeue`: the tracker's policy for a run that ends because a node was lost
  (liveliness gone, node shut down, peer never seen): back to the queue, to be resumed
  from its last checkpoint by another worker, up to ``UAVRIS_REQUEUE_LOST`` times; after that, or
  for any other failure, the run fails with the node's reason;
* :func:`accept_files`: which shipped files the store takes (the run's current
  attempt only; a superseded attempt is refused for good).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from uavris_common.control import node_label

from .fleet_store import FleetStore
from .store import RunRecord

#: reasons (substrings) of failures that come from losing a node, not from the run
LOST_MARKERS = ("liveliness token gone", "is not live", "node shutting down",
                "no liveliness token", "did not acknowledge the EnvSpec")


@dataclass
class Requeue:
    fleet: FleetStore
    max_lost: int  # lost attempts of one run before it fails for good (UAVRIS_REQUEUE_LOST)

    def __call__(self, run: RunRecord, reason: str) -> RunRecord | None:
        if not any(m in reason for m in LOST_MARKERS):
            return None
        if self.fleet.lost_attempts(run.id) >= self.max_lost:
            return None  # fails with the reason; the attempts are in its record
        return self.fleet.requeue(run.id, reason)


def accept_files(fleet: FleetStore):
    store = fleet.store

    def accept(run_id: str, assignment_id: str) -> tuple[str, bool] | None:
        run = store.get_run(run_id)
        if run is None:
            return (f"run {run_id} is not known to the gateway (yet)", False)
        if run.assignment_id == assignment_id:
            return None
        if fleet.superseded(run_id, assignment_id):
            return (f"attempt {assignment_id} of run {run_id} was superseded", True)
        return (f"attempt {assignment_id} is not the current one of run {run_id}", False)
    return accept


def list_nodes(replies: list[Any], live: list[tuple[str, str]],
               seen: dict[tuple[str, str], Any]) -> list[dict[str, Any]]:
    """One entry per live node: ping reply (now) or, for a node that did not answer,
    the tracker's last Status."""
    now = time.time()
    by_key = {(r.node_kind, r.node_id): r for r in replies}
    out = []
    for key in sorted(set(by_key) | set(live)):
        kind, node_id = key
        r = by_key.get(key)
        s = seen.get(key)
        if r is not None:
            active = r.active_runs
            out.append({"host": node_label(r, "host"), "kind": kind, "id": node_id,
                        "run": active[0] if active else None, "runs": active,
                        "capacity": r.max_runs, "last_seen": now})
        else:
            out.append({"host": None, "kind": kind, "id": node_id,
                        "run": getattr(s, "run_id", None), "runs": [],
                        "capacity": None,
                        "last_seen": getattr(s, "seen_at", None) or None})
    return out
