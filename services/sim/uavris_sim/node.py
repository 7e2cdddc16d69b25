"""Simulator node: the only sim module that touches transport.

A long-running process (``uavris sim``) that takes runs through the control protocol
(``uavris_common.control``, docs/protocol.md) and, for each run, owns the clock:

1. re-publishes the EnvSpec (JSON) every ``SPEC_RESEND_S`` until the agent's
   ``running`` Status for this assignment arrives (the handshake ack);
2. publishes State (episode e, step k; binary, BLOCK) and waits for the Action with the
   same run, episode and step; steps ``SimRun``; publishes the next State and a
   Telemetry sample (JSON, DROP) of the logged rows;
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
episodes; boundaries at multiples of ``checkpoint_every`` are kept for two periods so
the agent's checkpoint always has a partner, plus the latest), ``sim.json``.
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
    State,
    Status,
    decode_action,
    decode_json,
    encode_json,
    encode_state,
)
from uavris_common.settings import episodes_dir, run_dir

from .episode_sink import EpisodeLogger, telemetry_message
from .runner import SimRun, StepRecord

log = logging.getLogger(__name__)

__all__ = ["SimNode", "SimRunWorker", "main", "save_sim_checkpoint", "load_sim_checkpoint",
           "sim_checkpoint_path"]

_LOG_EVERY = 100  # after the first few, log one malformed action in this many


# --- checkpoints (numpy only: the sim image has no torch) ------------------------------


def sim_checkpoint_path(folder: Path, episodes_done: int) -> Path:
    return Path(folder) / "sim" / f"{int(episodes_done):06d}.npz"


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
                overwrite=request.resume)
        self.start_episode = int(start_episode)
        self.sim = SimRun(self.scenario, request.num_envs, request.seed, request.episodes,
                          episode_sink=self.logger)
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
        # Subscribe now (before replying ok) so nothing the agent sends is missed.
        self.subscribe(topics.action(run_id), "action")
        self.subscribe(topics.status(run_id), "status")
        self.watch_peer()

    # -- helpers ----------------------------------------------------------------------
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

    def _publish_record(self, rec: StepRecord) -> bytes:
        # Our own SimRun's arrays (dtypes fixed by the runner): no second validation on
        # the hot path; the agent's decoder checks everything anyway.
        state = State.model_construct(run_id=self.run_id, episode=rec.episode, step=rec.step,
                                      observations=rec.observations, rewards=rec.rewards,
                                      terminated=rec.terminated, truncated=rec.truncated,
                                      info_arrays=rec.info)
        payload = encode_state(state)
        self.bus.publish(self._state_key, payload, reliable_block=True)
        every = self.request.telemetry_every
        if every and rec.step % every == 0:
            tel = (self.logger.telemetry(rec) if self.logger is not None
                   else telemetry_message(self.run_id, rec, self.request.log_envs))
            self.bus.publish(self._tel_key, encode_json(tel), reliable_block=False)
        return payload

    def _await_action(self, rec: StepRecord, state_payload: bytes) -> np.ndarray:
        """The actions answering ``rec``; re-requests and fails as documented."""
        deadline = time.monotonic() + self._timeout_s
        in_a_row = 0
        while True:
            item = self.next_item(deadline - time.monotonic())
            if item is None:
                if time.monotonic() < deadline:
                    continue
                if in_a_row >= self.request.max_rerequests:
                    raise RunEnded("failed", f"no action for episode {rec.episode} step "
                                             f"{rec.step} after {in_a_row} re-requests "
                                             f"({self._timeout_s:g} s apart)")
                in_a_row += 1
                self.count("rerequests")
                self.bus.publish(self._state_key, state_payload, reliable_block=True)
                deadline = time.monotonic() + self._timeout_s
                continue
            tag, payload = item
            if tag == "status":
                self._peer_status(payload)
                continue
            try:
                action = decode_action(payload)
            except MessageError as exc:
                self.count("malformed_actions")
                self._log_malformed("undecodable", exc)
                continue
            if action.run_id != self.run_id or action.episode != rec.episode \
                    or action.step != rec.step:
                self.count("stale_actions")
                continue
            try:
                action.check_against(self.spec)
            except MessageError as exc:
                self.count("malformed_actions")
                self._log_malformed("does not fit the spec", exc)
                continue
            return action.actions

    def _save_checkpoint(self, episodes_done: int) -> None:
        save_sim_checkpoint(sim_checkpoint_path(self.folder, episodes_done), self.sim.state_dict())
        # Keep the latest and the last two multiples of checkpoint_every (the agent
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
        info_path = self.folder / "sim.json"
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
        self._save_checkpoint(done)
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
        rec = self.sim.start() if self.start_episode == 0 else self.sim.next_episode()
        while rec is not None:
            self.episode, self.step = rec.episode, rec.step
            if rec.step == 0:
                self._episode_t0 = time.monotonic()
                self._episode_steps = 0
                self._reward_sum = np.zeros(self.sim.num_envs)
            payload = self._publish_record(rec)
            actions = self._await_action(rec, payload)
            if rec.episode_over:  # that was the agent's acknowledgement
                self.publish_status()
                rec = self.sim.next_episode()
                continue
            rec = self.sim.advance(actions)
            self._episode_steps += 1
            self._run_steps += 1
            self._reward_sum += rec.rewards
            if rec.episode_over:
                self._episode_ended(rec)
        self.episode = self.request.episodes - 1

    def cleanup(self) -> None:
        if self.logger is not None:
            self.logger.abort()  # an unfinished episode stays a recoverable .part


class SimNode(RunNode):
    kind = "sim"

    def create_worker(self, run_id: str, assignment_id: str, request: RunRequest,
                      payload: dict[str, Any]) -> SimRunWorker:
        start = payload.get("start_episode", 0)
        if isinstance(start, bool) or not isinstance(start, int) or start < 0:
            raise ValueError(f"start_episode must be an int >= 0, got {start!r}")
        return SimRunWorker(self, run_id, assignment_id, request, payload["peer"], start)


# --- entry point -----------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    return serve_node(SimNode, argv)
