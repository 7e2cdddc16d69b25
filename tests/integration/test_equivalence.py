"""Over Zenoh (router + sim node + agent node, separate processes) == in-process.

Same scenario (``small``), algorithm (D-DQN, learning from the first episode; and the
batched PPO, updating within the first episode), seed:
the networked run's metrics.csv equals the in-process trainer's (``wall_s`` apart), and
every MCAP episode file holds the same messages (payloads, log times, sequence numbers)
and metadata as the trainer's own logs (``train(log_episodes=True)`` with the same run
id, through the same ``EpisodeLogger``). Log times derive from the step index, so
nothing needs masking.
"""

import math
from collections import defaultdict

import pytest
import torch

from uavris_agent.train import read_metrics, train
from uavris_common.algorithms import algo_scenario_overrides
from uavris_common.config import load_scenario
from uavris_common.episode_log import iter_episode, read_episode
from uavris_common.launcher import peer_env
from uavris_common.settings import episode_path, list_episodes, run_dir

from twinlib import DDQN_OPTIONS, small_request, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

EPISODES, SEED, NUM_ENVS, RUN_ID = 5, 11, 4, "eq-run"


def assert_same_rows(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert set(g) == set(w)
        for key in w:
            if key == "wall_s":
                continue
            a, b = g[key], w[key]
            assert (isinstance(a, float) and math.isnan(a) and math.isnan(b)) or a == b, \
                (g["episode"], key, a, b)


def by_topic(path):
    out = defaultdict(list)
    for m in iter_episode(path):
        out[m.topic].append((m.sequence, m.log_time_ns, m.data))
    return {t: sorted(v, key=lambda x: x[0]) for t, v in out.items()}


# ppo-batched: rollouts of 8 slots (2 updates per 20-slot episode, one cut mid-rollout)
CASES = {"ddqn": DDQN_OPTIONS, "ppo-batched": {"rollout_steps": 8, "minibatches": 2}}


@pytest.mark.parametrize("algo", list(CASES))
def test_zenoh_run_equals_in_process_run(twin, tmp_path, algo):
    twin.start_node("sim", "s1")
    # on the CPU as the in-process run below, also on a machine with a GPU
    twin.spawn("a1", "agent", "--node-id", "a1", "--max-runs", "1", "--device", "cpu",
               "--threads", "1", env=peer_env(twin.env))
    twin.wait_nodes("s1", "a1")
    base = load_scenario("small")
    # the settings the gateway adds for the algorithm (ppo-batched: ddqn-tuned's spaces)
    scenario = load_scenario("small", algo_scenario_overrides(algo, base=base) or None)
    req = small_request(RUN_ID, episodes=EPISODES, seed=SEED, num_envs=NUM_ENVS,
                        checkpoint_every=2, algorithm=algo, options=CASES[algo],
                        scenario=scenario.model_dump(mode="json"))
    a = twin.ctl.start_run(req)
    assert (a.sim_node, a.agent_node) == ("s1", "a1")

    # In-process, meanwhile: the trainer, logging its episodes (4 rows = the whole batch),
    # with the agent node's torch threads (1, as it was started): thread counts change
    # rounding
    torch.set_num_threads(1)
    inproc_dir = tmp_path / "inproc"
    inproc = train(scenario, algo, episodes=EPISODES, seed=SEED, num_envs=NUM_ENVS,
                   options=CASES[algo], out_dir=inproc_dir, progress=False,
                   checkpoint_every=2, log_episodes=True, run_id=RUN_ID, device="cpu")
    assert any(not math.isnan(r["loss"]) for r in inproc.metrics), "no learning happened"

    outcome = twin.ctl.wait_run(RUN_ID, timeout_s=90)
    assert outcome.state == "completed", f"{outcome.reason}\n{twin.logs_tail()}"
    sim_status = outcome.statuses["sim"]
    assert sim_status.counters == {"malformed_actions": 0, "stale_actions": 0,
                                   "rerequests": 0}

    folder = run_dir(twin.data_dir, RUN_ID)
    # the agent writes its files after the final acknowledgement: wait for the last row
    wait_for(lambda: len(read_metrics(folder / "metrics.csv")) == EPISODES, 10, "metrics")
    assert_same_rows(read_metrics(folder / "metrics.csv"), inproc.metrics)

    assert list_episodes(twin.data_dir, RUN_ID) == list(range(EPISODES))
    ref_names = sorted(p.name for p in (inproc_dir / "episodes").iterdir())
    assert ref_names == [f"{ep:06d}.mcap" for ep in range(EPISODES)]
    for ep in range(EPISODES):
        net_path = episode_path(twin.data_dir, RUN_ID, ep)
        ref_path = inproc_dir / "episodes" / net_path.name
        got, want = by_topic(net_path), by_topic(ref_path)
        assert set(got) == {"/state", "/action", "/telemetry", "/scene"}
        for topic in want:
            assert got[topic] == want[topic], f"episode {ep} {topic} differs"
        assert read_episode(net_path).metadata == read_episode(ref_path).metadata
        # actions, rewards and energies are in there, for all 4 envs (log_envs = B)
        assert len(got["/action"][0][2]["actions"]) == NUM_ENVS
