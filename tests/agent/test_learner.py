"""The agent side of a run (uavris_agent.learner): transitions, metrics, policies,
determinism. Hand-built records, no simulator, except for the determinism check."""

import math

import numpy as np
import pytest
import torch
from uavris_agent.baselines import RandomPolicy, StaticPolicy
from uavris_agent.dqn import DQNAgent
from uavris_agent.greedy import GreedyPolicy
from uavris_agent.learner import ALGOS, METRIC_COLUMNS, AgentRun, make_policy
from uavris_agent.qlearning import QLearningAgent
from uavris_agent.train import drive
from uavris_sim.runner import SimRun, StepRecord

torch.set_num_threads(1)

B, D = 2, 3
SPEC = {
    "num_envs": B,
    "observation_dim": D,
    "action_nvec": [5, 3],
    "action_branch_names": ["move", "power_0"],
    "noop_action": [2, 1],
    "episode_length": 3,
}
# Never learn during the hand-built episodes: only the stored transitions matter.
NO_UPDATES = {"learning_starts": 10_000}


def _record(step, obs, rewards, truncated=False, terminated=False, energy=None, sat=None,
            rate=None, episode=0):
    info = {
        "energy_j": np.asarray(energy if energy is not None else [0.0] * B, dtype=np.float64),
        "propulsion_power_w": np.asarray(energy if energy is not None else [0.0] * B),
        "satisfied": np.asarray(sat if sat is not None else [[True, True]] * B),
        "sum_rate_bps": np.asarray(rate if rate is not None else [0.0] * B),
    }
    return StepRecord(
        episode, step, np.asarray(obs, dtype=np.float32), np.asarray(rewards, dtype=np.float64),
        np.full(B, terminated), np.full(B, truncated), info,
    )


OBS = [(np.full((B, D), 0.1 * (k + 1)) + np.arange(B)[:, None] * 0.01).astype(np.float32)
       for k in range(4)]
REWARDS = [np.zeros(B), np.array([1.0, 2.0]), np.array([3.0, 4.0]), np.array([5.0, 6.0])]


def _episode(run: AgentRun, terminated_last=False, episode=0):
    """Feed steps 0..3 (the last one truncated, or terminated); return the answers."""
    answers = []
    for k in range(4):
        last = k == 3
        rec = _record(k, OBS[k], REWARDS[k], truncated=last and not terminated_last,
                      terminated=last and terminated_last,
                      energy=[100.0 * k, 10.0 * k] if k else [1e9, 1e9],
                      sat=[[True, False], [True, True]] if k else [[False, False]] * B,
                      rate=[2e6, 4e6], episode=episode)
        answers.append(run.on_record(rec))
    return answers


def test_reward_at_step_k_belongs_to_the_action_at_step_k_minus_1():
    run = AgentRun(SPEC, "ddqn", NO_UPDATES, seed=0)
    answers = _episode(run)
    assert answers[3] is None  # the last record is not answered
    for a in answers[:3]:
        assert a.shape == (B, 2) and a.dtype == np.int64
    stored = run.policy.replay.contents()
    assert len(run.policy.replay) == 3 * B  # 3 transitions per row, rows in order
    for k in range(3):
        rows = slice(k * B, (k + 1) * B)
        np.testing.assert_array_equal(stored["obs"][rows], OBS[k])
        np.testing.assert_array_equal(stored["actions"][rows], answers[k])
        np.testing.assert_array_equal(stored["rewards"][rows], REWARDS[k + 1])
        np.testing.assert_array_equal(stored["next_obs"][rows], OBS[k + 1])
    # truncation (time limit) is not terminal: every target keeps bootstrapping
    assert not stored["dones"].any()


def test_terminated_rows_are_stored_as_done():
    run = AgentRun(SPEC, "ddqn", NO_UPDATES, seed=0)
    answers = _episode(run, terminated_last=True)
    assert answers[3] is None
    dones = run.policy.replay.contents()["dones"]
    np.testing.assert_array_equal(dones, [False] * 4 + [True] * 2)


def test_metrics_row_of_a_hand_built_episode():
    run = AgentRun(SPEC, "ddqn", NO_UPDATES, seed=0)
    _episode(run)
    row = run.last_metrics
    assert list(row) == list(METRIC_COLUMNS)
    # reward: per row sums 1+3+5 = 9 and 2+4+6 = 12, mean over envs 10.5
    assert row["reward"] == pytest.approx(10.5)
    # energy: steps 1..3 only (step 0 holds 1e9): rows 600 J and 60 J, mean 330 J
    assert row["energy_j"] == pytest.approx(330.0)
    # mean power over (env, slot): (100+10 + 200+20 + 300+30) / 6 = 110 W
    assert row["mean_power_w"] == pytest.approx(110.0)
    # satisfied: 3 of 4 (env, user) pairs in each of slots 1..3 (step 0 excluded)
    assert row["satisfied_fraction"] == pytest.approx(0.75)
    assert row["sum_rate_mbps"] == pytest.approx(3.0)
    assert math.isnan(row["loss"])  # no update before learning_starts
    assert row["lr"] == pytest.approx(0.1) and row["epsilon"] == pytest.approx(0.1)
    assert row["env_steps"] == 3 * B and row["episode"] == 0
    # eq. (28) after n_e = 1 finished episode: alpha_0 / (1 + eta n_e) = 0.1 / 1.001
    assert run.policy.learning_rate == pytest.approx(0.1 / 1.001)
    assert run.episodes_done == 1


def test_updates_per_step_and_losses():
    opts = {"learning_starts": 2, "batch_size": 4, "updates_per_step": 3}
    run = AgentRun(SPEC, "ddqn", opts, seed=0)
    _episode(run)
    # 3 steps x 3 updates, every one past learning_starts
    assert run.policy.grad_steps == 9
    assert math.isfinite(run.last_metrics["loss"])


def test_out_of_order_records_and_bad_shapes_are_refused():
    run = AgentRun(SPEC, "random", None, seed=0)
    run.on_record(_record(0, OBS[0], REWARDS[0]))
    with pytest.raises(ValueError, match="out of order"):
        run.on_record(_record(2, OBS[2], REWARDS[2]))
    with pytest.raises(ValueError, match="shape"):
        run.on_record(_record(1, np.zeros((B, D + 1)), REWARDS[1]))


def test_state_dict_only_between_episodes_and_round_trip():
    run = AgentRun(SPEC, "ddqn", {"learning_starts": 2, "batch_size": 4}, seed=3)
    run.on_record(_record(0, OBS[0], REWARDS[0]))
    with pytest.raises(RuntimeError):
        run.state_dict()
    run = AgentRun(SPEC, "ddqn", {"learning_starts": 2, "batch_size": 4}, seed=3)
    _episode(run)
    twin = AgentRun(SPEC, "ddqn", {"learning_starts": 2, "batch_size": 4}, seed=99)
    twin.load_state_dict(run.state_dict())
    a = _episode(run, episode=1)
    b = _episode(twin, episode=1)
    for x, y in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(x, y)
    assert run.last_metrics["loss"] == twin.last_metrics["loss"]
    with pytest.raises(ValueError, match="algo"):
        AgentRun(SPEC, "random", None, 0).load_state_dict(run.state_dict())


@pytest.mark.parametrize(
    "algo, cls",
    [("ddqn", DQNAgent), ("dqn", DQNAgent), ("qlearning", QLearningAgent),
     ("random", RandomPolicy), ("static", StaticPolicy), ("greedy", GreedyPolicy)],
)
def test_make_policy_kinds(algo, cls):
    assert isinstance(make_policy(algo, SPEC, None, 0), cls)


def test_make_policy_learning_rates():
    ddqn = make_policy("ddqn", SPEC, {"lr": 0.05}, 0)
    assert ddqn.config.lr_schedule == "decaying" and ddqn.learning_rate == 0.05
    for lr in (0.1, 0.01, 0.005):  # Fig. 3 of the paper
        dqn = make_policy("dqn", SPEC, {"lr": lr}, 0)
        assert dqn.config.lr_schedule == "fixed"
        dqn.on_episode_end(500)
        assert dqn.learning_rate == lr
    # a rate below the default floor (0.001) is accepted: the floor follows it down
    assert make_policy("ddqn", SPEC, {"lr": 1e-4}, 0).config.lr_floor == 1e-4
    static = make_policy("static", SPEC, None, 0)
    np.testing.assert_array_equal(static.act(np.zeros((B, D))), [[2, 1]] * B)


@pytest.mark.parametrize(
    "algo, options, match",
    [
        ("sarsa", None, "ddqn, dqn, qlearning, random, static, greedy"),
        ("ddqn", {"bogus": 1}, "bogus"),
        ("ddqn", {"gamma": 2.0}, "gamma"),
        ("ddqn", {"lr_schedule": "fixed"}, "dqn"),
        ("dqn", {"lr_schedule": "decaying"}, "ddqn"),
        ("ddqn", {"seed": 1}, "seed"),
        ("random", {"lr": 0.1}, "no options"),
    ],
)
def test_make_policy_rejects_bad_input(algo, options, match):
    with pytest.raises(ValueError, match=match):
        make_policy(algo, SPEC, options, 0)


def test_algo_list():
    assert ALGOS == ("ddqn", "dqn", "qlearning", "random", "static", "greedy", "ddqn-tuned",
                     "weakest", "ppo-batched")


def _short_run(seed, episodes=2):
    sim = SimRun("small", 4, seed, episodes)
    agent = AgentRun(sim.spec(), "ddqn", {"learning_starts": 32, "batch_size": 16}, seed)
    first = sim.start()
    first_actions = agent.on_record(first).copy()
    rec = sim.advance(first_actions)
    drive(sim, agent, rec)
    return first_actions, agent.metrics


def test_same_seed_same_first_actions_and_losses():
    a1, m1 = _short_run(4)
    a2, m2 = _short_run(4)
    np.testing.assert_array_equal(a1, a2)
    assert [r["loss"] for r in m1] == [r["loss"] for r in m2]
    assert all(math.isfinite(r["loss"]) for r in m1)
    assert [r["reward"] for r in m1] == [r["reward"] for r in m2]
    a3, m3 = _short_run(5)
    assert not np.array_equal(a1, a3) or m1[0]["loss"] != m3[0]["loss"]


def test_updates_per_env_step_sets_the_update_rate_whatever_the_batch():
    """updates_per_env_step r: after n transitions floor(r n) gradient steps, at B = 64 as
    at B = 4 (a large batch keeps the paper's updates per transition)."""
    from uavris_sim.runner import SimRun

    for b, r in ((64, 1 / 16), (4, 0.3)):
        sim = SimRun("small", b, 0, 2)
        agent = AgentRun(sim.spec(), "ddqn", {"updates_per_env_step": r, "learning_starts": 1,
                                               "batch_size": 8}, 0)
        drive(sim, agent, sim.start())
        assert agent.env_steps == 2 * 20 * b
        assert agent.policy.grad_steps == int(r * agent.env_steps + 1e-9), (b, r)
    with pytest.raises(ValueError, match="updates_per_step or updates_per_env_step"):
        AgentRun(SimRun("small", 2, 0, 1).spec(), "ddqn",
                 {"updates_per_env_step": 0.5, "updates_per_step": 2}, 0)
