"""Agent node logic against InMemoryBus with a scripted fake simulator.

The fake simulator plays a real ``SimRun``, so the node's answers can be compared with
an ``AgentRun`` fed the same records in-process: same actions, same metrics.
"""

import math
import queue
import time

import numpy as np
import pytest

from uavris_agent.learner import AgentRun
from uavris_agent import node as node_module
from uavris_agent.node import AgentNode, load_agent_checkpoint
from uavris_agent.train import evaluate, load_checkpoint, read_metrics
from uavris_common import topics
from uavris_common.bus import InMemoryBus, InMemoryNetwork
from uavris_common.config import load_scenario
from uavris_common.control import RunController, RunRequest
from uavris_common.messages import (
    Control,
    EnvSpec,
    State,
    Status,
    decode_action,
    decode_json,
    encode_json,
    encode_state,
)
from uavris_common.settings import run_dir
from uavris_sim.runner import SimRun

pytestmark = pytest.mark.timeout(60)

SMALL = load_scenario("small")


def wait_for(pred, timeout=20.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


class FakeSim:
    """Plays a SimRun over the bus like a sim node (token, spec handshake, States)."""

    def __init__(self, net, run_id, assignment_id, episodes=2, num_envs=2, seed=0,
                 node_id="s1"):
        self.bus = InMemoryBus(net)
        self.run_id, self.assignment_id = run_id, assignment_id
        self.token = self.bus.declare_token(topics.node_token("sim", node_id))
        self.sim = SimRun(SMALL, num_envs, seed, episodes)
        self.spec = EnvSpec(run_id=run_id, **self.sim.spec())
        self.actions: queue.Queue = queue.Queue()
        self.statuses: list[Status] = []
        self.bus.subscribe(topics.action(run_id), lambda k, p: self.actions.put(p))
        self.bus.subscribe(topics.status(run_id), self._on_status)

    def _on_status(self, key, payload):
        s = decode_json(payload, Status)
        if s.node_kind == "agent":
            self.statuses.append(s)

    def handshake(self, timeout=10):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.bus.publish(topics.spec(self.run_id), encode_json(self.spec),
                             reliable_block=True)
            time.sleep(0.05)
            if any(s.state == "running" and s.assignment_id == self.assignment_id
                   for s in self.statuses):
                return
        raise AssertionError("no ack")

    def state_payload(self, rec):
        return encode_state(State(run_id=self.run_id, episode=rec.episode, step=rec.step,
                                  observations=rec.observations, rewards=rec.rewards,
                                  terminated=rec.terminated, truncated=rec.truncated,
                                  info_arrays=rec.info))

    def send(self, payload, timeout=10):
        self.bus.publish(topics.state(self.run_id), payload, reliable_block=True)
        return decode_action(self.actions.get(timeout=timeout))

    def play(self, records_out=None, before_advance=None):
        """The whole run; returns every Action received (acks included)."""
        got = []
        rec = self.sim.start()
        while rec is not None:
            if records_out is not None:
                records_out.append(rec)
            payload = self.state_payload(rec)
            act = self.send(payload)
            assert (act.episode, act.step) == (rec.episode, rec.step)
            got.append(act)
            if before_advance is not None:
                before_advance(self, rec, payload, act)
            rec = self.sim.next_episode() if rec.episode_over else self.sim.advance(act.actions)
        return got


@pytest.fixture
def node(net, tmp_path):
    n = AgentNode(InMemoryBus(net), "a1", tmp_path, max_runs=2, status_period_s=0.1)
    n.start()
    yield n
    n.shutdown(timeout_s=5)


def request(run_id, **kw):
    base = dict(run_id=run_id, scenario=SMALL.model_dump(mode="json"), algorithm="ddqn",
                episodes=2, seed=0, num_envs=2, checkpoint_every=1,
                options={"learning_starts": 10, "batch_size": 8})
    base.update(kw)
    return RunRequest(**base)


def start(ctl, req, assignment_id="x1", peer="s1"):
    return ctl.command("agent", "a1", Control(
        command="start_run", run_id=req.run_id,
        payload={"request": req.model_dump(mode="json"), "assignment_id": assignment_id,
                 "peer": peer}))


def test_answers_like_an_in_process_agent_run(net, node, ctl, tmp_path):
    req = request("r1")
    sim = FakeSim(net, "r1", "x1")
    assert start(ctl, req).ok
    sim.handshake()
    records = []
    got = sim.play(records)
    wait_for(lambda: node.runs["r1"].state == "completed", what="completion")
    ref = AgentRun(sim.sim.spec(), "ddqn", dict(req.options), 0)
    want = [ref.on_record(r) for r in records]
    for a, w, r in zip(got, want, records):
        if w is None:  # an episode's end: acknowledged with the no-op
            assert r.episode_over
            assert (a.actions == np.asarray(sim.spec.noop_action)).all()
        else:
            assert np.array_equal(a.actions, w)
    rows = read_metrics(run_dir(tmp_path, "r1") / "metrics.csv")
    assert len(rows) == 2
    for row, w in zip(rows, ref.metrics):
        for k, v in w.items():
            if k != "wall_s":
                assert (math.isnan(v) and math.isnan(row[k])) or row[k] == v, k
    final = [s for s in sim.statuses if s.state == "completed"][-1]
    assert final.metrics["episodes_done"] == 2 and final.counters["duplicate_states"] == 0
    # drawn with the final checkpoint, before the run reports completed
    curve = run_dir(tmp_path, "r1") / "learning_curve.png"
    assert curve.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_duplicate_states_get_the_cached_action_without_learning(net, node, ctl):
    req = request("r1")
    sim = FakeSim(net, "r1", "x1")
    start(ctl, req)
    sim.handshake()
    dup = []

    def again(fake, rec, payload, act):
        if rec.step in (3, 20):  # a re-request mid-episode and at the episode end
            repeat = fake.send(payload)
            assert repeat == act
            dup.append(rec.step)
    got = sim.play(before_advance=again)
    wait_for(lambda: node.runs["r1"].state == "completed", what="completion")
    w = node.runs["r1"]
    assert w.counters["duplicate_states"] == len(dup) == 4
    assert w.agent.env_steps == 2 * 20 * 2  # every transition learnt once
    assert len(got) == 42


def test_malformed_and_stale_states_are_counted(net, node, ctl):
    sim = FakeSim(net, "r1", "x1")
    start(ctl, request("r1", episodes=1))
    sim.handshake()
    rec = sim.sim.start()
    first = sim.state_payload(rec)
    act = sim.send(first)
    key = topics.state("r1")
    for junk in (b"", b"junk", encode_json(sim.spec), b"UVRB\xff\xff\xff\xff"):
        sim.bus.publish(key, junk, reliable_block=True)
    other = State(run_id="r1", episode=0, step=1, observations=np.zeros((3, 12), np.float32),
                  rewards=np.zeros(3), terminated=np.zeros(3, bool),
                  truncated=np.zeros(3, bool))
    sim.bus.publish(key, encode_state(other), reliable_block=True)  # wrong batch size
    rec1 = sim.sim.advance(act.actions)
    act1 = sim.send(sim.state_payload(rec1))
    assert (act1.episode, act1.step) == (0, 1)
    sim.bus.publish(key, first, reliable_block=True)  # older than the last answered
    net.drain()
    w = node.runs["r1"]
    wait_for(lambda: w.counters["stale_states"] == 1, what="stale counted")
    assert w.counters["malformed_states"] == 5 and w.state == "running"


def test_sim_loss_fails_the_run(net, node, ctl):
    sim = FakeSim(net, "r1", "x1")
    start(ctl, request("r1"))
    sim.handshake()
    sim.send(sim.state_payload(sim.sim.start()))
    sim.bus.close()
    wait_for(lambda: node.runs["r1"].state == "failed", timeout=5, what="failure")
    assert "sim node s1 lost" in node.runs["r1"].reason


def test_checkpoint_is_the_trainers_format_and_resumes(net, node, ctl, tmp_path):
    sim = FakeSim(net, "r1", "x1", episodes=2)
    start(ctl, request("r1", episodes=3))  # the run wants 3, the fake plays 2
    sim.handshake()
    sim.play()
    wait_for(lambda: len(node.runs["r1"].agent.metrics) == 2, what="2 episodes")
    ckpt_path = run_dir(tmp_path, "r1") / "checkpoint.pt"
    # written after the acknowledgement: wait for the one of episode 2
    wait_for(lambda: ckpt_path.is_file() and load_checkpoint(ckpt_path)["episodes_done"] == 2,
             what="checkpoint of 2 episodes")
    ckpt = load_checkpoint(ckpt_path)  # the in-process trainer reads it
    assert ckpt["episodes_done"] == 2 and ckpt["algo"] == "ddqn" and ckpt["sim"] is None
    result = evaluate(ckpt_path, episodes=1, seed=1)  # `uavris eval` works on it
    assert len(result.metrics) == 1
    assert load_agent_checkpoint(ckpt_path)["agent"]["episodes_done"] == 2
    ctl.stop_run("r1")
    wait_for(lambda: node.runs["r1"].state == "stopped", what="stop")
    reply = start(ctl, request("r1", episodes=3, resume=True), assignment_id="x2")
    assert reply.ok and reply.payload == {"start_episode": 2}
    w = node.runs["r1"]
    sim2 = FakeSim(net, "r1", "x2", episodes=3)
    sim2.sim.load_state_dict(sim.sim.state_dict())  # the sim's own checkpoint, in effect
    sim2.handshake()
    rec = sim2.sim.next_episode()
    assert rec.episode == 2
    act = sim2.send(sim2.state_payload(rec))
    assert (act.episode, act.step) == (2, 0)
    assert len(w.agent.metrics) == 2 and w.agent.episodes_done == 2


def test_refusals(net, node, ctl, tmp_path):
    reply = start(ctl, request("r1", algorithm="alphazero"))
    assert not reply.ok and "unknown algorithm" in reply.reason
    folder = run_dir(tmp_path, "r2")
    folder.mkdir(parents=True)
    (folder / "metrics.csv").write_text("episode\n")
    reply = start(ctl, request("r2"))
    assert not reply.ok and "already holds a run" in reply.reason


def test_bad_options_fail_the_run_with_a_reason(net, node, ctl):
    sim = FakeSim(net, "r1", "x1")
    start(ctl, request("r1", options={"no_such_option": 1}))
    for _ in range(40):
        sim.bus.publish(topics.spec("r1"), encode_json(sim.spec), reliable_block=True)
        if node.runs["r1"].state == "failed":
            break
        time.sleep(0.05)
    assert node.runs["r1"].state == "failed"
    assert "no_such_option" in node.runs["r1"].reason


def test_the_sim_stopping_the_run_stops_the_agent_side(net, node, ctl):
    sim = FakeSim(net, "r1", "x1")
    start(ctl, request("r1"))
    sim.handshake()
    other = Status(run_id="r1", node_id="s0", node_kind="sim", state="failed",
                   assignment_id="old")  # another attempt: ignored
    stop = Status(run_id="r1", node_id="s1", node_kind="sim", state="stopped",
                  reason="node shutting down", assignment_id="x1")
    for msg in (other, stop):
        sim.bus.publish(topics.status("r1"), encode_json(msg), reliable_block=True)
    wait_for(lambda: node.runs["r1"].state == "stopped", timeout=5, what="stop")
    assert "node shutting down" in node.runs["r1"].reason


@pytest.mark.parametrize("argv, threads", [(["--node-id", "a9"], 1),
                                           (["--threads", "3", "--node-id", "a9"], 3)])
def test_main_sets_torch_threads_then_serves(monkeypatch, argv, threads):
    calls = []
    monkeypatch.setattr(node_module.torch, "set_num_threads", lambda n: calls.append(n))
    monkeypatch.setattr(node_module, "serve_node", lambda cls, rest: (cls, rest))
    assert node_module.main(argv) == (AgentNode, ["--node-id", "a9"])
    assert calls == [threads]


def test_main_refuses_zero_threads(monkeypatch, capsys):
    monkeypatch.setattr(node_module, "serve_node", lambda cls, rest: 0)
    with pytest.raises(SystemExit) as exc:
        node_module.main(["--threads", "0"])
    assert exc.value.code == 2 and "--threads must be >= 1" in capsys.readouterr().err


# --- both real nodes on one bus: the callback hot path and its re-entrant fallback -----

@pytest.mark.parametrize("threaded", [True, False])
def test_real_sim_and_agent_nodes_complete_a_run_on_any_bus(tmp_path, threaded):
    """Threaded bus: Actions/States are answered in the delivery callbacks (the zenoh
    case). Synchronous bus: every publish delivers in the publisher's thread, so a
    callback that publishes re-enters the other node's callback: those deliveries go
    to the worker threads instead (no recursion, no deadlock), with the same result."""
    from uavris_sim.node import SimNode

    net = InMemoryNetwork(threaded=threaded)
    sim_node = SimNode(InMemoryBus(net), "s1", tmp_path, status_period_s=0.1)
    agent_node = AgentNode(InMemoryBus(net), "a1", tmp_path, status_period_s=0.1)
    sim_node.start()
    agent_node.start()
    c = RunController(InMemoryBus(net), control_timeout_s=5)
    try:
        c.wait_for_nodes(1, 1, 10)
        req = request("r1", algorithm="random", options={}, episodes=3, num_envs=3,
                      checkpoint_every=2)
        c.start_run(req)
        outcome = c.wait_run("r1", 40)
        assert outcome.state == "completed", outcome.reason
        sim_w, agent_w = sim_node.runs["r1"], agent_node.runs["r1"]
        assert sim_w.counters == {"malformed_actions": 0, "stale_actions": 0,
                                  "rerequests": 0}
        assert agent_w.counters == {"malformed_states": 0, "stale_states": 0,
                                    "duplicate_states": 0}
        assert agent_w.agent.env_steps == 3 * 20 * 3
        assert len(read_metrics(run_dir(tmp_path, "r1") / "metrics.csv")) == 3
        # sim checkpoints only where the agent's pair with them: 2 (a multiple of
        # checkpoint_every) and 3 (the last episode), not 1
        assert sorted(p.name for p in (run_dir(tmp_path, "r1") / "sim").iterdir()) == \
            ["000002.npz", "000003.npz"]
        # the in-process reference: same episodes, same rewards
        ref_sim = SimRun(SMALL, 3, 0, 3)
        ref = AgentRun(ref_sim.spec(), "random", {}, 0)
        from uavris_agent.train import drive
        drive(ref_sim, ref, ref_sim.start())
        rows = read_metrics(run_dir(tmp_path, "r1") / "metrics.csv")
        assert [r["reward"] for r in rows] == [w["reward"] for w in ref.metrics]
    finally:
        c.close()
        sim_node.shutdown(timeout_s=5)
        agent_node.shutdown(timeout_s=5)


def test_a_long_run_holds_a_bounded_tail_of_metrics_rows(net, node, ctl, tmp_path,
                                                         monkeypatch):
    """With METRICS_KEPT = 1 the node holds at most 2 rows (trimmed in blocks) and
    checkpoints 1, while metrics.csv and the learning curve have every episode; a
    resumed run gets its earlier rows back from the file."""
    monkeypatch.setattr(node_module, "METRICS_KEPT", 1)
    sim = FakeSim(net, "r1", "x1", episodes=3)
    start(ctl, request("r1", episodes=4))  # the run wants 4, the fake plays 3
    sim.handshake()
    sim.play()
    folder = run_dir(tmp_path, "r1")
    wait_for(lambda: node.runs["r1"].agent.metrics_count == 3, what="3 episodes")
    w = node.runs["r1"]
    assert len(w.agent.metrics) <= 2
    wait_for(lambda: load_checkpoint(folder / "checkpoint.pt")["episodes_done"] == 3,
             what="checkpoint of 3 episodes")
    state = load_agent_checkpoint(folder / "checkpoint.pt")["agent"]
    assert len(state["metrics"]) == 1 and state["metrics_count"] == 3
    assert state["metrics"][0]["episode"] == 2
    assert [r["episode"] for r in read_metrics(folder / "metrics.csv")] == [0, 1, 2]
    ctl.stop_run("r1")
    wait_for(lambda: node.runs["r1"].state == "stopped", what="stop")
    reply = start(ctl, request("r1", episodes=4, resume=True), assignment_id="x2")
    assert reply.ok and reply.payload == {"start_episode": 3}
    sim2 = FakeSim(net, "r1", "x2", episodes=4)
    sim2.sim.load_state_dict(sim.sim.state_dict())
    sim2.handshake()
    rec = sim2.sim.next_episode()
    while rec is not None:
        act = sim2.send(sim2.state_payload(rec))
        rec = sim2.sim.next_episode() if rec.episode_over else sim2.sim.advance(act.actions)
    wait_for(lambda: node.runs["r1"].state == "completed", what="the resumed run to end")
    rows = read_metrics(folder / "metrics.csv")
    assert [r["episode"] for r in rows] == [0, 1, 2, 3]
    assert (folder / "learning_curve.png").is_file()


def test_metrics_kept_must_be_a_positive_integer():
    spec = SimRun(SMALL, 2, 0, 1).spec()
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="metrics_kept"):
            AgentRun(spec, "static", metrics_kept=bad)
