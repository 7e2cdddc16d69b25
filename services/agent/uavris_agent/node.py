"""Agent node: the only agent module that touches transport.

A long-running process (``uavris agent``) that takes runs through the control protocol
(``uavris_common.control``, docs/protocol.md). For each run it is a responder:

* it learns its sizes from the EnvSpec the simulator publishes, builds
  ``learner.AgentRun`` and acknowledges with a ``running`` Status (the handshake);
* on each State (episode e, step k) it calls ``AgentRun.on_record`` and publishes the
  Action (binary, BLOCK) echoing e and k; the last State of an episode is answered
  with the no-op actions as an acknowledgement;
* a State it already answered (a re-request) gets the cached Action again: no second
  learning step; older States are counted (``stale_states``) and dropped, undecodable
  ones counted (``malformed_states``);
* hot path: once running, a State is answered in the transport callback itself
  (decode, act, encode, publish; then the episode-end files), under the run's lock and
  without a thread hop; the worker thread watches stop, peer loss and peer statuses,
  and answers a State itself only when the callback found the lock taken (a callback
  never waits for it);
* at every episode end it appends the metrics row to ``metrics.csv`` and publishes a
  Status with it; every ``checkpoint_every`` episodes and at the end it writes
  ``checkpoint.pt`` (the in-process trainer's format, ``sim`` left None, so
  ``uavris eval`` reads it), and at the end ``learning_curve.png``; ``config.json``
  describes the run. The files are the trainer's (``run_files``), written without
  importing the simulator.

torch runs on one CPU thread unless ``uavris agent --threads N`` says otherwise.

Loss of the simulator's liveliness token fails the run at once.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np
import torch
from uavris_common import topics
from uavris_common.bus import publisher_for
from uavris_common.control import (
    HANDSHAKE_TIMEOUT_S,
    RunEnded,
    RunNode,
    RunRequest,
    RunWorker,
    serve_node,
    write_json_atomic,
)
from uavris_common.messages import (
    Action,
    EnvSpec,
    MessageError,
    Status,
    construct_action,
    decode_json,
    decode_state,
    encode_action,
)
from uavris_common.settings import run_dir, sim_checkpoint_file

from . import run_files
from .devices import default_threads, resolve_device
from .learner import ALGOS, AgentRun
from .run_files import CHECKPOINT_NAME, CONFIG_NAME, METRICS_NAME

log = logging.getLogger(__name__)

__all__ = ["AgentNode", "AgentRunWorker", "main", "CHECKPOINT_NAME", "METRICS_NAME",
           "CONFIG_NAME", "load_agent_checkpoint"]

# The trainer's list, and the transport this process adds.
_VERSION_PACKAGES = (*run_files.VERSION_PACKAGES, "eclipse-zenoh")
# torch CPU threads by default, as ``uavris train --threads 1``: fastest for 50-unit
# networks, and several runs (or nodes) on one machine do not fight over the cores.
DEFAULT_THREADS = 1

# The trainer's reader, under the name older callers use.
load_agent_checkpoint = run_files.load_checkpoint


@dataclass
class _Record:
    """What ``AgentRun.on_record`` reads, from a decoded State."""

    episode: int
    step: int
    observations: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


# --- one run ---------------------------------------------------------------------------


class AgentRunWorker(RunWorker):
    """The agent side of one run (see the module docstring)."""

    peer_kind = "sim"

    def __init__(self, node: AgentNode, run_id: str, assignment_id: str, request: RunRequest,
                 peer_id: str):
        super().__init__(node, run_id, assignment_id, request, peer_id)
        if request.algorithm not in ALGOS:
            raise ValueError(f"unknown algorithm {request.algorithm!r}; allowed: "
                             f"{', '.join(ALGOS)}")
        self.folder = run_dir(node.data_dir, run_id)
        self.ckpt: dict[str, Any] | None = None
        ckpt_path = self.folder / CHECKPOINT_NAME
        if request.resume:
            if ckpt_path.is_file():
                try:
                    self.ckpt = load_agent_checkpoint(ckpt_path)
                except Exception as exc:  # noqa: BLE001 - torch raises many kinds
                    raise ValueError(f"checkpoint {ckpt_path} is not readable: {exc}") from None
        elif (self.folder / METRICS_NAME).exists() or ckpt_path.exists():
            raise ValueError(f"run folder {self.folder} already holds a run; resume it or "
                             f"choose another run id")
        done = int(self.ckpt["episodes_done"]) if self.ckpt is not None else 0
        if done >= request.episodes:
            raise ValueError(f"run {run_id} is complete ({done} of {request.episodes} "
                             f"episodes): nothing to resume")
        self.start_episode = done
        self.episode = done
        self.reply_payload = {"start_episode": done}
        self.counters = {"malformed_states": 0, "stale_states": 0, "duplicate_states": 0}
        self.spec: EnvSpec | None = None
        self.agent: AgentRun | None = None
        self._cached: tuple[tuple[int, int], bytes] | None = None
        self._action_key = topics.action(run_id)
        self._noop: np.ndarray | None = None
        self._put_action = publisher_for(self.bus, self._action_key, reliable_block=True,
                                         express=True)
        # Shared by the transport callback and the worker thread (under self._lock).
        self._closed = False
        self._done = False  # the run's last State was answered
        self._error: BaseException | None = None  # raised by the callback, for the worker
        self.subscribe(topics.spec(run_id), "spec")
        self.subscribe_hot(topics.state(run_id), "state", self._handle_state_locked)
        self.subscribe(topics.status(run_id), "status")
        self.watch_peer()

    # -- files ------------------------------------------------------------------------
    def _config(self) -> dict[str, Any]:
        assert self.agent is not None and self.spec is not None
        cfg = getattr(self.agent.policy, "config", None)
        req = self.request
        old: dict[str, Any] = {}
        if req.resume and (self.folder / CONFIG_NAME).is_file():
            try:
                old = json.loads((self.folder / CONFIG_NAME).read_text())
            except (OSError, ValueError):
                old = {}
        return {
            "run_id": self.run_id, "transport": "zenoh", "agent_node": self.node.node_id,
            "sim_node": self.peer_id, "algo": req.algorithm, "seed": req.seed,
            "num_envs": req.num_envs, "episodes": req.episodes,
            "checkpoint_every": req.checkpoint_every, "options": req.options,
            "overrides": req.overrides, "scenario_name": self.spec.scenario_name,
            "scenario_hash": self.spec.scenario_hash, "scenario": req.scenario,
            "agent_config": cfg.model_dump(mode="json") if cfg is not None else {},
            "device": self.agent.device,
            "spec": self._spec_dict(), "versions": run_files.package_versions(_VERSION_PACKAGES),
            "created_utc": old.get("created_utc",
                                   datetime.now(timezone.utc).isoformat(timespec="seconds")),
            "resumed_at_episodes": list(old.get("resumed_at_episodes", []))
            + ([self.start_episode] if req.resume else []),
        }

    def _spec_dict(self) -> dict[str, Any]:
        assert self.spec is not None
        return self.spec.model_dump(mode="json", exclude={"schema_version", "kind", "run_id"})

    def _checkpoint(self) -> None:
        assert self.agent is not None and self.spec is not None
        req = self.request
        run_files.save_checkpoint(self.folder / CHECKPOINT_NAME, run_files.checkpoint_payload(
            agent=self.agent, algo=req.algorithm, seed=req.seed, num_envs=req.num_envs,
            options=dict(req.options), overrides=dict(req.overrides), auto_overrides={},
            scenario=req.scenario, scenario_hash=self.spec.scenario_hash,
            episodes_target=req.episodes,
            sim=None,  # the simulator keeps its own state (runs/<id>/sim/)
        ))

    def _learning_curve(self) -> None:
        """learning_curve.png as the trainer draws it; a plotting failure only warns
        (the run's metrics and checkpoint are already on disk)."""
        assert self.agent is not None and self.spec is not None
        req = self.request
        try:
            run_files.write_learning_curve(
                self.folder / run_files.CURVE_NAME,
                run_files.read_metrics(self.folder / METRICS_NAME),
                run_files.curve_title(req.algorithm, self.spec.scenario_name, req.seed,
                                      req.num_envs))
        except Exception as exc:  # noqa: BLE001 - matplotlib raises many kinds
            log.warning("run %s: learning curve not written: %s", self.run_id, exc)

    def _peer_status(self, payload: bytes) -> None:
        """End the run like the sim did (stopped or failed on its side)."""
        try:
            msg = decode_json(payload, Status)
        except MessageError:
            return
        if msg.node_kind == "sim" and msg.assignment_id == self.assignment_id \
                and msg.state in ("failed", "stopped"):
            raise RunEnded(msg.state, f"sim node {msg.node_id} {msg.state} the run: "
                                      f"{msg.reason}")

    # -- handshake --------------------------------------------------------------------
    def _await_spec(self) -> EnvSpec:
        deadline = time.monotonic() + HANDSHAKE_TIMEOUT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunEnded("failed", f"no EnvSpec from sim node {self.peer_id} within "
                                         f"{HANDSHAKE_TIMEOUT_S:g} s")
            item = self.next_item(min(left, 0.5))
            if item is not None and item[0] == "status":
                self._peer_status(item[1])
            if item is None or item[0] != "spec":
                continue  # a State before the spec cannot be answered yet
            try:
                spec = decode_json(item[1], EnvSpec)
            except MessageError as exc:
                log.warning("run %s: bad EnvSpec ignored: %s", self.run_id, exc)
                continue
            if spec.run_id == self.run_id:
                return spec

    def _build(self, spec: EnvSpec) -> None:
        self.spec = spec
        # OpenMP's thread count is per OS thread: set it in the thread that runs the agent,
        # or torch uses its default here and the numbers differ from an in-process run
        torch.set_num_threads(THREADS if THREADS is not None
                              else default_threads(self.request.algorithm))
        try:
            self.agent = AgentRun(self._spec_dict(), self.request.algorithm,
                                  dict(self.request.options), self.request.seed,
                                  device=DEVICE, metrics_kept=METRICS_KEPT)
            if self.ckpt is not None:
                self.agent.load_state_dict(self.ckpt["agent"])
        except (ValueError, KeyError, RuntimeError) as exc:
            raise RunEnded("failed", f"agent cannot take this run: {exc}") from None
        if self.ckpt is not None and self.agent.metrics_count != self.start_episode:
            raise RunEnded("failed", f"checkpoint holds {self.agent.metrics_count} metrics "
                                     f"rows for {self.start_episode} episodes")
        self._noop = np.tile(np.asarray(spec.noop_action, dtype=np.int64), (spec.num_envs, 1))
        self.folder.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.folder / CONFIG_NAME, self._config())
        try:  # the rows up to the checkpoint; a resumed run writes the later ones again
            rows = run_files.metrics_at_resume(self.folder / METRICS_NAME, self.start_episode,
                                               self.agent.metrics)
        except ValueError as exc:
            raise RunEnded("failed", f"cannot resume: {exc}") from None
        run_files.write_metrics(self.folder / METRICS_NAME, rows)

    # -- the loop ---------------------------------------------------------------------
    def _send(self, episode: int, step: int, actions: np.ndarray) -> None:
        arr = np.asarray(actions)
        if arr.dtype == np.int64 and arr.ndim == 2 and arr.shape[0] >= 1 and arr.shape[1] >= 1:
            # AgentRun's own (B, nb) int64 choices: no pydantic pass on the hot path
            action = construct_action(run_id=self.run_id, episode=episode, step=step,
                                      actions=arr)
        else:
            action = Action(run_id=self.run_id, episode=episode, step=step, actions=arr)
        payload = encode_action(action)
        self._cached = ((episode, step), payload)
        self._put_action(payload)

    def _on_state(self, payload: bytes) -> bool:
        """Answer one State; True when the run's last episode has ended."""
        assert self.agent is not None and self.spec is not None
        try:
            state = decode_state(payload)
            state.check_against(self.spec)
        except MessageError as exc:
            self.count("malformed_states")
            if self.counters["malformed_states"] <= 5:
                log.warning("run %s: malformed state ignored: %s", self.run_id, exc)
            return False
        key = (state.episode, state.step)
        if self._cached is not None:
            if key == self._cached[0]:  # a re-request: same answer, no second learning step
                self.count("duplicate_states")
                self._put_action(self._cached[1])
                return False
            if key < self._cached[0]:
                self.count("stale_states")
                return False
        self.episode, self.step = key
        rec = _Record(state.episode, state.step, state.observations, state.rewards,
                      state.terminated, state.truncated, state.info_arrays)
        try:
            actions = self.agent.on_record(rec)
        except ValueError as exc:
            raise RunEnded("failed", f"agent refused State (episode {state.episode}, step "
                                     f"{state.step}): {exc}") from None
        if actions is not None:
            self._send(state.episode, state.step, actions)
            return False
        # The episode's last record: acknowledge first (the sim may go on), then files.
        self._send(state.episode, state.step, self._noop)
        row = self.agent.last_metrics
        run_files.append_metrics(self.folder / METRICS_NAME, row)
        done = self.agent.metrics_count
        last = done >= self.request.episodes
        if last or done % self.request.checkpoint_every == 0:
            self._checkpoint()
        if last:
            self._learning_curve()
        self.metrics = {**row, "episodes_done": float(done)}
        self.publish_status()
        return last

    def _handle_state(self, payload: bytes) -> None:
        """The worker thread's way in (it may wait for the lock)."""
        with self._lock:
            self._handle_state_locked(payload)

    def _handle_state_locked(self, payload: bytes) -> None:
        if self._closed or self._error is not None:
            return
        try:
            last = self._on_state(payload)
        except BaseException as exc:  # noqa: BLE001 - handed to the worker thread
            self._error = exc
            self.post(("wake", b""))
            return
        if last and not self._done:
            self._done = True
            self.post(("wake", b""))

    def run(self) -> None:
        self.publish_status()
        spec = self._await_spec()
        self._build(spec)
        self.state = "running"
        with self._lock:
            self._hot = True
        try:
            self.publish_status()  # the handshake ack
            while True:
                with self._lock:
                    if self._error is not None:
                        raise self._error
                    if self._done:
                        break
                item = self.next_item(0.5)
                if item is None:
                    continue
                tag, payload = item
                if tag == "spec":  # the sim did not see our ack yet: repeat it
                    self.publish_status()
                elif tag == "status":
                    self._peer_status(payload)
                elif tag == "state":  # before the switch, or the lock was taken
                    self._handle_state(payload)
            self.episode = self.request.episodes - 1
            self.state = "completed"
            self.publish_status()
            self._linger()
        finally:
            with self._lock:
                self._hot = False
                self._closed = True

    def _linger(self) -> None:
        """Answer re-requests of the last State for a while: the sim completes only when
        it has the acknowledgement, and may ask again if it did not get it (the callback
        answers them with the cached Action)."""
        deadline = time.monotonic() + min(2 * self.request.action_timeout_s + 1.0, 10.0)
        try:
            while (left := deadline - time.monotonic()) > 0:
                item = self.next_item(left)
                if item is not None and item[0] == "state":
                    self._handle_state(item[1])
        except RunEnded:
            pass  # stopped or the sim went away: the run is complete anyway


class AgentNode(RunNode):
    kind = "agent"

    def prepare_resume(self, request: RunRequest) -> None:
        """After a resumed run's files came from the gateway's store (it ran on another
        host): our checkpoint needs the simulator's of the same episode, which its host
        may have died before shipping; and a checkpoint of the whole run (its host was
        cut off just after finishing, the gateway never heard) leaves nothing to resume.
        In both cases the run starts over (runs are deterministic: the same numbers,
        later) instead of failing."""
        run_id = request.run_id
        folder = run_dir(self.data_dir, run_id)
        path = folder / CHECKPOINT_NAME
        if not path.is_file():
            return
        try:
            done = int(load_agent_checkpoint(path)["episodes_done"])
        except Exception:  # noqa: BLE001 - unreadable: the worker reports it
            return
        if done >= request.episodes or (done > 0 and
                                        not sim_checkpoint_file(folder, done).is_file()):
            log.warning("run %s: checkpoint at episode %d has %s; starting over", run_id,
                        done, "nothing left to resume" if done >= request.episodes
                        else "no simulator checkpoint")
            path.replace(path.with_name(CHECKPOINT_NAME + ".unpaired"))

    def create_worker(self, run_id: str, assignment_id: str, request: RunRequest,
                      payload: dict[str, Any]) -> AgentRunWorker:
        return AgentRunWorker(self, run_id, assignment_id, request, payload["peer"])


# where this node's learners run (``uavris agent --device``) and torch's CPU threads
# (``--threads``); a node serves one machine
DEVICE = "auto"
# metrics rows an agent node holds (and checkpoints): the rest are in metrics.csv, so a
# long run's memory and checkpoint size stay flat
METRICS_KEPT = 100
THREADS: int | None = None  # None: devices.default_threads of the run's algorithm


def _threads_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavris agent", add_help=False)
    p.add_argument("--threads", type=int, default=None,
                   help=f"torch CPU threads (default {DEFAULT_THREADS}, fastest for "
                        f"50-unit networks; ppo-batched: every core)")
    p.add_argument("--device", default="auto",
                   help="where torch learners run: auto (a CUDA GPU if torch sees one), "
                        "cpu, cuda[:N]")
    return p


def main(argv: list[str] | None = None) -> int:
    """``uavris agent [--threads N] [node options]``: set torch's threads, then serve."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _threads_parser()
    args, rest = parser.parse_known_args(argv)
    if "-h" in rest or "--help" in rest:  # the node's help follows
        print(f"agent options:\n  --threads N   torch CPU threads (default {DEFAULT_THREADS}; "
              f"ppo-batched: every core)"
              f"\n  --device D    auto | cpu | cuda[:N] (default auto)\n")
    elif args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    else:
        try:
            resolve_device(args.device)
        except ValueError as exc:
            parser.error(f"--device: {exc}")
        global DEVICE, THREADS
        threads = args.threads
        if threads is None:
            from uavris_common.settings import Settings

            threads = Settings().agent_threads  # UAVRIS_AGENT_THREADS
        DEVICE, THREADS = args.device, threads
        torch.set_num_threads(threads if threads is not None else DEFAULT_THREADS)
    return serve_node(AgentNode, rest)
