"""Simulator node logic against InMemoryBus with a scripted fake agent.

Covers: the lockstep loop and its files, garbage / stale / malformed actions (counted,
never a crash), re-requests and their limit, agent loss, two runs on one node, stop,
and resuming from a checkpoint (same States as the uninterrupted run).
"""

import queue
import threading
import time

import numpy as np
import pytest

from uavris_common import topics
from uavris_common.bus import InMemoryBus
from uavris_common.config import load_scenario
from uavris_common.control import RunRequest
from uavris_common.episode_log import iter_episode, read_episode, recover_truncated
from uavris_common.messages import (
    Action,
    Control,
    EnvSpec,
    Status,
    decode_json,
    decode_state,
    encode_action,
    encode_json,
)
from uavris_common.settings import episode_path, list_episodes, run_dir
from uavris_sim import node as sim_node
from uavris_sim.node import SimNode, load_sim_checkpoint, save_sim_checkpoint, sim_checkpoint_path

pytestmark = pytest.mark.timeout(60)

SMALL = load_scenario("small").model_dump(mode="json")
NVEC = np.array([5, 3, 3, 3, 3, 3, 3])


def wait_for(pred, timeout=20.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def det_actions(state):
    """Deterministic actions from (episode, step): same on every run."""
    b = state.num_envs
    base = np.arange(b)[:, None] + np.arange(len(NVEC))[None, :] + state.episode + state.step
    return (base % NVEC).astype(np.int64)


class FakeAgent:
    """Acts like an agent node for one run: token, ack on spec, scripted answers.

    ``answer(fake, state)`` returns the payloads to publish on the action key (default:
    one Action with ``det_actions``)."""

    def __init__(self, net, node_id, run_id, assignment_id, answer=None):
        self.bus = InMemoryBus(net)
        self.node_id, self.run_id, self.assignment_id = node_id, run_id, assignment_id
        self.token = self.bus.declare_token(topics.node_token("agent", node_id))
        self.states = []
        self.specs = []
        self.answer = answer or (lambda fake, s: [fake.action(s)])
        self._q = queue.Queue()
        self.bus.subscribe(topics.spec(run_id), lambda k, p: self._q.put(("spec", p)))
        self.bus.subscribe(topics.state(run_id), lambda k, p: self._q.put(("state", p)))
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def action(self, state, **over):
        fields = dict(run_id=self.run_id, episode=state.episode, step=state.step,
                      actions=det_actions(state))
        fields.update(over)
        return encode_action(Action(**fields))

    def status(self, state="running", reason=None):
        return encode_json(Status(run_id=self.run_id, node_id=self.node_id, node_kind="agent",
                                  state=state, reason=reason,
                                  assignment_id=self.assignment_id))

    def publish(self, payload):
        self.bus.publish(topics.action(self.run_id), payload, reliable_block=True)

    def _loop(self):
        while True:
            tag, payload = self._q.get()
            if tag == "spec":
                self.specs.append(decode_json(payload, EnvSpec))
                self.bus.publish(topics.status(self.run_id), self.status(), reliable_block=True)
                continue
            s = decode_state(payload)
            self.states.append(s)
            for out in self.answer(self, s):
                self.publish(out)

    def crash(self):
        self.bus.close()


@pytest.fixture
def node(net, tmp_path):
    n = SimNode(InMemoryBus(net), "s1", tmp_path, max_runs=2, status_period_s=0.1)
    n.start()
    yield n
    n.shutdown(timeout_s=5)


def request(run_id, **kw):
    base = dict(run_id=run_id, scenario=SMALL, algorithm="test", episodes=2, seed=3,
                num_envs=2, checkpoint_every=1, action_timeout_s=0.3, max_rerequests=3)
    base.update(kw)
    return RunRequest(**base)


def start(ctl, req, peer="a1", assignment_id="x1", start_episode=0):
    reply = ctl.command("sim", "s1", Control(
        command="start_run", run_id=req.run_id,
        payload={"request": req.model_dump(mode="json"), "assignment_id": assignment_id,
                 "peer": peer, "start_episode": start_episode}))
    assert reply is not None
    return reply


def finish(ctl, node, run_id, timeout=30):
    wait_for(lambda: not node.runs[run_id].active, timeout, f"run {run_id} to end")
    return node.runs[run_id]


def test_lockstep_run_writes_episodes_and_checkpoints(net, node, ctl, tmp_path):
    agent = FakeAgent(net, "a1", "r1", "x1")
    assert start(ctl, request("r1")).ok
    w = finish(ctl, node, "r1")
    assert w.state == "completed", w.reason
    assert w.counters == {"malformed_actions": 0, "stale_actions": 0, "rerequests": 0}
    # Every State once, in order: (e, 0..20) for e = 0, 1 (step 20 = the episode end).
    assert [(s.episode, s.step) for s in agent.states] == \
        [(e, k) for e in range(2) for k in range(21)]
    last = agent.states[20]
    assert last.truncated.all() and last.info_arrays["energy_j"].shape == (2,)
    assert len(agent.specs) >= 1 and agent.specs[0].num_envs == 2
    assert list_episodes(tmp_path, "r1") == [0, 1]
    summary = read_episode(episode_path(tmp_path, "r1", 0))
    assert summary.message_counts == {"/state": 21, "/action": 20, "/telemetry": 21,
                                      "/scene": 21}
    assert summary.metadata["episode"]["algorithm"] == "test"
    assert summary.metadata["episode"]["seed"] == "3"
    assert sorted(p.name for p in (run_dir(tmp_path, "r1") / "sim").iterdir()) == \
        ["000001.npz", "000002.npz"]
    assert (run_dir(tmp_path, "r1") / "sim.json").is_file()
    assert w.metrics["episodes_done"] == 2


def test_sim_checkpoints_only_where_the_agent_can_pair(net, node, ctl, tmp_path,
                                                      monkeypatch):
    # checkpoint_every = 2 over 5 episodes: the agent checkpoints after 2, 4 and 5, so
    # the sim writes exactly those (1 and 3 would be useless for a resume)
    import uavris_sim.node as node_module

    written = []
    real_save = node_module.save_sim_checkpoint

    def save(path, state):
        written.append(path.name)
        real_save(path, state)

    monkeypatch.setattr(node_module, "save_sim_checkpoint", save)
    FakeAgent(net, "a1", "r1", "x1")
    assert start(ctl, request("r1", episodes=5, checkpoint_every=2)).ok
    w = finish(ctl, node, "r1")
    assert w.state == "completed", w.reason
    assert written == ["000002.npz", "000004.npz", "000005.npz"]
    assert sorted(p.name for p in (run_dir(tmp_path, "r1") / "sim").iterdir()) == written


def test_garbage_on_the_action_key_is_counted_never_fatal(net, node, ctl):
    def answer(fake, s):
        if s.step == 3 and s.episode == 0:
            return [
                b"", b"\x00\x01 random bytes", np.random.default_rng(0).bytes(300),
                fake.status(),  # a JSON message of the wrong schema
                fake.action(s, step=s.step + 7),  # wrong step
                fake.action(s, episode=s.episode + 1),  # wrong episode
                fake.action(s, run_id="other"),  # wrong run
                fake.action(s, actions=np.full((2, 7), 9)),  # out of range
                fake.action(s, actions=np.zeros((3, 7), np.int64)),  # wrong batch
                fake.action(s),  # finally the right one
            ]
        return [fake.action(s)]
    FakeAgent(net, "a1", "r1", "x1", answer)
    start(ctl, request("r1"))
    w = finish(ctl, node, "r1")
    assert w.state == "completed", w.reason
    assert w.counters["malformed_actions"] == 6
    assert w.counters["stale_actions"] == 3
    assert w.counters["rerequests"] == 0


def test_missing_action_is_re_requested(net, node, ctl):
    dropped = []

    def answer(fake, s):
        if (s.episode, s.step) == (0, 4) and not dropped:
            dropped.append(s)
            return []  # lost: the sim must ask again
        return [fake.action(s)]
    agent = FakeAgent(net, "a1", "r1", "x1", answer)
    start(ctl, request("r1"))
    w = finish(ctl, node, "r1")
    assert w.state == "completed", w.reason
    assert w.counters["rerequests"] == 1
    steps = [(s.episode, s.step) for s in agent.states]
    assert steps.count((0, 4)) == 2 and steps.count((0, 5)) == 1
    first, again = [s for s in agent.states if (s.episode, s.step) == (0, 4)]
    assert first == again


def test_too_many_re_requests_fail_the_run_with_a_reason(net, node, ctl):
    FakeAgent(net, "a1", "r1", "x1",
              lambda fake, s: [] if s.step >= 2 else [fake.action(s)])
    start(ctl, request("r1", max_rerequests=2))
    w = finish(ctl, node, "r1")
    assert w.state == "failed"
    assert "no action for episode 0 step 2 after 2 re-requests" in w.reason
    assert w.counters["rerequests"] == 2
    st = w.status()
    assert st.state == "failed" and st.counters["rerequests"] == 2


def test_agent_loss_fails_the_run_and_the_node_keeps_serving(net, node, ctl, tmp_path):
    crash_at = threading.Event()

    def answer(fake, s):
        if (s.episode, s.step) == (0, 5):
            crash_at.set()
            return []
        return [fake.action(s)]
    a1 = FakeAgent(net, "a1", "r1", "x1", answer)
    start(ctl, request("r1", action_timeout_s=30))
    crash_at.wait(20)
    a1.crash()
    w = finish(ctl, node, "r1", timeout=5)
    assert w.state == "failed" and "agent node a1 lost" in w.reason
    # the unfinished episode stays a recoverable .part
    part = episode_path(tmp_path, "r1", 0).with_name("000000.mcap.part")
    assert part.is_file() and recover_truncated(part).message_counts["/state"] >= 5
    FakeAgent(net, "a2", "r2", "x2")
    assert start(ctl, request("r2"), peer="a2", assignment_id="x2").ok
    assert finish(ctl, node, "r2").state == "completed"


def test_agent_failure_status_ends_the_run(net, node, ctl):
    def answer(fake, s):
        if s.step == 2:
            return [fake.status("failed", "out of memory")]
        return [fake.action(s)]
    agent = FakeAgent(net, "a1", "r1", "x1", answer)

    # the status must go on the status key, not the action key
    def publish(payload):
        key = topics.status("r1") if payload.startswith(b"{") else topics.action("r1")
        agent.bus.publish(key, payload, reliable_block=True)
    agent.publish = publish
    start(ctl, request("r1", action_timeout_s=30))
    w = finish(ctl, node, "r1")
    assert w.state == "failed" and "out of memory" in w.reason


def test_two_runs_at_once_do_not_mix(net, node, ctl, tmp_path):
    a1 = FakeAgent(net, "a1", "r1", "x1")
    a2 = FakeAgent(net, "a2", "r2", "x2")
    start(ctl, request("r1", seed=1))
    start(ctl, request("r2", seed=2, num_envs=3), peer="a2", assignment_id="x2")
    for rid in ("r1", "r2"):
        assert finish(ctl, node, rid).state == "completed"
    assert {s.run_id for s in a1.states} == {"r1"} and {s.run_id for s in a2.states} == {"r2"}
    assert {s.num_envs for s in a1.states} == {2} and {s.num_envs for s in a2.states} == {3}
    for w in (node.runs["r1"], node.runs["r2"]):
        assert w.counters == {"malformed_actions": 0, "stale_actions": 0, "rerequests": 0}
    for rid in ("r1", "r2"):
        for m in iter_episode(episode_path(tmp_path, rid, 1), "/state"):
            assert m.data["run_id"] == rid


def test_stop_keeps_finished_episodes_and_a_recoverable_part(net, node, ctl, tmp_path):
    reached = threading.Event()

    def answer(fake, s):
        if (s.episode, s.step) == (1, 6):
            reached.set()
            return []
        return [fake.action(s)]
    FakeAgent(net, "a1", "r1", "x1", answer)
    start(ctl, request("r1", episodes=3, action_timeout_s=30))
    reached.wait(20)
    assert ctl.stop_run("r1") == {"sim/s1": True}
    w = finish(ctl, node, "r1")
    assert w.state == "stopped"
    assert list_episodes(tmp_path, "r1") == [0]
    assert read_episode(episode_path(tmp_path, "r1", 0)).message_counts["/state"] == 21
    rec = recover_truncated(episode_path(tmp_path, "r1", 1).with_name("000001.mcap.part"))
    assert 1 <= rec.message_counts["/state"] <= 7


def test_resume_from_a_checkpoint_replays_the_uninterrupted_run(net, node, ctl, tmp_path):
    full = FakeAgent(net, "a1", "full", "x1")
    start(ctl, request("full", episodes=3))
    assert finish(ctl, node, "full").state == "completed"

    reached = threading.Event()

    def answer(fake, s):
        if (s.episode, s.step) == (2, 3):
            reached.set()
            return []
        return [fake.action(s)]
    FakeAgent(net, "a2", "part", "x2", answer)
    start(ctl, request("part", episodes=3, action_timeout_s=30), peer="a2", assignment_id="x2")
    reached.wait(20)
    ctl.stop_run("part")
    finish(ctl, node, "part")
    assert list_episodes(tmp_path, "part") == [0, 1]

    again = FakeAgent(net, "a3", "part", "x3")
    reply = start(ctl, request("part", episodes=3, resume=True), peer="a3", assignment_id="x3",
                  start_episode=2)
    assert reply.ok and reply.payload == {"start_episode": 2}
    assert finish(ctl, node, "part").state == "completed"
    assert list_episodes(tmp_path, "part") == [0, 1, 2]
    want = [s for s in full.states if s.episode == 2]
    got = again.states
    assert [(s.episode, s.step) for s in got] == [(s.episode, s.step) for s in want]
    for a, b in zip(got, want):
        assert np.array_equal(a.observations, b.observations)
        assert np.array_equal(a.rewards, b.rewards)
        assert all(np.array_equal(a.info_arrays[k], b.info_arrays[k]) for k in b.info_arrays)


def test_refusals(net, node, ctl, tmp_path):
    bad = request("r1", scenario={"name": "x", "nonsense": 1})
    reply = start(ctl, bad)
    assert not reply.ok and "scenario" in reply.reason
    reply = start(ctl, request("r1", resume=True), start_episode=1)
    assert not reply.ok and "no simulator checkpoint" in reply.reason
    reply = start(ctl, request("r1"), start_episode=2)
    assert not reply.ok and "start_episode" in reply.reason
    FakeAgent(net, "a1", "r1", "x1")
    assert start(ctl, request("r1", episodes=1)).ok
    finish(ctl, node, "r1")
    reply = start(ctl, request("r1"), assignment_id="x9")
    assert not reply.ok and "already holds episodes" in reply.reason


def test_agent_that_never_acknowledges_fails_the_handshake(net, node, ctl, monkeypatch):
    monkeypatch.setattr(sim_node, "HANDSHAKE_TIMEOUT_S", 0.5)
    bus = InMemoryBus(net)
    bus.declare_token(topics.node_token("agent", "a1"))  # alive but silent
    start(ctl, request("r1"))
    w = finish(ctl, node, "r1")
    assert w.state == "failed" and "did not acknowledge the EnvSpec" in w.reason


def test_checkpoint_roundtrip(tmp_path):
    from uavris_sim.runner import SimRun

    run = SimRun("small", 2, 5, 2)
    rec = run.start()
    while not rec.episode_over:
        rec = run.advance(np.ones((2, 7), np.int64))
    path = sim_checkpoint_path(tmp_path, 1)
    save_sim_checkpoint(path, run.state_dict())
    back = load_sim_checkpoint(path)
    other = SimRun("small", 2, 5, 2)
    other.load_state_dict(back)
    a, b = run.next_episode(), other.next_episode()
    assert np.array_equal(a.observations, b.observations)


def test_node_honours_the_feedback_observation_and_transfer_action(net, node, ctl):
    # small + both options: 12 paper dims + 5 x 2 feedback; move, 4 phases, 1 transfer
    scenario = load_scenario("small", {"observation.feedback": True,
                                       "access.power_action": "transfer"})

    def answer(fake, state):
        nvec = np.asarray(fake.specs[-1].action_nvec)
        return [fake.action(state, actions=(np.arange(state.num_envs)[:, None] + state.step
                                            + np.arange(len(nvec))[None, :]) % nvec)]

    agent = FakeAgent(net, "a1", "r1", "x1", answer=answer)
    assert start(ctl, request("r1", scenario=scenario.model_dump(mode="json"), episodes=1)).ok
    w = finish(ctl, node, "r1")
    assert w.state == "completed", w.reason
    spec = agent.specs[0]
    assert spec.observation_dim == 22 and spec.action_nvec == [5, 3, 3, 3, 3, 3]
    assert spec.action_branch_names[-1] == "transfer_0"
    assert {s.observations.shape for s in agent.states} == {(2, 22)}
    assert w.counters["malformed_actions"] == 0


def test_a_run_keeps_the_episodes_its_retention_says(net, node, ctl, tmp_path):
    """log_every=2, keep_last=2 over 6 episodes: 0, 2, 4 and the last (5) are written;
    2 is pruned once 4 and 5 exist (0, the first, is always kept)."""
    from uavris_common.retention import EpisodeRetention, read_record

    FakeAgent(net, "a1", "r1", "x1")
    assert start(ctl, request("r1", episodes=6, log_every=2, keep_last=2, keep_every=0)).ok
    w = finish(ctl, node, "r1")
    assert w.state == "completed", w.reason
    assert list_episodes(tmp_path, "r1") == [0, 4, 5]
    assert read_record(run_dir(tmp_path, "r1")).policy == EpisodeRetention(2, 2, 0)


def test_the_node_settings_are_the_default_policy_and_the_guard(net, ctl, tmp_path):
    from uavris_common.settings import Settings

    n = SimNode(InMemoryBus(net), "s1", tmp_path, max_runs=1, status_period_s=0.1)
    n.configure(Settings(data_dir=tmp_path, episode_log_every=3, episode_keep_last=0,
                         min_free_mb=1e12))  # more free space than any disk has
    n.start()
    seen = []
    watcher = InMemoryBus(net)
    watcher.subscribe(topics.status("r1"), lambda k, p: seen.append(decode_json(p, Status)))
    try:
        FakeAgent(net, "a1", "r1", "x1")
        assert start(ctl, request("r1", episodes=4)).ok
        w = finish(ctl, n, "r1")
        assert w.state == "completed", w.reason
        assert list_episodes(tmp_path, "r1") == []  # the guard held every episode
        assert w.counters["episodes_unlogged_low_disk"] == 2  # 0 and 3 (log_every=3)
        notes = [s.reason for s in seen if s.node_kind == "sim" and s.state == "running"
                 and s.reason]
        assert notes and "episode logs paused at episode 0" in notes[0]
    finally:
        n.shutdown(timeout_s=5)


# -- shadow runs (a live twin) -------------------------------------------------------------

class Vehicle:
    """Publishes a UavPose (and user 0's position) on the twin's ingest keys at 100 Hz."""

    def __init__(self, net, twin, uav_xy, user0_xy=None):
        from uavris_common.ingest import UavPose, UserPosition, encode_ingest

        self.bus = InMemoryBus(net)
        self.stop = threading.Event()
        self.paused = threading.Event()

        def loop():
            t = 0.0
            while not self.stop.wait(0.01):
                if self.paused.is_set():
                    continue
                t += 0.01
                self.bus.publish(topics.ingest_uav(twin), encode_ingest(UavPose(
                    twin=twin, t_s=t, position_m=[*uav_xy, 100.0])), reliable_block=False)
                if user0_xy is not None:
                    self.bus.publish(topics.ingest_user(twin, 0), encode_ingest(UserPosition(
                        twin=twin, t_s=t, user_id=0, position_m=[*user0_xy, 1.5])),
                        reliable_block=False)

        self.thread = threading.Thread(target=loop, daemon=True)
        self.thread.start()

    def close(self):
        self.stop.set()
        self.thread.join(2)


def test_a_shadow_run_follows_the_vehicle_and_advises(net, node, ctl, tmp_path):
    """slot_s 0.05 s: the run is paced in real time; every slot has the UAV where the
    vehicle is (hovering: no displacement, the hover energy), user 0 where its receiver
    is; the agent's moves come back as advice."""
    from uavris_common.ingest import Advice, decode_ingest
    from uavris_sim.world import WorldParams

    advice = []
    watcher = InMemoryBus(net)
    watcher.subscribe(topics.advice("field1"),
                      lambda k, p: advice.append(decode_ingest(p, Advice)))
    vehicle = Vehicle(net, "field1", (30.0, 40.0), user0_xy=(12.0, 34.0))
    try:
        scenario = load_scenario("small", {"episode.slot_s": 0.05}).model_dump(mode="json")
        FakeAgent(net, "a1", "r1", "x1")
        t0 = time.monotonic()
        assert start(ctl, request("r1", scenario=scenario, num_envs=1, episodes=2,
                                  shadow_twin="field1")).ok
        w = finish(ctl, node, "r1")
        took = time.monotonic() - t0
    finally:
        vehicle.close()
    assert w.state == "completed", w.reason
    assert took >= 2 * 20 * 0.05 * 0.9  # 40 slots of 0.05 s, paced (not as fast as it can)
    params = WorldParams.from_scenario(load_scenario("small", {"episode.slot_s": 0.05}))
    for ep in (0, 1):
        tel = [m.data for m in iter_episode(episode_path(tmp_path, "r1", ep), "/telemetry")]
        assert len(tel) == 21
        assert all(t["uav_position_m"][0][:2] == [30.0, 40.0] for t in tel)
        assert all(t["user_positions_m"][0][0] == [12.0, 34.0] for t in tel)
        powers = [t["propulsion_power_w"][0] for t in tel[2:]]
        assert max(powers) == pytest.approx(min(powers))  # hovering, slot after slot
    assert len(advice) == 40 and all(a.run_id == "r1" for a in advice)
    for a in advice:
        x, y, z = a.target_position_m
        assert params.area_min_m[0] <= x <= params.area_max_m[0] and z == params.altitude_m


def test_a_shadow_run_waits_for_its_feed_and_says_so(net, node, ctl, tmp_path, monkeypatch):
    from uavris_sim import shadow_feed

    monkeypatch.setattr(shadow_feed, "WAIT_NOTICE_AFTER_S", 0.2)
    seen = []
    watcher = InMemoryBus(net)
    watcher.subscribe(topics.status("r1"), lambda k, p: seen.append(decode_json(p, Status)))
    scenario = load_scenario("small", {"episode.slot_s": 0.02}).model_dump(mode="json")
    FakeAgent(net, "a1", "r1", "x1")
    assert start(ctl, request("r1", scenario=scenario, num_envs=1, episodes=1,
                              shadow_twin="field2")).ok
    wait_for(lambda: any(s.reason and "waiting for the UAV feed" in s.reason for s in seen),
             10, "the waiting notice")
    assert node.runs["r1"].active and node.runs["r1"].step == 0  # nothing stepped
    vehicle = Vehicle(net, "field2", (10.0, 10.0))
    try:
        w = finish(ctl, node, "r1")
    finally:
        vehicle.close()
    assert w.state == "completed", w.reason
    assert any(s.reason and "following the UAV feed again" in s.reason for s in seen)


def test_a_shadow_run_needs_one_env(net, node, ctl):
    reply = start(ctl, request("r1", num_envs=2, shadow_twin="field3"))
    assert not reply.ok and "num_envs must be 1" in reply.reason
