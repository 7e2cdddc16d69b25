"""EpisodeLogger: one MCAP file per episode, bounded slice, step-index log times."""

import numpy as np
import pytest

from uavris_common.episode_log import iter_episode, read_episode, recover_truncated
from uavris_common.settings import episode_path, list_episodes
from uavris_sim.episode_sink import (
    EpisodeLogger,
    action_message,
    state_message,
    telemetry_message,
)
from uavris_sim.runner import SimRun


def play(tmp_path, run_id="r1", num_envs=6, episodes=2, log_envs=2, seed=4, stop_at=None):
    logger = EpisodeLogger(tmp_path, run_id, "small", seed=seed, algorithm="static",
                           num_envs=num_envs, episodes_total=episodes, log_envs=log_envs)
    run = SimRun("small", num_envs, seed, episodes, episode_sink=logger)
    rng = np.random.default_rng(0)
    nvec = np.asarray(run.spec()["action_nvec"])
    rec = run.start()
    while rec is not None:
        if stop_at is not None and (rec.episode, rec.step) == stop_at:
            logger.abort()
            return logger, run
        if rec.episode_over:
            rec = run.next_episode()
        else:
            rec = run.advance(rng.integers(0, nvec, size=(num_envs, len(nvec))))
    return logger, run


def test_one_file_per_episode_with_the_logged_slice(tmp_path):
    logger, run = play(tmp_path)
    assert list_episodes(tmp_path, "r1") == [0, 1]
    path = episode_path(tmp_path, "r1", 1)
    summary = read_episode(path)
    assert summary.message_counts == {"/state": 21, "/action": 20, "/telemetry": 21,
                                      "/scene": 21}
    meta = summary.metadata["episode"]
    assert (meta["episode"], meta["logged_envs"], meta["num_envs"]) == ("1", "2", "6")
    assert meta["scenario_name"] == "small" and meta["algorithm"] == "static"
    assert "version.numpy" in meta and "result" in summary.metadata
    states = [m for m in iter_episode(path, "/state")]
    assert all(len(m.data["rewards"]) == 2 for m in states)  # the slice, not all 6 envs
    assert all(len(m.data["info_arrays"]["energy_j"]) == 2 for m in states)
    actions = [m for m in iter_episode(path, "/action")]
    assert [m.data["step"] for m in actions] == list(range(20))
    assert all(np.shape(m.data["actions"]) == (2, 7) for m in actions)


def test_log_time_is_the_step_index_times_the_slot(tmp_path):
    play(tmp_path, episodes=1)
    path = episode_path(tmp_path, "r1", 0)
    slot_ns = 1_000_000_000  # small: slot_s = 1
    for topic in ("/state", "/telemetry", "/scene"):
        msgs = list(iter_episode(path, topic))
        assert [m.log_time_ns for m in msgs] == [k * slot_ns for k in range(21)]
    # the action answering State k is logged at k's time
    for m in iter_episode(path, "/action"):
        assert m.log_time_ns == m.data["step"] * slot_ns
    summary = read_episode(path)
    assert (summary.start_time_ns, summary.end_time_ns) == (0, 20 * slot_ns)


def test_same_seed_same_files(tmp_path):
    play(tmp_path / "a")
    play(tmp_path / "b")
    for ep in (0, 1):
        a = [(m.topic, m.log_time_ns, m.data) for m in iter_episode(
            episode_path(tmp_path / "a", "r1", ep))]
        b = [(m.topic, m.log_time_ns, m.data) for m in iter_episode(
            episode_path(tmp_path / "b", "r1", ep))]
        assert a == b


def test_scene_static_entities_only_at_step_zero(tmp_path):
    play(tmp_path, episodes=1)
    scenes = list(iter_episode(episode_path(tmp_path, "r1", 0), "/scene"))
    ids = [[e["id"] for e in m.data["entities"]] for m in scenes]
    assert "ris" in ids[0] and "buildings" in ids[0]
    assert all("ris" not in i and "uav" in i and "links" in i for i in ids[1:])


def test_abort_keeps_a_recoverable_part(tmp_path):
    play(tmp_path, episodes=2, stop_at=(1, 12))
    assert list_episodes(tmp_path, "r1") == [0]
    part = episode_path(tmp_path, "r1", 1).with_name("000001.mcap.part")
    rec = recover_truncated(part)
    assert rec.message_counts["/state"] == 13  # steps 0..12 were recorded


def test_messages_match_the_record(tmp_path):
    run = SimRun("small", 3, 1, 1)
    rec = run.start()
    s = state_message("r1", rec, 2)
    assert s.num_envs == 2 and np.array_equal(s.observations, rec.observations[:2])
    assert np.array_equal(s.info_arrays["rates_bps"], rec.info["rates_bps"][:2])
    full = state_message("r1", rec)
    assert full.num_envs == 3
    t = telemetry_message("r1", rec, 5)  # more than B: all rows
    assert len(t.uav_position_m) == 3
    assert t.rate_min_bps == float(rec.info["rate_min_bps"][0])
    assert t.energy_j == list(rec.info["energy_j"])
    a = action_message("r1", 0, 4, np.ones((3, 7), np.int64), 1)
    assert a.actions.shape == (1, 7) and a.step == 4


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="log_envs"):
        EpisodeLogger(tmp_path, "r1", "small", seed=0, algorithm="x", num_envs=2,
                      episodes_total=1, log_envs=0)
    logger = EpisodeLogger(tmp_path, "r1", "small", seed=0, algorithm="x", num_envs=2,
                           episodes_total=1)
    run = SimRun("small", 2, 0, 1)
    rec = run.start()
    rec.step = 3  # a record before its episode's step 0
    with pytest.raises(RuntimeError, match="before the step-0 record"):
        logger.on_step(rec, None)


def test_explicit_folder(tmp_path):
    logger = EpisodeLogger(tmp_path / "unused", "r1", "small", seed=0, algorithm="x",
                           num_envs=2, episodes_total=1, folder=tmp_path / "out" / "episodes")
    run = SimRun("small", 2, 0, 1, episode_sink=logger)
    rec = run.start()
    while not rec.episode_over:
        rec = run.advance(np.ones((2, 7), np.int64))
    assert [p.name for p in logger.finished] == ["000000.mcap"]
    assert logger.finished[0].parent == tmp_path / "out" / "episodes"
    assert not (tmp_path / "unused").exists()


def test_a_kill_at_any_step_loses_at_most_two_steps(tmp_path):
    """The .part on disk after every step (what a SIGKILL would leave) holds all but at
    most the last two steps' messages (four a step) of the episode."""
    import shutil

    logger = EpisodeLogger(tmp_path, "k1", "small", seed=1, algorithm="static", num_envs=2,
                           episodes_total=1, log_envs=2, flush_interval_s=None)  # by count
    run = SimRun("small", 2, 1, 1, episode_sink=logger)
    nvec = np.asarray(run.spec()["action_nvec"])
    rng = np.random.default_rng(0)
    rec = run.start()
    snap = tmp_path / "snap.mcap.part"
    worst = 0
    while True:
        rec = run.advance(rng.integers(0, nvec, size=(2, len(nvec))))
        writer = logger._writer
        if writer is None:  # the episode ended: its file is finished
            break
        shutil.copyfile(writer.part, snap)
        lost = writer.message_count - len(recover_truncated(snap).messages)
        worst = max(worst, lost)
    assert 0 < worst <= 2 * 4 - 1, worst
    logger.abort()


# -- retention and the disk guard ---------------------------------------------------------

def play_policy(tmp_path, episodes, **kw):
    """Run ``episodes`` episodes of ``small`` (B = 2) through a logger built with ``kw``."""
    logger = EpisodeLogger(tmp_path, "r1", "small", seed=0, algorithm="static", num_envs=2,
                           episodes_total=episodes, **kw)
    run = SimRun("small", 2, 0, episodes, episode_sink=logger)
    rec = run.start()
    while rec is not None:
        rec = run.next_episode() if rec.episode_over else run.advance(np.ones((2, 7),
                                                                              np.int64))
    return logger


def test_retention_writes_and_keeps_what_the_policy_says(tmp_path):
    from uavris_common.retention import EpisodeRetention, read_record

    policy = EpisodeRetention(log_every=3, keep_last=2, keep_every=4)
    logger = play_policy(tmp_path, 10, retention=policy)
    # written: 0, 3, 6, 9 (9 is the last); kept: the newest two (6, 9) and 0 (e % 4 == 0)
    assert list_episodes(tmp_path, "r1") == [0, 6, 9]
    assert logger.finished_count == 4
    rec = read_record(tmp_path / "runs" / "r1")
    assert rec.policy == policy and rec.episodes_total == 10 and rec.low_disk == []
    summary = read_episode(episode_path(tmp_path, "r1", 6))
    assert summary.message_counts["/state"] == 21  # a logged episode is whole


def test_disk_guard_skips_episodes_and_says_so_once(tmp_path):
    from uavris_common.retention import EpisodeRetention, read_record

    notes = []
    logger = play_policy(tmp_path, 3, retention=EpisodeRetention.keep_all(),
                         min_free_mb=1e12, on_notice=notes.append)  # more than any disk
    assert list_episodes(tmp_path, "r1") == []
    assert logger.episodes_skipped_low_disk == 3 and logger.low_disk
    assert len(notes) == 1 and "paused at episode 0" in notes[0]
    assert read_record(tmp_path / "runs" / "r1").low_disk == [[0, 2]]
    assert not list((tmp_path / "runs" / "r1" / "episodes").glob("*.part")) \
        if (tmp_path / "runs" / "r1" / "episodes").exists() else True
