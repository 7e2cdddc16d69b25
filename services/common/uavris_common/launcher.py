"""``uavris router``, ``uavris run`` and ``uavris up``: start and drive the twin.

* ``router``: an embedded Zenoh router (a Python session in router mode, scouting off)
  on ``tcp/127.0.0.1:7447`` (or ``--listen`` / ``UAVRIS_ZENOH_LISTEN``).
* ``run``: hand a run to the live nodes (``RunController.start_run``), show progress
  from their Status, exit 0 when it completes, 1 with the reason when it fails.
* ``up``: router, sim node, agent node (and the API, when ``uavris_api.__main__``
  exists) as separate OS processes with the same Python, settings passed as
  ``UAVRIS_*`` variables; waits for their liveliness, starts a default training run,
  shows progress; Ctrl-C / SIGTERM stops the run, then each child (SIGTERM, SIGKILL
  after a grace period). Finished episode files are complete at every moment (written
  as ``.part``, renamed when done), so nothing finished is lost. The sim and agent
  nodes are Zenoh peers with a direct link (:func:`peer_env`).

Nothing here imports the simulator or torch.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from .settings import Settings, run_dir

log = logging.getLogger(__name__)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
GRACE_S = 10.0  # SIGTERM -> SIGKILL
# `uavris up` default run: the paper's scenario, D-DQN, a few minutes on 2 cores.
UP_SCENARIO, UP_ALGO, UP_EPISODES, UP_NUM_ENVS = "paper-default", "ddqn", 60, 16

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNAVAILABLE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class UsageError(SystemExit):
    """Bad command-line input: the message (``str(exc)``) goes to stderr and the exit
    status is 2. A SystemExit, so a caller that does not catch it still exits."""

    def __init__(self, message: str):
        super().__init__(EXIT_USAGE)
        self.message = message

    def __str__(self) -> str:
        return self.message


class _Shutdown(Exception):
    """SIGTERM / SIGINT arrived (raised in the main thread by the handler)."""


def _install_signal_handlers() -> None:
    def handler(signum: int, _frame: Any) -> None:
        raise _Shutdown(signal.Signals(signum).name)
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def _parse_value(text: str) -> Any:
    """``--set k=v`` values are YAML scalars/lists: 3 -> int, 0.5 -> float, none -> str."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _pairs(items: list[str], flag: str) -> dict[str, Any]:
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"uavris: {flag} expects key=value, got {item!r}")
        out[key.strip()] = _parse_value(value)
    return out


def _endpoint_port(endpoint: str) -> tuple[str, int]:
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit():
        raise UsageError(f"uavris: router endpoint must look like tcp/HOST:PORT, got {endpoint!r}")
    return host.strip("[]"), int(port)


# --- router ----------------------------------------------------------------------------


def router_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="uavris router",
                                     description="Run an embedded Zenoh router (no plugins).")
    parser.add_argument("--listen", help=f"endpoint (default: UAVRIS_ZENOH_LISTEN or "
                                         f"{DEFAULT_ROUTER})")
    parser.add_argument("--exit-with-parent", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    settings = Settings()
    logging.basicConfig(level=settings.log_level,
                        format="%(asctime)s router %(levelname)s %(name)s: %(message)s")
    endpoint = args.listen or (settings.zenoh_listen[0] if settings.zenoh_listen
                               else DEFAULT_ROUTER)
    import zenoh

    from .bus import open_router

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_router(endpoint)
    except zenoh.ZError as exc:
        print(f"uavris router: cannot listen on {endpoint}: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    log.info("router listening on %s", endpoint)
    parent = os.getppid()
    try:
        while not stop.wait(0.5):
            if args.exit_with_parent and os.getppid() != parent:
                break
    finally:
        session.close()
    return EXIT_OK


# --- run -------------------------------------------------------------------------------


def _add_run_args(parser: argparse.ArgumentParser, *, defaults: bool) -> None:
    parser.add_argument("--scenario", default=UP_SCENARIO if defaults else None,
                        help="packaged scenario name or scenario file")
    from uavris_agent.algorithms import algorithm_names  # torch-free

    parser.add_argument("--algo", default=UP_ALGO if defaults else None,
                        help=", ".join(algorithm_names()))
    parser.add_argument("--episodes", type=int, default=UP_EPISODES if defaults else None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=UP_NUM_ENVS)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="scenario override, dotted key (repeatable)")
    parser.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                        help="agent option, e.g. lr=0.01 (repeatable)")
    parser.add_argument("--checkpoint-every", type=int, default=10)
    parser.add_argument("--log-envs", type=int, default=4, help="batch rows logged to MCAP")
    parser.add_argument("--no-log", action="store_true", help="write no MCAP episode files")
    parser.add_argument("--no-progress", action="store_true")


def build_request(args: argparse.Namespace, run_id: str | None, resume: bool) -> Any:
    """RunRequest from command-line arguments (scenario resolved here, overrides applied)."""
    from .config import ScenarioError, load_scenario
    from .control import RunRequest

    if not args.scenario or not args.algo or not args.episodes:
        raise UsageError("uavris: --scenario, --algo and --episodes are required")
    options = _pairs(args.opt, "--opt")
    check_agent_options(args.algo, options)
    overrides = _pairs(args.set, "--set")
    auto = {}
    if args.algo == "greedy" and not any(k.replace("__", ".") == "ris.mode" for k in overrides):
        auto["ris.mode"] = "aligned"  # the greedy reference needs the aligned RIS
    try:
        scenario = load_scenario(args.scenario, {**overrides, **auto} or None)
    except ScenarioError as exc:
        raise UsageError(f"uavris: scenario: {exc}") from None
    try:
        return RunRequest(run_id=run_id, scenario=scenario.model_dump(mode="json"),
                          algorithm=args.algo, episodes=args.episodes, seed=args.seed,
                          num_envs=args.num_envs, options=options,
                          overrides=overrides, resume=resume,
                          checkpoint_every=args.checkpoint_every, log_envs=args.log_envs,
                          log_episodes=not args.no_log)
    except ValueError as exc:
        raise UsageError(f"uavris: {exc}") from None


def check_agent_options(algo: str, options: dict[str, Any]) -> None:
    """``--algo`` and ``--opt`` against the algorithm's config model (the registry the
    agent node builds from, ``uavris_agent.algorithms``): UsageError naming the option."""
    from uavris_agent.algorithms import check_options  # torch-free

    try:
        check_options(algo, options)
    except ValueError as exc:  # UnknownAlgorithm, OptionsInvalid
        raise UsageError(f"uavris: {exc}") from None


class _Progress:
    """tqdm bar fed by the agent's Status (episodes done, last reward and energy)."""

    def __init__(self, enabled: bool, assignment: Any):
        self.bar = None
        self.run_id = assignment.run_id
        if enabled:
            from tqdm.auto import tqdm

            req = assignment.request
            self.bar = tqdm(total=req.episodes, initial=assignment.start_episode, unit="ep",
                            desc=f"{req.algorithm}/{req.scenario.get('name', '?')} "
                                 f"{assignment.run_id}", dynamic_ncols=True)

    def __call__(self, msg: Any) -> None:
        if self.bar is None or getattr(msg, "run_id", None) != self.run_id \
                or getattr(msg, "kind", "") != "status" or msg.node_kind != "agent":
            return
        done = int(msg.metrics.get("episodes_done", self.bar.n))
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)
        post = {k: f"{msg.metrics[m]:.4g}" for k, m in
                (("R", "reward"), ("E_J", "energy_j"), ("sat", "satisfied_fraction"))
                if m in msg.metrics}
        if post:
            self.bar.set_postfix(post, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def follow_run(controller: Any, assignment: Any, *, progress: bool,
               timeout_s: float | None = None) -> Any:
    """Show progress until the run ends; returns the RunOutcome."""
    bar = _Progress(progress, assignment)
    handle = controller.watch(bar)
    try:
        return controller.wait_run(assignment.run_id, timeout_s)
    finally:
        handle.close()
        bar.close()


def _report(outcome: Any, data_dir: Path | None) -> int:
    if outcome.state == "completed":
        where = f" -> {run_dir(data_dir, outcome.run_id)}" if data_dir is not None else ""
        agent = outcome.statuses.get("agent")
        extra = ""
        if agent is not None and "reward" in agent.metrics:
            extra = (f" (last episode: reward {agent.metrics['reward']:.4g}, energy "
                     f"{agent.metrics.get('energy_j', float('nan')):.4g} J)")
        print(f"run {outcome.run_id} completed{extra}{where}")
        return EXIT_OK
    print(f"run {outcome.run_id} {outcome.state}: {outcome.reason}", file=sys.stderr)
    return EXIT_FAILED


def run_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="uavris run", description="Start a run on the live sim and agent nodes and "
        "follow it (connection: UAVRIS_ZENOH_* variables).")
    _add_run_args(parser, defaults=False)
    parser.add_argument("--run-id", help="run id (default: generated)")
    parser.add_argument("--resume", action="store_true",
                        help="continue --run-id from its checkpoints")
    parser.add_argument("--wait-nodes", type=float, default=30.0,
                        help="seconds to wait for a sim and an agent node")
    parser.add_argument("--timeout", type=float, default=None, help="give up after seconds")
    args = parser.parse_args(argv)
    if args.resume and not args.run_id:
        parser.error("--resume needs --run-id")
    settings = Settings()
    logging.basicConfig(level=max(logging.WARNING, logging.getLevelName(settings.log_level)))
    try:
        if args.resume and args.scenario is None:
            request = _saved_request(settings.data_dir, args.run_id, args.episodes)
        else:
            request = build_request(args, args.run_id, args.resume)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    from .control import ControlError, RunController, open_bus

    _install_signal_handlers()
    bus = controller = assignment = None
    try:
        bus = open_bus(settings, retry_s=5.0)
        controller = RunController(bus, telemetry=False)  # the bar reads Status only
        try:
            controller.wait_for_nodes(1, 1, args.wait_nodes)
            assignment = controller.start_run(request)
        except (ControlError, TimeoutError) as exc:
            print(f"uavris run: {exc}", file=sys.stderr)
            return EXIT_UNAVAILABLE
        print(f"run {assignment.run_id}: sim {assignment.sim_node}, agent "
              f"{assignment.agent_node}, from episode {assignment.start_episode}",
              file=sys.stderr)
        try:
            outcome = follow_run(controller, assignment, progress=not args.no_progress,
                                 timeout_s=args.timeout)
        except TimeoutError as exc:
            controller.stop_run(assignment.run_id, "uavris run timed out")
            print(f"uavris run: {exc}", file=sys.stderr)
            return EXIT_FAILED
        return _report(outcome, settings.data_dir)
    except _Shutdown:
        if controller is not None and assignment is not None:
            controller.stop_run(assignment.run_id, "interrupted (uavris run)")
            print(f"\nrun {assignment.run_id} stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - e.g. zenoh.ZError: no router
        print(f"uavris run: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    finally:
        if controller is not None:
            controller.close()
        if bus is not None:
            bus.close()


def _saved_request(data_dir: Path, run_id: str, episodes: int | None) -> Any:
    """The request a run was started with (``sim.json``), for ``--resume`` alone."""
    from .control import RunRequest

    path = run_dir(data_dir, run_id) / "sim.json"
    try:
        saved = json.loads(path.read_text())["request"]
    except (OSError, ValueError, KeyError):
        raise UsageError(f"uavris: {path} not readable; give --scenario/--algo/--episodes "
                         f"as for the original run") from None
    saved["resume"] = True
    if episodes is not None:
        saved["episodes"] = episodes
    return RunRequest.model_validate(saved)


# --- up --------------------------------------------------------------------------------


class Child:
    def __init__(self, name: str, cmd: list[str], env: dict[str, str], log_path: Path):
        self.name = name
        self.log_path = log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, "ab")  # noqa: SIM115 - closed in stop()
        # Own session: the terminal's Ctrl-C reaches only the launcher, which stops the
        # children in order.
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def terminate(self) -> None:
        if self.alive:
            self.proc.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL (crash tests): no cleanup of any kind in the child."""
        if self.alive:
            self.proc.kill()
            self.proc.wait(5.0)

    def wait(self, grace_s: float) -> int:
        try:
            return self.proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %.0f s: killing it", self.name, grace_s)
            self.proc.kill()
            return self.proc.wait(5.0)
        finally:
            self._log.close()

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def wait_port(host: str, port: int, child: Child, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not child.alive:
            raise RuntimeError(f"router exited ({child.proc.returncode}):\n{child.tail()}")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"router not listening on {host}:{port} after {timeout_s:g} s")


def api_available() -> bool:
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


def up_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="uavris up", description="Start router, sim node, agent node (and the API) as "
        "separate processes and run a default training run.")
    _add_run_args(parser, defaults=True)
    parser.add_argument("--router", default=DEFAULT_ROUTER, help="router endpoint")
    parser.add_argument("--no-api", action="store_true", help="do not start the API")
    parser.add_argument("--no-run", action="store_true", help="start the twin, run nothing")
    parser.add_argument("--exit-when-done", action="store_true",
                        help="stop everything when the run ends (default when no API runs)")
    args = parser.parse_args(argv)
    try:
        settings = Settings()
    except ValueError as exc:  # pydantic's ValidationError names the UAVRIS_ setting
        parser.error(f"bad UAVRIS_* setting: {exc}")
    logging.basicConfig(level=logging.getLevelName(settings.log_level),
                        format="%(asctime)s up %(levelname)s: %(message)s")
    try:
        host, port = _endpoint_port(args.router)
        request = None if args.no_run else build_request(args, None, False)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    if not port_free(host, port):
        print(f"uavris up: {host}:{port} is in use (another twin running?); pass "
              f"--router tcp/127.0.0.1:<port>", file=sys.stderr)
        return EXIT_UNAVAILABLE
    data_dir = Path(settings.data_dir).resolve()
    logs = data_dir / "logs"
    env = {**os.environ, "UAVRIS_DATA_DIR": str(data_dir), "UAVRIS_ZENOH_MODE": "client",
           "UAVRIS_ZENOH_CONNECT": args.router, "UAVRIS_ZENOH_LISTEN": "",
           "PYTHONUNBUFFERED": "1"}
    py = sys.executable
    children: list[Child] = []
    _install_signal_handlers()
    code = EXIT_OK
    bus = controller = assignment = None
    try:
        children.append(Child("router", [py, "-m", "uavris_common.cli", "router", "--listen",
                                          args.router, "--exit-with-parent"],
                               env, logs / "router.log"))
        wait_port(host, port, children[0], 15.0)
        for kind in ("sim", "agent"):
            children.append(Child(kind, [py, "-m", "uavris_common.cli", kind,
                                          "--exit-with-parent"],
                                   node_env(env, kind), logs / f"{kind}.log"))
        if not args.no_api and api_available():
            children.append(Child("api", [py, "-m", "uavris_common.cli", "api"], env,
                                   logs / "api.log"))
        elif not args.no_api:
            print("uavris up: no API (uavris_api.__main__ not importable); running without",
                  file=sys.stderr)
        from .control import ControlError, RunController, open_bus

        bus = open_bus(Settings(zenoh_mode="client", zenoh_connect=[args.router],
                                zenoh_listen=[]), retry_s=10.0)
        controller = RunController(bus, telemetry=False)  # the bar reads Status only
        deadline = time.monotonic() + 60.0
        while True:
            dead = [c for c in children if not c.alive]
            if dead:
                raise RuntimeError(f"{dead[0].name} exited ({dead[0].proc.returncode}):\n"
                                   f"{dead[0].tail()}")
            try:
                controller.wait_for_nodes(1, 1, 1.0)
                break
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise
        names = ", ".join(f"{c.name} (pid {c.proc.pid})" for c in children)
        print(f"twin up: {names}; logs in {logs}", file=sys.stderr)
        api = any(c.name == "api" for c in children)
        if api:
            print(f"API: http://{settings.api_host}:{settings.api_port}", file=sys.stderr)
        if request is not None:
            try:
                assignment = controller.start_run(request)
            except ControlError as exc:
                print(f"uavris up: {exc}", file=sys.stderr)
                return EXIT_UNAVAILABLE
            outcome = follow_run(controller, assignment, progress=not args.no_progress)
            code = _report(outcome, data_dir)
        if (api and not args.exit_when_done) or request is None:
            print("twin running; Ctrl-C to stop", file=sys.stderr)
            while all(c.alive for c in children):
                time.sleep(0.5)
            dead = [c.name for c in children if not c.alive]
            print(f"uavris up: {', '.join(dead)} exited; stopping", file=sys.stderr)
            code = EXIT_FAILED
    except _Shutdown:
        code = EXIT_INTERRUPTED
        if controller is not None and assignment is not None:
            try:
                controller.stop_run(assignment.run_id, "interrupted (uavris up)")
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
        print("\nstopping the twin", file=sys.stderr)
    except Exception as exc:  # noqa: BLE001 - report, then clean up the children
        print(f"uavris up: {type(exc).__name__}: {exc}", file=sys.stderr)
        code = EXIT_FAILED
    finally:
        # Ignore further signals while stopping: a second Ctrl-C must not orphan children.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if controller is not None:
            controller.close()
        if bus is not None:
            bus.close()
        stop_children(children)
    return code


def stop_children(children: list[Child], grace_s: float = GRACE_S) -> None:
    """SIGTERM every child (last started first), then SIGKILL those still alive."""
    for child in reversed(children):
        if child.name != "router":
            child.terminate()
    for child in reversed(children):
        if child.name != "router":
            child.wait(grace_s)
    for child in children:  # the router last: the nodes publish their final Status
        if child.name == "router":
            child.terminate()
            child.wait(grace_s)
