"""Crashes, garbage and concurrency with real processes (router, sim, agent nodes).

* SIGKILL the sim node mid-episode: finished episodes read back complete, the torn
  ``.part`` is recoverable up to the tear, the run is marked failed within 5 s; a
  restarted sim node resumes the run from the last checkpoint and the finished run
  equals an uninterrupted in-process run.
* SIGKILL an agent node: the sim fails that run within 5 s and keeps serving another.
* Garbage on the action key: no crash, counted in the sim's Status.
* Two runs at once on the same nodes: no mixing (each equals its in-process twin).
"""

import math
import threading
import time

import numpy as np
import pytest

from uavris_agent.train import read_metrics, train
from uavris_common import topics
from uavris_common.config import load_scenario
from uavris_common.episode_log import iter_episode, read_episode, recover_truncated
from uavris_common.messages import Action, Status, encode_action, encode_json
from uavris_common.settings import episode_path, list_episodes, run_dir

from twinlib import DDQN_OPTIONS, small_request, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]

LOSS_DEADLINE_S = 5.0  # the requirement: a lost node's run is failed within 5 s


def same_metrics(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        for k in w:
            if k != "wall_s":
                assert (math.isnan(w[k]) and math.isnan(g[k])) or g[k] == w[k], (k, g, w)


def latest(twin, run_id, kind):
    return twin.ctl.latest(run_id).get(kind)


def test_sim_sigkill_mid_episode_then_resume(twin, tmp_path):
    twin.start_node("sim", "s1")
    twin.start_node("agent", "a1")
    twin.wait_nodes("s1", "a1")
    long_episodes = {"episode.length_slots": 60}  # room to kill in the middle of one
    scenario = load_scenario("small", long_episodes).model_dump(mode="json")
    req = small_request("crash", scenario=scenario, episodes=5, checkpoint_every=2)
    mid_episode = threading.Event()

    def on_message(msg):  # Telemetry comes every step: kill at step 15 of episode 3
        if getattr(msg, "kind", "") == "telemetry" and msg.run_id == "crash" \
                and msg.episode == 3 and msg.step >= 15:
            mid_episode.set()
    twin.ctl.watch(on_message)
    twin.ctl.start_run(req)
    assert mid_episode.wait(40), "episode 3 never got to step 15"
    twin.kill("s1")
    killed = time.monotonic()
    out = twin.ctl.wait_run("crash", timeout_s=LOSS_DEADLINE_S)
    assert out.state == "failed" and "sim node s1 lost" in out.reason

    def agent_failed():
        s = latest(twin, "crash", "agent")
        return s is not None and s.state == "failed"
    wait_for(agent_failed, max(LOSS_DEADLINE_S - (time.monotonic() - killed), 0.1),
             "the agent to fail the run")
    assert "sim node s1 lost" in latest(twin, "crash", "agent").reason

    done = list_episodes(twin.data_dir, "crash")
    assert done == [0, 1, 2]
    for ep in done:  # every finished episode reads back complete
        counts = read_episode(episode_path(twin.data_dir, "crash", ep)).message_counts
        assert counts == {"/state": 61, "/action": 60, "/telemetry": 61, "/scene": 61}
    part = episode_path(twin.data_dir, "crash", 3).with_name("000003.mcap.part")
    rec = recover_truncated(part)
    assert rec.metadata["episode"]["episode"] == "3"
    steps = [m.data["step"] for m in rec.messages if m.topic == "/state"]
    assert len(steps) >= 10 and steps == list(range(len(steps)))  # a clean prefix

    # Restart the sim node and resume: both sides continue from episode 2's checkpoint.
    twin.start_node("sim", "s1")
    twin.wait_nodes("s1", "a1")
    a = twin.ctl.start_run(req.model_copy(update={"resume": True}))
    assert a.start_episode == 2
    out = twin.ctl.wait_run("crash", timeout_s=40)
    assert out.state == "completed", f"{out.reason}\n{twin.logs_tail()}"
    folder = run_dir(twin.data_dir, "crash")
    wait_for(lambda: len(read_metrics(folder / "metrics.csv")) == 5, 10, "metrics")
    assert list_episodes(twin.data_dir, "crash") == list(range(5))
    assert not part.exists()  # episode 3 was replayed and finished
    ref = train("small", "ddqn", episodes=5, seed=req.seed, num_envs=req.num_envs,
                options=DDQN_OPTIONS, overrides=long_episodes, out_dir=tmp_path / "ref",
                progress=False)
    same_metrics(read_metrics(folder / "metrics.csv"), ref.metrics)


def test_agent_sigkill_fails_its_run_and_the_sim_serves_another(twin, tmp_path):
    twin.start_node("sim", "s1", max_runs=2)
    twin.start_node("agent", "a1")
    twin.start_node("agent", "a2")
    twin.wait_nodes("s1", "a1", "a2")
    doomed = twin.ctl.start_run(small_request("doomed", episodes=200), agent_node="a1")
    kept = twin.ctl.start_run(small_request("kept", episodes=4, seed=3), agent_node="a2")
    assert (doomed.sim_node, kept.sim_node) == ("s1", "s1")
    wait_for(lambda: (latest(twin, "doomed", "sim") or Status(
        run_id="x", node_id="x", node_kind="sim", state="queued")).state == "running",
        20, "doomed run running")
    twin.kill("a1")
    killed = time.monotonic()

    def sim_failed():
        s = latest(twin, "doomed", "sim")
        return s is not None and s.state == "failed"
    wait_for(sim_failed, LOSS_DEADLINE_S, "the sim to fail the run")
    assert time.monotonic() - killed <= LOSS_DEADLINE_S
    assert "agent node a1 lost" in latest(twin, "doomed", "sim").reason
    out = twin.ctl.wait_run("kept", timeout_s=40)
    assert out.state == "completed", out.reason
    assert twin.children["s1"].alive
    # and the freed slot takes a new run
    twin.ctl.start_run(small_request("after", episodes=1), agent_node="a2")
    assert twin.ctl.wait_run("after", timeout_s=30).state == "completed"


def test_garbage_on_the_action_key_is_counted(twin):
    twin.start_node("sim", "s1")
    twin.start_node("agent", "a1")
    twin.wait_nodes("s1", "a1")
    twin.ctl.start_run(small_request("junk", episodes=100, algorithm="random", options={},
                                     log_episodes=False))
    # Past the first episode, so that episode 0 step 0 below is stale for sure (at that
    # very step the sim would read the content, and count it malformed).
    wait_for(lambda: (latest(twin, "junk", "sim") or Status(
        run_id="x", node_id="x", node_kind="sim", state="queued")).episode >= 1,
        30, "the run's second episode")
    key = topics.action("junk")
    pub = twin.bus.session.declare_publisher(key)
    wait_for(lambda: pub.matching_status.matching, 10, "the sim's subscriber to be known")
    rng = np.random.default_rng(0)
    malformed = [b"", rng.bytes(64), rng.bytes(4096), b"UVRB" + rng.bytes(100),
                 encode_json(Status(run_id="junk", node_id="x", node_kind="agent",
                                    state="running"))]
    # Stale before anything else: episode/step are checked first (content unread).
    stale = [encode_action(Action(run_id="junk", episode=0, step=0,
                                  actions=np.full((4, 7), 99))),
             encode_action(Action(run_id="junk", episode=10**5, step=3,
                                  actions=np.zeros((4, 7), np.int64))),
             encode_action(Action(run_id="elsewhere", episode=0, step=0,
                                  actions=np.zeros((4, 7), np.int64)))]
    for payload in malformed + stale:
        pub.put(payload)
    pub.undeclare()
    out = twin.ctl.wait_run("junk", timeout_s=120)
    assert out.state == "completed", out.reason
    counters = out.statuses["sim"].counters
    assert counters["malformed_actions"] == len(malformed)
    assert counters["stale_actions"] >= len(stale)
    if counters["rerequests"] == 0:  # no re-request: no duplicate answers either
        assert counters["stale_actions"] == len(stale)
    assert twin.children["s1"].alive and twin.children["a1"].alive


def test_two_runs_at_once_do_not_mix(twin, tmp_path):
    twin.start_node("sim", "s1", max_runs=2)
    twin.start_node("agent", "a1", max_runs=2)
    twin.wait_nodes("s1", "a1")
    reqs = {"left": small_request("left", episodes=3, seed=1, num_envs=4),
            "right": small_request("right", episodes=3, seed=2, num_envs=3)}
    for req in reqs.values():
        a = twin.ctl.start_run(req)
        assert (a.sim_node, a.agent_node) == ("s1", "a1")
    for run_id, req in reqs.items():
        out = twin.ctl.wait_run(run_id, timeout_s=40)
        assert out.state == "completed", out.reason
        folder = run_dir(twin.data_dir, run_id)
        wait_for(lambda: len(read_metrics(folder / "metrics.csv")) == 3, 10, "metrics")
        ref = train("small", "ddqn", episodes=3, seed=req.seed, num_envs=req.num_envs,
                    options=DDQN_OPTIONS, out_dir=tmp_path / f"ref-{run_id}", progress=False)
        same_metrics(read_metrics(folder / "metrics.csv"), ref.metrics)
        for ep in range(3):
            for m in iter_episode(episode_path(twin.data_dir, run_id, ep), "/state"):
                assert m.data["run_id"] == run_id
                assert len(m.data["rewards"]) == req.num_envs
