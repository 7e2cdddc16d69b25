"""Simulator node: the only sim module that touches transport.

A long-running process (``uavris sim``) that takes runs through the control protocol
(``uavris_common.control``, docs/protocol.md) and, for each run, owns the clock:

1. re-publishes the EnvSpec (JSON) every ``SPEC_RESEND_S`` until the agent's
   ``running`` Status for this assignment arrives (the handshake ack);
2. publishes State (episode e, step k; binary, BLOCK) and waits for the Action with the
   same run, episode and step; steps ``SimRun``; publishes the next State and a
   Telemetry sample (JSON, DROP) of the logged rows;

   Hot path: after the handshake the Action is handled in the transport callback
   itself (decode, check, step, publish the next State), under the run's lock, with
   no thread hop; the MCAP records of the step and the telemetry sample are written
   *after* the next State went out, while the agent computes, and then the next
   step's action-independent part is drawn ahead (``SimRun.prepare``). The worker
   thread only keeps time (re-requests, failure), watches stop/peer loss/peer
   statuses, and handles an Action itself when
   the callback found the lock taken (never waiting for it in a transport thread;
   e.g. a synchronous in-memory bus delivering re-entrantly) - same code, same counts;
3. answers nothing else: Actions for another episode/step are counted
   (``stale_actions``) and dropped, undecodable ones counted (``malformed_actions``),
   logged and dropped; a missing Action is re-requested by publishing the same State
   again after ``action_timeout_s`` (``rerequests``); after ``max_rerequests`` in a
   row the run fails with a reason;
4. after the last State of an episode (every row truncated) it also waits for the
   agent's acknowledgement (an Action for that step, content ignored), so the agent
   has learnt from the whole episode before the next one starts.

Files, under ``{data_dir}/runs/{run_id}/``: ``episodes/{episode:06d}.mcap``
(``uavris_sim.episode_sink``), ``sim/{n:06d}.npz`` (SimRun state after n finished
episodes, written at the boundaries the agent checkpoints at: multiples of
``checkpoint_every`` and the last episode; the last two multiples are kept, so the
agent's checkpoint always has a partner), ``sim.json``.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from uavris_common import topics
from uavris_common.bus import publisher_for
from uavris_common.config import ScenarioError, scenario_from_dict
from uavris_common.control import (
    HANDSHAKE_TIMEOUT_S,
    SPEC_RESEND_S,
    RunEnded,
    RunNode,
    RunRequest,
    RunWorker,
    serve_node,
    write_json_atomic,
)
from uavris_common.episode_log import package_versions
from uavris_common.messages import (
    EnvSpec,
    MessageError,
    Status,
    construct_state,
    decode_action,
    decode_json,
    encode_json,
    encode_state,
)
from uavris_common.retention import DEFAULT_MIN_FREE_MB, EpisodeRetention
from uavris_common.settings import SIM_INFO_FILE, episodes_dir, run_dir, sim_checkpoint_file

from .episode_sink import EpisodeLogger, telemetry_message
from .runner import SimRun, StepRecord
from .shadow_feed import ShadowFeed
from .world import WorldParams

log = logging.getLogger(__name__)

__all__ = ["SimNode", "SimRunWorker", "main", "save_sim_checkpoint", "load_sim_checkpoint",
           "sim_checkpoint_path"]

_LOG_EVERY = 100  # after the first few, log one malformed action in this many


# --- checkpoints (numpy only: the sim image has no torch) ------------------------------


def sim_checkpoint_path(folder: Path, episodes_done: int) -> Path:
    return sim_checkpoint_file(folder, episodes_done)


def _flatten(obj: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, np.ndarray):
        name = f"a{len(arrays)}"
        arrays[name] = obj
        return {"__array__": name}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {"__dict__": [[k, _flatten(v, arrays)] for k, v in obj.items()]}
    if isinstance(obj, (list, tuple)):
        return [_flatten(v, arrays) for v in obj]
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot checkpoint a {type(obj).__name__}")


def _inflate(obj: Any, arrays: Any) -> Any:
    if isinstance(obj, dict):
        if "__array__" in obj:
            return np.array(arrays[obj["__array__"]])
        return {k: _inflate(v, arrays) for k, v in obj["__dict__"]}
    if isinstance(obj, list):
        return [_inflate(v, arrays) for v in obj]
    return obj


def save_sim_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``SimRun.state_dict()`` to an ``.npz`` (arrays + a JSON tree), atomically."""
    arrays: dict[str, np.ndarray] = {}
    tree = json.dumps(_flatten(state, arrays))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, __tree__=np.frombuffer(tree.encode(), dtype=np.uint8), **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_sim_checkpoint(path: Path) -> dict[str, Any]:
    with np.load(path, allow_pickle=False) as data:
        tree = json.loads(bytes(data["__tree__"]).decode())
        return _inflate(tree, data)


# --- one run ---------------------------------------------------------------------------


class _DeferredSink:
    """An ``EpisodeSink`` that records the calls and replays them on ``flush()``.

    The node flushes right after publishing the State of the step, so the MCAP file
    gets exactly the calls, in the order, the in-process trainer makes (and the record
    arrays cannot change in between: the next step happens after the flush).
    """

    def __init__(self, sink: Any):
        self.sink = sink
        self._calls: list[tuple[Any, tuple]] = []

    def on_step(self, record: StepRecord, actions: np.ndarray | None) -> None:
        self._calls.append((self.sink.on_step, (record, actions)))

    def on_episode_end(self, episode: int) -> None:
        self._calls.append((self.sink.on_episode_end, (episode,)))

    def flush(self) -> None:
        calls, self._calls = self._calls, []
        for fn, args in calls:
            fn(*args)


class SimRunWorker(RunWorker):
    """The simulator side of one run (see the module docstring)."""

    peer_kind = "agent"

    def __init__(self, node: SimNode, run_id: str, assignment_id: str, request: RunRequest,
                 peer_id: str, start_episode: int):
        super().__init__(node, run_id, assignment_id, request, peer_id)
        try:
            self.scenario = scenario_from_dict(request.scenario)
        except ScenarioError as exc:
            raise ValueError(f"scenario: {exc}") from None
        if not 0 <= start_episode < request.episodes:
            raise ValueError(f"start_episode {start_episode} outside [0, {request.episodes - 1}]"
                             f" (is the run already complete?)")
        self.folder = run_dir(node.data_dir, run_id)
        existing = list(episodes_dir(node.data_dir, run_id).glob("*.mcap*")) \
            if episodes_dir(node.data_dir, run_id).is_dir() else []
        if existing and not request.resume:
            raise ValueError(f"run folder {self.folder} already holds episodes; resume the run "
                             f"or choose another run id")
        self.logger = None
        if request.log_episodes:
            self.logger = EpisodeLogger(
                node.data_dir, run_id, self.scenario, seed=request.seed,
                algorithm=request.algorithm, num_envs=request.num_envs,
                episodes_total=request.episodes, log_envs=request.log_envs,
                overwrite=request.resume, retention=node.retention_for(request),
                min_free_mb=node.min_free_mb, on_notice=self._on_log_notice)
        self.start_episode = int(start_episode)
        self._sink = _DeferredSink(self.logger) if self.logger is not None else None
        self.shadow: ShadowFeed | None = None
        if request.shadow_twin is not None:
            if request.num_envs != 1:
                raise ValueError(f"shadow_twin: a shadow run mirrors one vehicle, so "
                                 f"num_envs must be 1, got {request.num_envs}")
            self.shadow = ShadowFeed(node.bus, request.shadow_twin,
                                     WorldParams.from_scenario(self.scenario), run_id,
                                     check=self.check, on_notice=self._on_log_notice)
        self.sim = SimRun(self.scenario, request.num_envs, request.seed, request.episodes,
                          episode_sink=self._sink,
                          positions=None if self.shadow is None else self.shadow.positions)
        if self.start_episode > 0:
            path = sim_checkpoint_path(self.folder, self.start_episode)
            if not path.is_file():
                raise ValueError(f"cannot resume run {run_id} at episode {self.start_episode}: "
                                 f"no simulator checkpoint {path}")
            try:
                self.sim.load_state_dict(load_sim_checkpoint(path))
            except (KeyError, ValueError, OSError) as exc:
                raise ValueError(f"simulator checkpoint {path} does not fit: {exc}") from None
        self.spec = EnvSpec(run_id=run_id, **self.sim.spec())
        self.episode = self.start_episode
        self.reply_payload = {"start_episode": self.start_episode}
        self.counters = {"malformed_actions": 0, "stale_actions": 0, "rerequests": 0}
        self._state_key = topics.state(run_id)
        self._tel_key = topics.telemetry(run_id)
        self._timeout_s = float(request.action_timeout_s)
        self._run_steps = 0
        self._run_t0 = time.monotonic()
        self._episode_t0 = time.monotonic()
        self._episode_steps = 0
        self._reward_sum: np.ndarray | None = None
        self._put_state = publisher_for(self.bus, self._state_key, reliable_block=True,
                                        express=True)
        self._put_tel = publisher_for(self.bus, self._tel_key, reliable_block=False)
        # Lockstep state, shared by the transport callback and the worker thread (under
        # self._lock; Actions are handled in the callback once _hot, after the handshake).
        self._closed = False  # the run ended: callbacks do nothing
        self._pending: tuple[StepRecord, bytes] | None = None  # the State awaiting an Action
        self._deadline = 0.0  # re-request the pending State at this time
        self._in_a_row = 0  # re-requests of the pending State
        self._finished = False
        self._error: BaseException | None = None  # raised by the callback, for the worker
        # Subscribe now (before replying ok) so nothing the agent sends is missed. A shadow
        # run's slots wait for real time: its actions go through the worker thread.
        if self.shadow is None:
            self.subscribe_hot(topics.action(run_id), "action", self._handle_action_locked)
        else:
            self.subscribe(topics.action(run_id), "action")
        self.subscribe(topics.status(run_id), "status")
        self.watch_peer()

    # -- helpers ----------------------------------------------------------------------
    def _on_log_notice(self, text: str) -> None:
        """The disk guard paused or resumed episode logs, or a shadow run waits for its
        feed: say so in a Status now."""
        self.notice = text
        if self.logger is not None:
            self.counters["episodes_unlogged_low_disk"] = self.logger.episodes_skipped_low_disk
        self.publish_status()

    def _log_malformed(self, what: str, exc: Exception) -> None:
        n = self.counters["malformed_actions"]
        if n <= 5 or n % _LOG_EVERY == 0:
            log.warning("run %s: malformed action #%d ignored (%s: %s)", self.run_id, n, what,
                        exc)

    def _peer_status(self, payload: bytes) -> Status | None:
        try:
            msg = decode_json(payload, Status)
        except MessageError:
            return None
        if msg.node_kind != "agent" or msg.assignment_id != self.assignment_id:
            return None
        if msg.state in ("failed", "stopped"):
            raise RunEnded(msg.state, f"agent node {msg.node_id} {msg.state} the run: "
                                      f"{msg.reason}")
        return msg

    def _handshake(self) -> None:
        """Publish the spec until the agent says it is running this assignment."""
        spec = encode_json(self.spec)
        spec_key = topics.spec(self.run_id)
        deadline = time.monotonic() + HANDSHAKE_TIMEOUT_S
        next_send = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise RunEnded("failed", f"agent node {self.peer_id} did not acknowledge the "
                                         f"EnvSpec within {HANDSHAKE_TIMEOUT_S:g} s")
            if now >= next_send:
                self.bus.publish(spec_key, spec, reliable_block=True)
                next_send = now + SPEC_RESEND_S
            item = self.next_item(next_send - time.monotonic())
            if item is None:
                continue
            tag, payload = item
            if tag == "status":
                msg = self._peer_status(payload)
                if msg is not None and msg.state == "running":
                    return
            elif tag == "action":
                self.count("stale_actions")  # nothing was asked yet

    # -- the lockstep hot path (runs under self._lock) ----------------------------------
    def _publish_record(self, rec: StepRecord) -> None:
        """Publish the State of ``rec`` and make it the pending one; then the step's
        off-critical-path work: telemetry sample, MCAP records, and the next step's
        action-independent part."""
        self.episode, self.step = rec.episode, rec.step
        if rec.step == 0:
            self._episode_t0 = time.monotonic()
            self._episode_steps = 0
            self._reward_sum = np.zeros(self.sim.num_envs)
        # Our own SimRun's arrays (dtypes fixed by the runner): no second validation on
        # the hot path; the agent's decoder checks everything anyway.
        state = construct_state(run_id=self.run_id, episode=rec.episode, step=rec.step,
                                observations=rec.observations, rewards=rec.rewards,
                                terminated=rec.terminated, truncated=rec.truncated,
                                info_arrays=rec.info)
        payload = encode_state(state)
        self._put_state(payload)
        self._pending = (rec, payload)
        self._in_a_row = 0
        self._deadline = time.monotonic() + self._timeout_s
        # The agent is busy with the State now: do the rest meanwhile.
        every = self.request.telemetry_every
        if every and rec.step % every == 0:
            tel = (self.logger.telemetry(rec) if self.logger is not None
                   else telemetry_message(self.run_id, rec, self.request.log_envs))
            self._put_tel(encode_json(tel))
        if self._sink is not None:
            self._sink.flush()
        # Still waiting: draw the next step's action-independent part (or the next reset).
        self.sim.prepare()

    def _handle_action(self, payload: bytes) -> None:
        """The worker thread's way in (it may wait for the lock)."""
        with self._lock:
            self._handle_action_locked(payload)

    def _handle_action_locked(self, payload: bytes) -> None:
        """Check one Action against the pending State; if it answers it, step and
        publish the next State (or finish). Errors end the run through the worker."""
        if self._closed or self._error is not None:
            return
        if self._pending is None:
            self.count("stale_actions")  # nothing is asked (yet, or any more)
            return
        rec = self._pending[0]
        try:
            action = decode_action(payload)
        except MessageError as exc:
            self.count("malformed_actions")
            self._log_malformed("undecodable", exc)
            return
        if action.run_id != self.run_id or action.episode != rec.episode \
                or action.step != rec.step:
            self.count("stale_actions")
            return
        try:
            action.check_against(self.spec)
        except MessageError as exc:
            self.count("malformed_actions")
            self._log_malformed("does not fit the spec", exc)
            return
        self._pending = None
        try:
            self._answered(rec, action.actions)
        except BaseException as exc:  # noqa: BLE001 - handed to the worker thread
            self._error = exc
            self.post(("wake", b""))

    def _answered(self, rec: StepRecord, actions: np.ndarray) -> None:
        if rec.episode_over:  # that was the agent's acknowledgement
            status = self.status()  # the episode's end, as it was before the next one
            nxt = self.sim.next_episode()
            if nxt is None:
                self.node.bus.publish(topics.status(self.run_id), encode_json(status),
                                      reliable_block=True)
                self._finished = True
                self.post(("wake", b""))
                return
            self._publish_record(nxt)
            self.node.bus.publish(topics.status(self.run_id), encode_json(status),
                                  reliable_block=True)
            return
        if self.shadow is not None:
            self.shadow.advise(self.sim.sim.state, actions, self.sim.sim.rng)
        nxt = self.sim.advance(actions)
        self._episode_steps += 1
        self._run_steps += 1
        self._reward_sum += nxt.rewards
        if nxt.episode_over:
            self._episode_ended(nxt)
        self._publish_record(nxt)

    def _rerequest(self) -> None:
        """The pending State's time is up: publish it again, or fail the run."""
        rec, payload = self._pending
        if self._in_a_row >= self.request.max_rerequests:
            raise RunEnded("failed", f"no action for episode {rec.episode} step "
                                     f"{rec.step} after {self._in_a_row} re-requests "
                                     f"({self._timeout_s:g} s apart)")
        self._in_a_row += 1
        self.count("rerequests")
        self._put_state(payload)
        self._deadline = time.monotonic() + self._timeout_s

    def _save_checkpoint(self, episodes_done: int) -> None:
        save_sim_checkpoint(sim_checkpoint_path(self.folder, episodes_done), self.sim.state_dict())
        # Keep this one and the last two multiples of checkpoint_every (the agent
        # checkpoints at those), drop the others.
        every = self.request.checkpoint_every
        keep = {episodes_done}
        last_multiple = episodes_done - episodes_done % every
        keep |= {last_multiple, last_multiple - every}
        for path in (self.folder / "sim").glob("*.npz"):
            stem = path.stem
            if stem.isdigit() and int(stem) not in keep:
                path.unlink(missing_ok=True)

    def _write_info(self) -> None:
        info_path = self.folder / SIM_INFO_FILE
        resumed: list[int] = []
        if info_path.is_file():
            try:
                resumed = list(json.loads(info_path.read_text()).get("resumed_at_episodes", []))
            except (OSError, ValueError):
                resumed = []
        if self.request.resume:
            resumed.append(self.start_episode)
        write_json_atomic(info_path, {
            "run_id": self.run_id, "node_id": self.node.node_id, "agent_node": self.peer_id,
            "assignment_id": self.assignment_id, "request": self.request.model_dump(mode="json"),
            "spec": self.spec.model_dump(mode="json", exclude={"schema_version", "kind"}),
            "versions": package_versions(), "resumed_at_episodes": resumed,
        })

    def _episode_ended(self, rec: StepRecord) -> None:
        dt = max(time.monotonic() - self._episode_t0, 1e-9)
        done = rec.episode + 1
        if done % self.request.checkpoint_every == 0 or done >= self.request.episodes:
            # The agent checkpoints at this boundary once it has the episode's last
            # State: our half must be on disk before that State goes out. Other
            # boundaries get none: a run resumes where the agent's checkpoint is.
            self._save_checkpoint(done)
        if self.logger is not None and self.logger.episodes_skipped_low_disk:
            self.counters["episodes_unlogged_low_disk"] = self.logger.episodes_skipped_low_disk
        self.metrics = {
            "episodes_done": float(done),
            "episode_reward": float(np.mean(self._reward_sum)) if self._reward_sum is not None
            else 0.0,
            "env_steps_per_s": self._episode_steps * self.sim.num_envs / dt,
            "steps_per_s": self._episode_steps / dt,
            # over the whole run since the handshake (resets and acks included)
            "run_env_steps_per_s": self._run_steps * self.sim.num_envs
            / max(time.monotonic() - self._run_t0, 1e-9),
        }

    # -- the loop ---------------------------------------------------------------------
    def run(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._write_info()
        self.publish_status()
        self._handshake()
        self.state = "running"
        self.publish_status()
        self._run_t0 = time.monotonic()
        try:
            with self._lock:
                first = self.sim.start() if self.start_episode == 0 else self.sim.next_episode()
                self._hot = True
                self._publish_record(first)
            # From here on the callback drives the loop; this thread keeps time.
            while True:
                with self._lock:
                    if self._error is not None:
                        raise self._error
                    if self._finished:
                        break
                    if time.monotonic() >= self._deadline and self._pending is not None:
                        self._rerequest()
                    wait = self._deadline - time.monotonic()
                item = self.next_item(wait)  # raises RunEnded on stop or peer loss
                if item is None:
                    continue
                tag, payload = item
                if tag == "status":
                    self._peer_status(payload)
                elif tag == "action":  # the callback found the lock taken: handle it here
                    self._handle_action(payload)
        finally:
            with self._lock:
                self._hot = False
                self._closed = True
        self.episode = self.request.episodes - 1

    def cleanup(self) -> None:
        if self._sink is not None:
            try:
                self._sink.flush()  # records of a step that failed half-way
            except Exception:  # noqa: BLE001 - keep what is on disk
                log.exception("run %s: episode records not written", self.run_id)
        if self.logger is not None:
            self.logger.abort()  # an unfinished episode stays a recoverable .part
        if self.shadow is not None:
            self.shadow.close()


class SimNode(RunNode):
    kind = "sim"
    # episode logs of a run that does not choose (UAVRIS_EPISODE_*, UAVRIS_MIN_FREE_MB)
    retention_defaults = EpisodeRetention()
    min_free_mb = DEFAULT_MIN_FREE_MB

    def configure(self, settings: Any) -> None:
        self.retention_defaults = EpisodeRetention(
            log_every=settings.episode_log_every, keep_last=settings.episode_keep_last,
            keep_every=settings.episode_keep_every)
        self.min_free_mb = float(settings.min_free_mb)

    def retention_for(self, request: RunRequest) -> EpisodeRetention:
        """The run's own choices, the node's defaults for the rest."""
        d = self.retention_defaults
        return EpisodeRetention(
            log_every=d.log_every if request.log_every is None else request.log_every,
            keep_last=d.keep_last if request.keep_last is None else request.keep_last,
            keep_every=d.keep_every if request.keep_every is None else request.keep_every)

    def create_worker(self, run_id: str, assignment_id: str, request: RunRequest,
                      payload: dict[str, Any]) -> SimRunWorker:
        start = payload.get("start_episode", 0)
        if isinstance(start, bool) or not isinstance(start, int) or start < 0:
            raise ValueError(f"start_episode must be an int >= 0, got {start!r}")
        return SimRunWorker(self, run_id, assignment_id, request, payload["peer"], start)


# --- entry point -----------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    return serve_node(SimNode, argv)
