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
