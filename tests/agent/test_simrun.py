"""The simulator side of a run (uavris_sim.runner.SimRun): lockstep protocol, seeding,
episode ends, resume at an episode boundary, sink hooks."""

import numpy as np
import pytest
from uavris_common.config import load_scenario
from uavris_sim import BatchedSim
from uavris_sim.runner import INFO_KEYS, SimRun, StepRecord

SMALL = load_scenario("small")
T = SMALL.episode.length_slots  # 20 slots


def _actions(run: SimRun, rng: np.random.Generator) -> np.ndarray:
    nvec = np.asarray(run.spec()["action_nvec"])
    return rng.integers(0, nvec, size=(run.num_envs, nvec.size))


def _play(run: SimRun, first: StepRecord, rng):
    """Records of one episode from ``first`` (step 0) to its last step."""
    recs = [first]
    while not recs[-1].episode_over:
        recs.append(run.advance(_actions(run, rng)))
    return recs


def test_spec_describes_the_scenario():
    run = SimRun(SMALL, 3, seed=7, episodes=2)
    spec = run.spec()
    # small: N = 4 phases, K = 2 users -> D = N + 2 + 3K = 12 (layout.ObservationLayout)
    assert spec["observation_dim"] == 4 + 2 + 3 * 2
    # move (5) + 4 phase branches + 2 power branches of 3 (paper Sec. III.B.2)
    assert spec["action_nvec"] == [5] + [3] * 4 + [3] * 2
    assert spec["noop_action"] == [2] + [1] * 6
    assert spec["action_branch_names"][0] == "move"
    assert spec["num_envs"] == 3 and spec["seed"] == 7
    assert spec["episode_length"] == T
    assert spec["scenario_hash"] == SMALL.stable_hash()
    assert spec["reward_variant"] == SMALL.reward.variant
    assert spec["scenario_name"] == "small"


def test_start_seeds_row_i_with_seed_plus_i():
    run = SimRun(SMALL, 3, seed=11, episodes=1)
    rec = run.start()
    ref = BatchedSim(SMALL, 3)
    obs, _ = ref.reset([11, 12, 13])
    np.testing.assert_array_equal(rec.observations, obs)
    one = BatchedSim(SMALL, 1)
    obs1, _ = one.reset([12])
    np.testing.assert_array_equal(rec.observations[1], obs1[0])


def test_records_episode_ends_and_run_end():
    run = SimRun(SMALL, 2, seed=0, episodes=2)
    rng = np.random.default_rng(0)
    first = run.start()
    assert (first.episode, first.step) == (0, 0)
    assert np.all(first.rewards == 0) and not first.truncated.any() and not first.terminated.any()
    assert first.observations.dtype == np.float32 and first.rewards.dtype == np.float64
    # compact info: the listed keys plus the NOMA decoding order (small is NOMA)
    assert set(first.info) == set(INFO_KEYS) | {"decoding_order"}
    recs = _play(run, first, rng)
    assert [r.step for r in recs] == list(range(T + 1))
    assert recs[-1].truncated.all() and not recs[-1].terminated.any()
    assert not any(r.truncated.any() for r in recs[:-1])
    with pytest.raises(RuntimeError):
        run.advance(_actions(run, rng))  # episode over: only next_episode() is allowed
    second = run.next_episode()
    assert (second.episode, second.step) == (1, 0)
    _play(run, second, rng)
    assert run.done
    assert run.next_episode() is None


def test_later_episodes_continue_the_streams():
    run = SimRun(SMALL, 2, seed=3, episodes=2)
    rng = np.random.default_rng(0)
    first = run.start()
    _play(run, first, rng)
    second = run.next_episode()
    # a new reset, not a reseed: episode 1 starts elsewhere than episode 0
    assert not np.array_equal(first.observations, second.observations)


def test_protocol_errors():
    run = SimRun(SMALL, 2, seed=0, episodes=1)
    with pytest.raises(RuntimeError):
        run.advance(np.zeros((2, 7), dtype=np.int64))
    run.start()
    with pytest.raises(RuntimeError):
        run.start()
    with pytest.raises(RuntimeError):
        run.next_episode()  # still running
    with pytest.raises(RuntimeError):
        run.state_dict()  # only at an episode boundary
    with pytest.raises(ValueError, match="outside"):
        run.advance(np.full((2, 7), 9))
    for bad in ({"seed": -1}, {"episodes": 0}, {"start_episode": 5}):
        kwargs = {"seed": 0, "episodes": 2, **bad}
        with pytest.raises(ValueError):
            SimRun(SMALL, 2, **kwargs)


def test_state_dict_resumes_at_the_episode_boundary():
    """Episode 1 after load_state_dict equals episode 1 of the uninterrupted run."""
    a = SimRun(SMALL, 2, seed=5, episodes=2)
    rng_a = np.random.default_rng(1)
    _play(a, a.start(), rng_a)
    snap = a.state_dict()
    rest_a = _play(a, a.next_episode(), np.random.default_rng(42))

    b = SimRun(SMALL, 2, seed=5, episodes=2)
    b.load_state_dict(snap)
    with pytest.raises(RuntimeError):
        b.start()
    rest_b = _play(b, b.next_episode(), np.random.default_rng(42))
    assert len(rest_a) == len(rest_b) == T + 1
    for ra, rb in zip(rest_a, rest_b):
        assert (ra.episode, ra.step) == (rb.episode, rb.step) == (1, ra.step)
        np.testing.assert_array_equal(ra.observations, rb.observations)
        np.testing.assert_array_equal(ra.rewards, rb.rewards)
        for key in ra.info:
            np.testing.assert_array_equal(ra.info[key], rb.info[key])

    other = SimRun(SMALL, 2, seed=6, episodes=2)
    with pytest.raises(ValueError, match="seed"):
        other.load_state_dict(snap)


def test_episode_sink_sees_every_record_and_episode_end():
    class Sink:
        def __init__(self):
            self.steps, self.ends = [], []

        def on_step(self, record, actions):
            self.steps.append((record.episode, record.step, None if actions is None else
                               actions.copy()))

        def on_episode_end(self, episode):
            self.ends.append(episode)

    sink = Sink()
    run = SimRun(SMALL, 2, seed=0, episodes=2, episode_sink=sink)
    rng = np.random.default_rng(0)
    sent = []
    rec = run.start()
    while rec is not None:
        if rec.episode_over:
            rec = run.next_episode()
            continue
        a = _actions(run, rng)
        sent.append(a)
        rec = run.advance(a)
    assert len(sink.steps) == 2 * (T + 1)
    assert sink.ends == [0, 1]
    assert [s[2] is None for s in sink.steps].count(True) == 2  # the two resets
    # each stepped record arrives with the actions that produced it
    stepped = [s[2] for s in sink.steps if s[2] is not None]
    for got, want in zip(stepped, sent):
        np.testing.assert_array_equal(got, want)
