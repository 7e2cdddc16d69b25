"""``uavris worker``: sim/agent pairs on this host that join a fleet through a router.

Each pair is one sim node and one agent node (separate OS processes, restarted when
they crash: ``supervisor.Supervisor``), Zenoh peers that connect to the router given
by ``--connect`` (default ``UAVRIS_ZENOH_CONNECT``) and listen on a loopback port of
their own, so the sim and agent of a run keep their direct peer link on this host
(``cli_support.peer_env``). The nodes carry the labels ``host`` and ``pair``: the
gateway's dispatch gives a run to a sim and an agent of one host, the sim's own pair
first (``control.pair_agents``); ``GET /nodes`` lists them.

Finished run files go to the gateway's store (``UAVRIS_SHIP=1``, ``shipping``)
unless ``--no-ship`` (the gateway reads this host's data dir itself, e.g. a worker on
the gateway's own machine with the same ``UAVRIS_DATA_DIR``).

The worker stops on SIGTERM/SIGINT (its nodes stop their runs: the gateway requeues
them), and its nodes stop when the worker dies (``--exit-with-parent``).
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from .cli_support import EXIT_FAILED, EXIT_OK, EXIT_USAGE, peer_env
from .settings import Settings, _check_endpoints
from .supervisor import Child, GaveUp, Supervisor
from .topics import validate_id

log = logging.getLogger(__name__)

POLL_S = 0.2


class _Stop(Exception):
    pass


def default_host() -> str:
    """This machine's name as a node label (letters, digits, '-', '_'; 32 chars)."""
    name = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname()).strip("-_") or "host"
    return name[:32]


def pair_env(env: dict[str, str], kind: str, host: str, index: int, *,
             ship: bool) -> dict[str, str]:
    """The environment of one node of pair ``index`` on ``host``."""
    pair = f"{host}-{index}"
    return {**peer_env(env), "UAVRIS_NODE_ID": f"{kind}-{pair}", "UAVRIS_HOST": host,
            "UAVRIS_PAIR": pair, "UAVRIS_SHIP": "1" if ship else "0"}


def add_pairs(supervisor: Supervisor, env: dict[str, str], logs: Path, host: str,
              pairs: int, *, ship: bool, health_dir: Path | None = None,
              first: int = 0) -> None:
    """Start ``pairs`` sim/agent pairs as children of ``supervisor``."""
    cli = [sys.executable, "-m", "uavris_common.cli"]
    for i in range(first, first + pairs):
        for kind in ("sim", "agent"):
            e = pair_env(env, kind, host, i, ship=ship)
            name = e["UAVRIS_NODE_ID"]
            extra = ["--health-file", str(health_dir / f"{name}.health")] if health_dir else []
            supervisor.add(Child(name, [*cli, kind, "--exit-with-parent", *extra], e,
                                 logs / f"{name}.log"))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uavris worker", description="Run sim/agent node pairs on this host that join "
        "the fleet through a Zenoh router (settings: UAVRIS_* variables).")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/10.0.0.1:7447 (repeatable; default "
                        "UAVRIS_ZENOH_CONNECT)")
    p.add_argument("--pairs", type=int, default=1, help="sim/agent pairs (default 1)")
    p.add_argument("--host", default=None, help="host label (default UAVRIS_HOST or the "
                                                "machine's name)")
    p.add_argument("--no-ship", action="store_true",
                   help="do not ship run files to the gateway (it shares this data dir)")
    p.add_argument("--health-dir", default=None,
                   help="folder where each node touches NAME.health every second")
    return p


def healthy(health_dir: Path, max_age_s: float = 10.0) -> bool:
    """Every node's health file in ``health_dir`` is fresh (docker healthcheck)."""
    files = list(Path(health_dir).glob("*.health"))
    now = time.time()
    return bool(files) and all(now - f.stat().st_mtime < max_age_s for f in files)


def main(argv: list[str]) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        settings = Settings()
    except ValueError as exc:
        parser.error(f"bad UAVRIS_* setting: {exc}")
    from .settings import DataDirError, writable_data_dir

    try:
        writable_data_dir(settings)
    except DataDirError as exc:
        parser.error(str(exc))
    try:
        connect = _check_endpoints(args.connect, "--connect") if args.connect \
            else list(settings.zenoh_connect)
        host = validate_id(args.host or settings.host or default_host(), "--host")
        if args.pairs < 1:
            raise ValueError(f"--pairs must be >= 1, got {args.pairs}")
    except ValueError as exc:
        print(f"uavris worker: {exc}", file=sys.stderr)
        return EXIT_USAGE
    logging.basicConfig(level=settings.log_level,
                        format="%(asctime)s worker %(levelname)s: %(message)s")
    data_dir = Path(settings.data_dir).resolve()
    env = {**os.environ, "UAVRIS_DATA_DIR": str(data_dir),
           "UAVRIS_ZENOH_CONNECT": ",".join(connect), "PYTHONUNBUFFERED": "1"}

    def say(text: str) -> None:
        print(f"uavris worker: {text}", file=sys.stderr, flush=True)

    def stop(signum: int, _frame: Any) -> None:
        raise _Stop(signal.Signals(signum).name)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, stop)
    supervisor = Supervisor(say=say)
    code = EXIT_OK
    try:
        health = Path(args.health_dir) if args.health_dir else None
        if health is not None:
            health.mkdir(parents=True, exist_ok=True)
        add_pairs(supervisor, env, data_dir / "logs", host, args.pairs,
                  ship=not args.no_ship, health_dir=health)
        names = ", ".join(f"{c.name} (pid {c.proc.pid})" for c in supervisor.children)
        say(f"host {host}: {names}; router {', '.join(connect)}")
        while True:
            supervisor.poll()
            time.sleep(POLL_S)
    except _Stop as exc:
        say(f"{exc}: stopping")
    except GaveUp as exc:
        say(str(exc))
        code = EXIT_FAILED
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
        supervisor.stop_all()
    return code


def health_main(argv: list[str]) -> int:
    """``uavris worker-health DIR``: exit 0 when every node's health file is fresh."""
    if len(argv) != 1:
        print("usage: uavris worker-health HEALTH_DIR", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK if healthy(Path(argv[0])) else EXIT_FAILED
