"""Run-control protocol against InMemoryBus: discovery, handshake, refusal, stop, node loss.

The nodes here are minimal RunNode subclasses whose workers just wait to be stopped, so
only the protocol is under test (the real sim/agent nodes: tests/sim, tests/agent).
"""

import threading
import time

import pytest

from uavris_common import topics
from uavris_common.bus import InMemoryBus
from uavris_common.control import (
    NoIdleNodes,
    RunController,
    RunNode,
    RunRequest,
    RunStartError,
    RunWorker,
    new_run_id,
)
from uavris_common.messages import Control, ControlReply, Status, decode_json, encode_json

pytestmark = pytest.mark.timeout(30)

SCENARIO = {"name": "tiny"}  # the fake nodes never build it


class IdleWorker(RunWorker):
    def run(self):
        self.state = "running"
        self.publish_status()
        while True:
            self.next_item(0.05)


def node_class(kind, refuse=None):
    class Node(RunNode):
        def create_worker(self, run_id, assignment_id, request, payload):
            if refuse:
                raise ValueError(refuse)
            w = IdleWorker(self, run_id, assignment_id, request, payload["peer"])
            w.peer_kind = "agent" if kind == "sim" else "sim"
            w.watch_peer()
            w.reply_payload = {"start_episode": 0}
            return w
    Node.kind = kind
    return Node


def start_node(net, kind, node_id, *, max_runs=1, refuse=None, tmp="/nonexistent"):
    node = node_class(kind, refuse)(InMemoryBus(net), node_id, tmp, max_runs=max_runs,
                                    status_period_s=0.1)
    node.start()
    return node


def request(run_id=None, **kw):
    return RunRequest(run_id=run_id, scenario=SCENARIO, algorithm="random", episodes=3, **kw)


def wait_for(pred, timeout=10.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def ctl(net):
    c = RunController(InMemoryBus(net), ping_timeout_s=0.5, control_timeout_s=1.0)
    yield c
    c.close()


def test_discovery_and_ping(net, ctl):
    s1 = start_node(net, "sim", "s1")
    start_node(net, "agent", "a1", max_runs=3)
    ctl.wait_for_nodes(1, 1, timeout_s=5)
    replies = {r.node_id: r for r in ctl.nodes()}
    assert set(replies) == {"s1", "a1"}
    assert replies["a1"].max_runs == 3 and replies["a1"].free_slots == 3
    assert ctl.live_nodes("sim") == [("sim", "s1")]
    s1.shutdown()
    wait_for(lambda: ctl.live_nodes("sim") == [], what="token gone")
    with pytest.raises(TimeoutError, match="1 sim"):
        ctl.wait_for_nodes(1, 1, timeout_s=0.3)


def test_start_run_assigns_an_idle_pair_then_reports_busy(net, ctl):
    start_node(net, "sim", "s1")
    start_node(net, "agent", "a1")
    ctl.wait_for_nodes()
    seen = []
    ctl.watch(seen.append)
    a = ctl.start_run(request("r1"))
    assert (a.run_id, a.sim_node, a.agent_node, a.start_episode) == ("r1", "s1", "a1", 0)
    wait_for(lambda: {s.node_kind for s in seen if isinstance(s, Status) and s.run_id == "r1"
                      and s.state == "running"} == {"sim", "agent"}, what="running statuses")
    assert all(s.assignment_id == a.assignment_id for s in seen if isinstance(s, Status))
    with pytest.raises(RunStartError, match="already active"):
        ctl.start_run(request("r1"))
    with pytest.raises(NoIdleNodes, match="no idle sim node: s1 \\(runs: r1\\)"):
        ctl.start_run(request("r2"))


def test_run_ids_are_generated_and_valid(net, ctl):
    start_node(net, "sim", "s1")
    start_node(net, "agent", "a1")
    ctl.wait_for_nodes()
    a = ctl.start_run(request())
    assert topics.validate_id(a.run_id) == a.run_id and a.run_id.startswith("run-")
    assert new_run_id() != new_run_id()


def test_two_runs_on_nodes_with_two_slots(net, ctl):
    start_node(net, "sim", "s1", max_runs=2)
    start_node(net, "agent", "a1", max_runs=2)
    ctl.wait_for_nodes()
    ctl.start_run(request("r1"))
    ctl.start_run(request("r2"))
    with pytest.raises(NoIdleNodes):
        ctl.start_run(request("r3"))


def test_least_loaded_node_is_chosen(net, ctl):
    start_node(net, "sim", "s1", max_runs=2)
    start_node(net, "sim", "s2", max_runs=2)
    start_node(net, "agent", "a1", max_runs=4)
    ctl.wait_for_nodes(2, 1)
    sims = {ctl.start_run(request(f"r{i}")).sim_node for i in range(2)}
    assert sims == {"s1", "s2"}


def test_agent_refusal_names_the_reason(net, ctl):
    start_node(net, "sim", "s1")
    start_node(net, "agent", "a1", refuse="unknown algorithm 'x'")
    ctl.wait_for_nodes()
    with pytest.raises(RunStartError, match="unknown algorithm 'x'"):
        ctl.start_run(request("r1"))


def test_sim_refusal_rolls_the_agent_back(net, ctl):
    start_node(net, "sim", "s1", refuse="scenario: bad")
    agent = start_node(net, "agent", "a1")
    ctl.wait_for_nodes()
    with pytest.raises(RunStartError, match="scenario: bad"):
        ctl.start_run(request("r1"))
    wait_for(lambda: agent.runs["r1"].state == "stopped", what="agent rolled back")
    assert ctl.nodes("agent")[0].free_slots == 1


def test_stop_run_stops_both_sides(net, ctl):
    nodes = [start_node(net, "sim", "s1"), start_node(net, "agent", "a1")]
    ctl.wait_for_nodes()
    ctl.start_run(request("r1"))
    assert ctl.stop_run("r1") == {"sim/s1": True, "agent/a1": True}
    out = ctl.wait_run("r1", timeout_s=5)
    assert out.state == "stopped" and out.reason == "stopped by request"
    # the outcome is known from the first node that reports; the other may still be
    # winding down (a busy machine): once both have, a second stop finds nothing
    wait_for(lambda: not any(n.runs["r1"].active for n in nodes), what="both runs ended")
    assert ctl.stop_run("r1") == {"sim/s1": False, "agent/a1": False}
    ctl.start_run(request("r2"))  # the slots are free again


def test_node_loss_fails_the_run_and_notifies(net, ctl):
    sim = start_node(net, "sim", "s1")
    agent = start_node(net, "agent", "a1")
    ctl.wait_for_nodes()
    events = []
    ctl.watch_nodes(lambda kind, node_id, alive: events.append((kind, node_id, alive)))
    ctl.start_run(request("r1"))
    sim.bus.close()  # like a crash: the token goes, nothing is said
    out = ctl.wait_run("r1", timeout_s=5)
    assert out.state == "failed" and "sim node s1 lost" in out.reason
    wait_for(lambda: ("sim", "s1", False) in events, what="node event")
    # the agent noticed too (its worker watches the sim's token)
    wait_for(lambda: agent.runs["r1"].state == "failed", what="agent failed the run")
    assert "sim node s1 lost" in agent.runs["r1"].reason


def test_retried_start_with_the_same_assignment_is_idempotent(net, ctl):
    start_node(net, "sim", "s1")
    agent = start_node(net, "agent", "a1")
    ctl.wait_for_nodes()
    msg = Control(command="start_run", run_id="r1",
                  payload={"request": request("r1").model_dump(mode="json"),
                           "assignment_id": "a1b2", "peer": "s1"})
    first = ctl.command("agent", "a1", msg)
    again = ctl.command("agent", "a1", msg)
    assert first.ok and again.ok and again.payload == first.payload
    assert list(agent.runs) == ["r1"]


@pytest.mark.parametrize("payload,match", [
    ({}, "bad start_run payload"),
    ({"request": {"scenario": {}, "algorithm": "x", "episodes": 0}, "assignment_id": "a1",
      "peer": "s1"}, "bad start_run payload"),
    ({"request": request("other").model_dump(mode="json"), "assignment_id": "a1",
      "peer": "s1"}, "request.run_id"),
    ({"request": request("r1").model_dump(mode="json"), "assignment_id": "a/1",
      "peer": "s1"}, "bad start_run payload"),
])
def test_bad_start_payloads_are_refused(net, ctl, payload, match):
    start_node(net, "agent", "a1")
    ctl.wait_for_nodes(0, 1)
    reply = ctl.command("agent", "a1", Control(command="start_run", run_id="r1",
                                               payload=payload))
    assert not reply.ok and match in reply.reason


def test_garbage_control_bytes_get_a_refusal(net):
    start_node(net, "sim", "s1")
    bus = InMemoryBus(net)
    (key, raw), = bus.query(topics.control_node("sim", "s1"), b"\xff garbage")
    reply = decode_json(raw, ControlReply)
    assert not reply.ok and "bad control message" in reply.reason


def test_statuses_of_an_earlier_attempt_are_ignored(net, ctl):
    start_node(net, "sim", "s1")
    start_node(net, "agent", "a1")
    ctl.wait_for_nodes()
    a = ctl.start_run(request("r1"))
    stale = Status(run_id="r1", node_id="a1", node_kind="agent", state="failed",
                   reason="old attempt", assignment_id="aold")
    InMemoryBus(net).publish(topics.status("r1"), encode_json(stale), reliable_block=True)
    fresh = Status(run_id="r1", node_id="a1", node_kind="agent", state="running",
                   assignment_id=a.assignment_id)
    InMemoryBus(net).publish(topics.status("r1"), encode_json(fresh), reliable_block=True)
    net.drain()
    wait_for(lambda: ctl.latest("r1").get("agent") is not None, what="status")
    assert ctl.latest("r1")["agent"].state != "failed" and ctl.outcome("r1") is None


def test_shutdown_stops_runs_and_refuses_new_ones(net, ctl):
    sim = start_node(net, "sim", "s1")
    start_node(net, "agent", "a1")
    ctl.wait_for_nodes()
    ctl.start_run(request("r1"))
    t = threading.Thread(target=sim.shutdown, args=("node shutting down",))
    t.start()
    t.join(10)
    assert sim.runs["r1"].state == "stopped"
    out = ctl.wait_run("r1", timeout_s=5)
    assert out.state in ("stopped", "failed")


@pytest.mark.parametrize("bad", [
    {"run_id": "a/b"}, {"episodes": 0}, {"num_envs": 0}, {"surprise": 1},
    {"action_timeout_s": float("inf")}, {"algorithm": ""},
])
def test_run_request_validation(bad):
    data = {"scenario": SCENARIO, "algorithm": "ddqn", "episodes": 2, **bad}
    with pytest.raises(ValueError):
        RunRequest.model_validate(data)


def test_node_options_take_max_runs_from_the_setting_and_the_flag(monkeypatch):
    from uavris_common.control import node_options

    monkeypatch.setenv("UAVRIS_MAX_RUNS", "3")
    assert node_options("sim", ["--node-id", "s1"])[2:] == ("s1", 3)
    assert node_options("sim", ["--node-id", "s1", "--max-runs", "2"])[3] == 2
    monkeypatch.delenv("UAVRIS_MAX_RUNS")
    assert node_options("agent", ["--node-id", "a1"])[3] == 1


@pytest.mark.parametrize("env, argv, needle", [
    ({"UAVRIS_MAX_RUNS": "0"}, [], "max_runs"),
    ({"UAVRIS_MAX_RUNS": "many"}, [], "max_runs"),
    ({}, ["--max-runs", "0"], "--max-runs must be >= 1"),
    ({}, ["--node-id", "../x"], "node_id"),
])
def test_node_options_refuse_bad_values_with_exit_2(monkeypatch, capsys, env, argv, needle):
    from uavris_common.control import node_options

    for key, value in env.items():
        monkeypatch.setenv(key, value)
    with pytest.raises(SystemExit) as exc:
        node_options("sim", argv)
    assert exc.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.parametrize("telemetry", [True, False])
def test_watchers_get_telemetry_only_when_asked(net, telemetry):
    from .test_messages import make_telemetry

    ctl = RunController(InMemoryBus(net), ping_timeout_s=0.5, telemetry=telemetry)
    got: list = []
    ctl.watch(got.append)
    pub = InMemoryBus(net)
    try:
        pub.publish(topics.telemetry("run1"), encode_json(make_telemetry()), reliable_block=False)
        pub.publish(topics.status("run1"), encode_json(Status(
            run_id="run1", node_kind="sim", node_id="s1", state="running")),
            reliable_block=True)
        deadline = time.monotonic() + 5
        while not any(isinstance(m, Status) for m in got) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)  # the telemetry sample went first: it would be here by now
        kinds = sorted(type(m).__name__ for m in got)
        assert kinds == (["Status", "Telemetry"] if telemetry else ["Status"])
    finally:
        ctl.close()
        pub.close()


def test_describe_run_tells_how_a_run_was_started(net, ctl):
    start_node(net, "sim", "s1")
    start_node(net, "agent", "a1")
    ctl.wait_for_nodes(1, 1, 5)
    a = ctl.start_run(request("desc-1", seed=4))
    reply = ctl.describe_run("sim", "s1", "desc-1")
    assert reply is not None and reply.ok and reply.command == "describe_run"
    p = reply.payload
    assert (p["assignment_id"], p["peer"], p["state"]) == (a.assignment_id, "a1", "running")
    assert RunRequest.model_validate(p["request"]) == a.request
    assert ctl.describe_run("agent", "a1", "desc-1").payload["peer"] == "s1"
    unknown = ctl.describe_run("sim", "s1", "nope-1")
    assert unknown is not None and not unknown.ok and "not known" in unknown.reason


def test_status_of_an_attempt_made_elsewhere_reaches_watchers_not_the_outcome(net, ctl):
    """A resume started by another client: its Status goes to watchers (the gateway
    adopts it); ctl's own outcome follows only the attempt ctl made."""
    start_node(net, "sim", "s1")
    start_node(net, "agent", "a1")
    ctl.wait_for_nodes(1, 1, 5)
    a = ctl.start_run(request("att-1"))
    seen = []
    ctl.watch(lambda m: seen.append(m) if isinstance(m, Status) else None)
    bus = InMemoryBus(net)
    for attempt, state in ((a.assignment_id, "running"), ("aelsewhere01", "completed")):
        bus.publish(topics.status("att-1"), encode_json(Status(
            run_id="att-1", node_id="s1", node_kind="sim", state=state,
            assignment_id=attempt)), reliable_block=True)
    wait_for(lambda: any(m.assignment_id == "aelsewhere01" for m in seen), what="delivery")
    assert ctl.latest("att-1")["sim"].assignment_id == a.assignment_id
