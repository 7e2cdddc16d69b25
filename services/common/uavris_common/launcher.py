"""``uavris router``, ``uavris run`` and ``uavris up``: start and drive the twin.

* ``router``: an embedded Zenoh router (a Python session in router mode, scouting off)
  on ``tcp/127.0.0.1:7447`` (or ``--listen`` / ``UAVRIS_ZENOH_LISTEN``).
* ``run``: hand a run to the live nodes (``RunController.start_run``), show progress
  from their Status, exit 0 when it completes, 1 with the reason when it fails.
* ``up``: the whole twin as separate OS processes (``up.py``; the processes:
  ``supervisor.py``). The sim and agent nodes are Zenoh peers with a direct link
  (:func:`.cli_support.peer_env`).

What the three commands share is in :mod:`.cli_support`. Nothing here imports the
simulator, the agent or torch.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import yaml

from .algorithms import ALGORITHMS, algo_scenario_overrides, check_options
from .cli_support import (  # noqa: F401  (the exit statuses: also launcher's, for its callers)
    DEFAULT_ROUTER,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_UNAVAILABLE,
    EXIT_USAGE,
    UsageError,
    api_available,
    node_env,
    peer_env,
)
from .parent import die_with_parent
from .settings import SIM_INFO_FILE, Settings, run_dir
from .supervisor import GRACE_S, Child, port_free, stop_children, wait_port  # noqa: F401

log = logging.getLogger(__name__)

# `uavris up` default run: the paper's scenario, D-DQN, a few minutes on 2 cores.
UP_SCENARIO, UP_ALGO, UP_EPISODES, UP_NUM_ENVS = "paper-default", "ddqn", 60, 16

class _Shutdown(Exception):
    """SIGTERM / SIGINT arrived (raised in the main thread by the handler)."""


def _install_signal_handlers() -> None:
    def handler(signum: int, _frame: Any) -> None:
        raise _Shutdown(signal.Signals(signum).name)
    # SIGHUP: the terminal closed; stop the run as Ctrl-C would.
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, handler)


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


# --- router ----------------------------------------------------------------------------


def router_main(argv: list[str]) -> int:
    parent = os.getppid()  # first: the parent may die while zenoh loads
    parser = argparse.ArgumentParser(prog="uavris router",
                                     description="Run an embedded Zenoh router (no plugins).")
    parser.add_argument("--listen", help=f"endpoint (default: UAVRIS_ZENOH_LISTEN or "
                                         f"{DEFAULT_ROUTER})")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another host's router to mesh with (repeatable)")
    parser.add_argument("--exit-with-parent", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    settings = Settings()
    try:
        from .settings import _check_endpoints

        _check_endpoints(args.connect, "--connect")
    except ValueError as exc:
        parser.error(str(exc))
    logging.basicConfig(level=settings.log_level,
                        format="%(asctime)s router %(levelname)s %(name)s: %(message)s")
    endpoint = args.listen or (settings.zenoh_listen[0] if settings.zenoh_listen
                               else DEFAULT_ROUTER)
    import zenoh

    from .bus import open_router

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if args.exit_with_parent:
        die_with_parent(parent)  # SIGTERM from the kernel when the launcher dies
    try:
        session = open_router(endpoint, args.connect)
    except zenoh.ZError as exc:
        print(f"uavris router: cannot listen on {endpoint}: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    log.info("router listening on %s%s", endpoint,
             f", meshed with {', '.join(args.connect)}" if args.connect else "")
    try:
        while not stop.wait(0.5):
            if args.exit_with_parent and os.getppid() != parent:
                break
    finally:
        session.close()
    return EXIT_OK


# --- run -------------------------------------------------------------------------------


def add_run_args(parser: argparse.ArgumentParser, *, defaults: bool) -> None:
    """The run's arguments of ``uavris run`` and ``uavris up`` (``defaults``: up's run)."""
    parser.add_argument("--scenario", default=UP_SCENARIO if defaults else None,
                        help="packaged scenario name or scenario file")
    parser.add_argument("--algo", default=UP_ALGO if defaults else None,
                        help=", ".join(ALGORITHMS))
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
    add_retention_args(parser)
    parser.add_argument("--shadow", metavar="TWIN", default=None,
                        help="a shadow run: follow TWIN's ingest feed (uavris mavlink) in "
                             "real time; the agent's moves become advice (num-envs 1)")
    parser.add_argument("--no-progress", action="store_true")


def add_retention_args(parser: argparse.ArgumentParser) -> None:
    """--log-every / --keep-last / --keep-every (uavris_common.retention)."""
    parser.add_argument("--log-every", type=int, default=None, metavar="K",
                        help="write every K-th episode file, plus the first and the last "
                             "(default UAVRIS_EPISODE_LOG_EVERY, 1)")
    parser.add_argument("--keep-last", type=int, default=None, metavar="N",
                        help="keep the newest N episode files, 0 = all (default "
                             "UAVRIS_EPISODE_KEEP_LAST, 1000)")
    parser.add_argument("--keep-every", type=int, default=None, metavar="M",
                        help="also keep every M-th episode, 0 = none (default "
                             "UAVRIS_EPISODE_KEEP_EVERY, 100)")


def build_request(args: argparse.Namespace, run_id: str | None, resume: bool) -> Any:
    """RunRequest from command-line arguments (scenario resolved here, overrides applied)."""
    from .config import ScenarioError, load_scenario
    from .control import RunRequest

    if not args.scenario or not args.algo or not args.episodes:
        raise UsageError("uavris: --scenario, --algo and --episodes are required")
    if getattr(args, "shadow", None) is not None and args.num_envs != 1:
        raise UsageError(f"uavris: --shadow mirrors one vehicle: give --num-envs 1 "
                         f"(got {args.num_envs})")
    options = _pairs(args.opt, "--opt")
    check_agent_options(args.algo, options)
    overrides = _pairs(args.set, "--set")
    try:
        base = load_scenario(args.scenario, overrides or None)
    except ScenarioError as exc:
        raise UsageError(f"uavris: scenario: {exc}") from None
    try:  # e.g. the aligned RIS the references need
        auto = algo_scenario_overrides(args.algo, overrides, base=base)
    except ValueError as exc:
        raise UsageError(f"uavris: --algo: {exc}") from None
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
                          log_episodes=not args.no_log, log_every=args.log_every,
                          keep_last=args.keep_last, keep_every=args.keep_every,
                          shadow_twin=args.shadow)
    except ValueError as exc:
        raise UsageError(f"uavris: {exc}") from None


def check_agent_options(algo: str, options: dict[str, Any]) -> None:
    """``--algo`` and ``--opt`` against the algorithm's config model (the registry the
    agent node builds from, :mod:`.algorithms`): UsageError naming the option."""
    try:
        check_options(algo, options)
    except ValueError as exc:  # UnknownAlgorithm, OptionsInvalid
        raise UsageError(f"uavris: {exc}") from None


class RunProgress:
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
    bar = RunProgress(progress, assignment)
    handle = controller.watch(bar)
    try:
        return controller.wait_run(assignment.run_id, timeout_s)
    finally:
        handle.close()
        bar.close()


def report_outcome(outcome: Any, data_dir: Path | None) -> int:
    """Print how a run ended; its exit status."""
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
    add_run_args(parser, defaults=False)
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
        return report_outcome(outcome, settings.data_dir)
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

    path = run_dir(data_dir, run_id) / SIM_INFO_FILE
    try:
        saved = json.loads(path.read_text())["request"]
    except (OSError, ValueError, KeyError):
        raise UsageError(f"uavris: {path} not readable; give --scenario/--algo/--episodes "
                         f"as for the original run") from None
    saved["resume"] = True
    if episodes is not None:
        saved["episodes"] = episodes
    return RunRequest.model_validate(saved)
