"""What the processes taking part in run control share: ``open_bus`` (clients and nodes),
and the nodes' id, state file, command line and main (``serve_node``)."""

from __future__ import annotations

import json
import logging
import os
import secrets
import threading
import time
from typing import Any

from ..bus import Bus
from ..memory import keep_freed_memory
from ..topics import validate_id
from .run_node import RunNode

log = logging.getLogger(__package__)  # "uavris_common.control", as before the split


def open_bus(settings: Any, *, retry_s: float = 30.0) -> Bus:
    """A ZenohBus from Settings, retrying while the router is not up yet (client mode
    fails at once without one). Raises the last error after ``retry_s`` seconds."""
    import zenoh

    from ..bus import ZenohBus

    deadline = time.monotonic() + retry_s
    while True:
        try:
            return ZenohBus(settings)
        except zenoh.ZError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.2)


def node_id_for(kind: str, configured: str | None) -> str:
    """The configured node id, or ``{kind}-{8 hex}`` (unique per process)."""
    return configured if configured else f"{kind}-{secrets.token_hex(4)}"


def write_json_atomic(path: Any, data: Any) -> None:
    """Write JSON to ``path`` through a temporary file and ``os.replace``."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def node_options(kind: str, argv: list[str] | None = None):
    """The command line and ``UAVRIS_*`` settings of a node, checked: returns
    ``(args, settings, node_id, max_runs)``; a bad value exits with status 2 and a
    message that names it."""
    import argparse

    from ..settings import Settings

    parser = argparse.ArgumentParser(prog=f"uavris {kind}",
                                     description=f"Run a {kind} node (settings: UAVRIS_* "
                                                 f"environment variables).")
    parser.add_argument("--node-id", help="node id (default: UAVRIS_NODE_ID or a random one)")
    parser.add_argument("--max-runs", type=int, default=None,
                        help="runs served at once (default: UAVRIS_MAX_RUNS or 1)")
    parser.add_argument("--health-file", help="file touched every second while healthy")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="stop when the parent process goes away (used by uavris up)")
    args = parser.parse_args(argv)
    try:
        settings = Settings()
    except ValueError as exc:  # pydantic's ValidationError names the UAVRIS_ setting
        parser.error(f"bad UAVRIS_* setting: {exc}")
    from ..settings import DataDirError, writable_data_dir

    try:
        writable_data_dir(settings)
    except DataDirError as exc:
        parser.error(str(exc))
    max_runs = settings.max_runs if args.max_runs is None else args.max_runs
    try:
        node_id = validate_id(node_id_for(kind, args.node_id or settings.node_id), "node_id")
        if max_runs < 1:
            raise ValueError(f"--max-runs must be >= 1, got {max_runs}")
    except ValueError as exc:
        parser.error(str(exc))
    return args, settings, node_id, max_runs


def serve_node(node_cls: type[RunNode], argv: list[str] | None = None) -> int:
    """Shared main of the sim and agent nodes: settings from UAVRIS_*, run until
    SIGTERM/SIGINT, then stop the runs cleanly."""
    import signal

    kind = node_cls.kind
    args, settings, node_id, max_runs = node_options(kind, argv)
    logging.basicConfig(level=settings.log_level,
                        format=f"%(asctime)s {kind} %(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    parent = os.getppid()
    if args.exit_with_parent:
        from ..parent import die_with_parent

        die_with_parent(parent)  # SIGTERM from the kernel when the launcher dies
    keep_freed_memory()  # before the session's threads: see uavris_common.memory
    bus = open_bus(settings)
    try:
        fetch = None
        if settings.ship:
            from ..shipping import Shipper

            shipper = Shipper(bus, settings.data_dir, kind, node_id)
            fetch = shipper.fetch_for
        node = node_cls(bus, node_id, settings.data_dir, max_runs=max_runs,
                        health_file=args.health_file, host=settings.host,
                        pair=settings.pair, before_start=fetch)
        node.configure(settings)
        if settings.ship:
            shipper.attach(node)
        node.start()
        while not stop.wait(0.5):
            if args.exit_with_parent and os.getppid() != parent:
                log.warning("parent process gone: stopping")
                break
        log.info("%s node %s stopping", kind, node_id)
        node.shutdown("node shutting down")
        if settings.ship:
            shipper.close()
    finally:
        bus.close()
    return 0
