"""The SB3 VecEnv adapter over BatchedSim: seeding like SimRun and SB3's autoreset."""

from __future__ import annotations

import numpy as np
from uavris_agent.sb3_adapter import BatchedSimVecEnv, SB3Policy
from uavris_sim import BatchedSim


def test_first_reset_seeds_rows_like_the_trainer_and_autoreset_reports_the_last_state():
    env = BatchedSimVecEnv("small", num_envs=3, seed=5)
    ref = BatchedSim("small", 3)
    np.testing.assert_array_equal(env.reset(), ref.reset(5)[0])
    noop = np.tile(np.asarray(ref.params.actions.noop), (3, 1))
    length = ref.scenario.episode.length_slots
    for t in range(length):
        env.step_async(noop)
        obs, reward, done, infos = env.step_wait()
        ref_obs, ref_reward, _, truncated, _ = ref.step(noop)
        np.testing.assert_array_equal(reward, ref_reward.astype(np.float32))
        if t < length - 1:
            assert not done.any()
            np.testing.assert_array_equal(obs, ref_obs)
    assert done.all() and truncated.all()
    for i in range(3):
        np.testing.assert_array_equal(infos[i]["terminal_observation"], ref_obs[i])
        assert infos[i]["TimeLimit.truncated"] is True
    # the next episode continues each row's stream, as SimRun.next_episode does
    np.testing.assert_array_equal(obs, ref.reset(None)[0])


def test_sb3_policy_maps_joint_actions_to_branches():
    class Model:
        def predict(self, obs, deterministic):
            assert deterministic
            return np.array([0, 7]), None

    a = SB3Policy(Model(), [2, 4]).act(np.zeros((2, 3)))
    assert a.tolist() == [[0, 0], [1, 3]]


def test_train_ppo_writes_a_learning_curve_and_continues_it(tmp_path):
    """One metrics row per round, as ``uavris train`` writes (the curve of Fig. 6 for
    PPO); a resumed run appends its rounds, numbered on."""
    from uavris_agent.learner import METRIC_COLUMNS
    from uavris_agent.run_files import read_metrics
    from uavris_agent.sb3_adapter import train_ppo

    opts = {"n_steps": 20, "batch_size": 20, "n_epochs": 1, "net_arch": [8]}
    train_ppo("small", 2, 0, tmp_path, num_envs=2, options=opts)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [r["episode"] for r in rows] == [0, 1]
    assert list(rows[0]) == list(METRIC_COLUMNS)
    assert rows[1]["env_steps"] == 2 * 20 * 2  # two rounds of 20 slots x 2 rows
    for r in rows:
        assert 0.0 <= r["satisfied_fraction"] <= 1.0 and r["energy_j"] > 0
    train_ppo("small", 3, 0, tmp_path, num_envs=2, options=opts, resume=True)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [r["episode"] for r in rows] == [0, 1, 2]
    before = (tmp_path / "ppo.zip").read_bytes()
    train_ppo("small", 3, 0, tmp_path, num_envs=2, options=opts, resume=True)  # done already
    assert (tmp_path / "ppo.zip").read_bytes() == before
    assert len(read_metrics(tmp_path / "metrics.csv")) == 3
