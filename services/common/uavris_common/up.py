"""``uavris up``: the whole twin on this machine, kept up until it is told to stop.

Router, sim node, agent node and the REST gateway run as separate OS processes with
the same Python (``supervisor.Child``), settings passed as ``UAVRIS_*`` variables. The
launcher waits for the nodes' liveliness, starts a default training run and shows its
progress.

* A child that crashes is started again with a back-off (``supervisor.Supervisor``) and
  a log line; the others stay up. The run that was on a crashed node fails within a
  second (its liveliness token goes) and can be resumed (``uavris run --resume``).
* Ctrl-C, SIGTERM and SIGHUP (the terminal closed) stop the run, then every child
  (SIGTERM, SIGKILL after a grace period), and the launcher exits 0: a requested stop
  is not a failure. Every child also ends when the launcher dies without cleaning up
  (SIGKILL): ``--exit-with-parent`` (``parent.die_with_parent``).
* The router and gateway ports are checked the way the servers bind them
  (``supervisor.port_free``), so a restart right after a stop works.

Finished episode files are complete at every moment (written as ``.part``, renamed
when done), so nothing finished is lost.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from .cli_support import (
    DEFAULT_ROUTER,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_UNAVAILABLE,
    EXIT_USAGE,
    UsageError,
    api_available,
    endpoint_port,
    node_env,
)
from .launcher import RunProgress, add_run_args, build_request, report_outcome
from .settings import Settings
from .supervisor import Child, GaveUp, Supervisor, port_free, wait_port
from .worker import add_pairs

log = logging.getLogger(__name__)

POLL_S = 0.2  # how often the launcher looks at its children and the run
NODES_TIMEOUT_S = 60.0


class _Stop(Exception):
    """SIGINT / SIGTERM / SIGHUP arrived (raised in the main thread by the handler)."""


def _install_stop_handlers() -> None:
    def handler(signum: int, _frame: Any) -> None:
        raise _Stop(signal.Signals(signum).name)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, handler)


def _say(text: str) -> None:
    print(f"uavris up: {text}", file=sys.stderr, flush=True)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavris up", description="Start router, sim node, agent node (and the API) as "
        "separate processes and run a default training run; restart a child that crashes.")
    add_run_args(parser, defaults=True)
    parser.add_argument("--router", default=DEFAULT_ROUTER, help="router endpoint")
    parser.add_argument("--no-api", action="store_true", help="do not start the API")
    parser.add_argument("--foxglove", action="store_true",
                        help="also serve live telemetry to Foxglove (uavris foxglove)")
    parser.add_argument("--no-run", action="store_true", help="start the twin, run nothing")
    parser.add_argument("--workers", type=int, default=1,
                        help="sim/agent pairs to start (default 1; the gateway dispatches "
                             "queued runs to every idle pair)")
    parser.add_argument("--exit-when-done", action="store_true",
                        help="stop everything when the run ends (default when no API runs)")
    return parser


API_TIMEOUT_S = 60.0  # from the nodes up to the gateway listening


def _wait_for_nodes(controller: Any, supervisor: Supervisor, sims: int = 1) -> None:
    deadline = time.monotonic() + NODES_TIMEOUT_S
    while True:
        supervisor.poll()
        try:
            controller.wait_for_nodes(sims, sims, 1.0)
            return
        except TimeoutError:
            if time.monotonic() > deadline:
                raise


def main(argv: list[str]) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        settings = Settings()
    except ValueError as exc:  # pydantic's ValidationError names the UAVRIS_ setting
        parser.error(f"bad UAVRIS_* setting: {exc}")
    from .settings import DataDirError, writable_data_dir

    try:
        writable_data_dir(settings)
    except DataDirError as exc:
        parser.error(str(exc))
    logging.basicConfig(level=logging.getLevelName(settings.log_level),
                        format="%(asctime)s up %(levelname)s: %(message)s")
    try:
        if args.workers < 1:
            raise UsageError(f"uavris up: --workers must be >= 1, got {args.workers}")
        host, port = endpoint_port(args.router)
        request = None if args.no_run else build_request(args, None, False)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    with_api = not args.no_api and api_available()
    if not args.no_api and not with_api:
        _say("no API (uavris_api.__main__ not importable); running without")
    busy = [(h, p, what) for h, p, what in
            [(host, port, "router (pass --router tcp/127.0.0.1:<port>)")]
            + ([(settings.api_host, settings.api_port, "gateway (set UAVRIS_API_PORT)")]
               if with_api else [])
            if not port_free(h, p)]
    if busy:
        h, p, what = busy[0]
        _say(f"{h}:{p} is in use (another twin running?): the {what}")
        return EXIT_UNAVAILABLE
    data_dir = Path(settings.data_dir).resolve()
    logs = data_dir / "logs"
    env = {**os.environ, "UAVRIS_DATA_DIR": str(data_dir), "UAVRIS_ZENOH_MODE": "client",
           "UAVRIS_ZENOH_CONNECT": args.router, "UAVRIS_ZENOH_LISTEN": "",
           "PYTHONUNBUFFERED": "1"}
    if args.workers > 1:  # a run whose pair dies goes to another pair (docs/fleet.md)
        env.setdefault("UAVRIS_REQUEUE_LOST", "3")
    cli = [sys.executable, "-m", "uavris_common.cli"]
    supervisor = Supervisor(say=_say)
    _install_stop_handlers()
    code = EXIT_OK
    bus = controller = assignment = None
    try:
        router = supervisor.add(Child("router", [*cli, "router", "--listen", args.router,
                                                 "--exit-with-parent"],
                                      env, logs / "router.log"))
        wait_port(host, port, router, 15.0)
        if args.workers == 1:
            for kind in ("sim", "agent"):
                supervisor.add(Child(kind, [*cli, kind, "--exit-with-parent"],
                                     node_env(env, kind), logs / f"{kind}.log"))
        else:  # one data dir for all: the gateway reads it, nothing is shipped
            add_pairs(supervisor, env, logs, "local", args.workers, ship=False)
        api_child = None
        if with_api:
            api_child = supervisor.add(Child("api", [*cli, "api", "--exit-with-parent"], env,
                                             logs / "api.log"))
        if args.foxglove:
            supervisor.add(Child("foxglove", [*cli, "foxglove", "--exit-with-parent"], env,
                                 logs / "foxglove.log"))
        from .control import ControlError, RunController, open_bus

        bus = open_bus(Settings(zenoh_mode="client", zenoh_connect=[args.router],
                                zenoh_listen=[]), retry_s=10.0)
        controller = RunController(bus, telemetry=False)  # the bar reads Status only
        _wait_for_nodes(controller, supervisor, args.workers)
        if api_child is not None:
            # the address printed below must answer: on a loaded machine uvicorn can still
            # be importing when the nodes are up (a test's POST once got "refused")
            wait_port(settings.api_host, settings.api_port, api_child, API_TIMEOUT_S)
        names = ", ".join(f"{c.name} (pid {c.proc.pid})" for c in supervisor.children)
        _say(f"twin up: {names}; logs in {logs}")
        if with_api:
            token = settings.api_token is not None and settings.api_token.get_secret_value()
            _say(f"API: http://{settings.api_host}:{settings.api_port}"
                 + ("" if token else " (no UAVRIS_API_TOKEN: every POST/PUT/DELETE is open "
                                     "to the users of this machine)")
                 + "; the dashboard is at that address")
        if args.foxglove:
            _say("Foxglove: open connection ws://127.0.0.1:8765 (docs/telemetry.md)")
        if request is not None:
            try:
                assignment = controller.start_run(request)
            except ControlError as exc:
                _say(str(exc))
                return EXIT_UNAVAILABLE
            code = _follow(controller, assignment, supervisor, progress=not args.no_progress,
                           data_dir=data_dir)
        if (with_api and not args.exit_when_done) or request is None:
            _say("twin running; Ctrl-C to stop")
            while True:
                supervisor.poll()
                time.sleep(POLL_S)
    except _Stop as stop:
        code = EXIT_OK  # asked to stop: a clean stop is a success (`make run` says nothing)
        if controller is not None and assignment is not None \
                and controller.outcome(assignment.run_id) is None:
            try:
                controller.stop_run(assignment.run_id, f"interrupted (uavris up, {stop})")
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
        print(file=sys.stderr)
        _say(f"{stop}: stopping the twin")
    except GaveUp as exc:
        _say(f"{exc}\nstopping the twin")
        code = EXIT_FAILED
    except Exception as exc:  # noqa: BLE001 - report, then clean up the children
        _say(f"{type(exc).__name__}: {exc}")
        code = EXIT_FAILED
    finally:
        # Ignore further signals while stopping: a second Ctrl-C must not orphan children.
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
        if controller is not None:
            controller.close()
        if bus is not None:
            bus.close()
        supervisor.stop_all()
    return code


def _follow(controller: Any, assignment: Any, supervisor: Supervisor, *, progress: bool,
            data_dir: Path) -> int:
    """Show the run's progress until it ends, restarting crashed children meanwhile."""
    bar = RunProgress(progress, assignment)
    handle = controller.watch(bar)
    try:
        while True:
            supervisor.poll()
            try:
                outcome = controller.wait_run(assignment.run_id, POLL_S)
                break
            except TimeoutError:
                continue
    finally:
        handle.close()
        bar.close()
    code = report_outcome(outcome, data_dir)
    if outcome.state == "failed":
        _say(f"continue it with: uavris run --resume --run-id {assignment.run_id}")
    return code
