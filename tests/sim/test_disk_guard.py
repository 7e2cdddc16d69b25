"""The disk guard on a real, small filesystem (a tmpfs mounted for the test, as root).

Filling it proves: below ``min_free_mb`` no episode file is written and the run goes
on; a write that fails for lack of space drops only that episode's partial file;
finished files are never touched (same bytes before and after); checkpoints are still
written (they have priority over episode logs); logging resumes when space is back.
"""

import hashlib
import os
import shutil
import subprocess

import numpy as np
import pytest

from uavris_common.retention import EpisodeRetention, read_record
from uavris_common.settings import list_episodes
from uavris_sim.episode_sink import EpisodeLogger
from uavris_sim.runner import SimRun


@pytest.fixture
def small_fs(tmp_path):
    """A 4 MiB tmpfs at tmp_path/fs, unmounted afterwards."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI and the dev machine run as root)")
    mnt = tmp_path / "fs"
    mnt.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], check=True)
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(fs, leave_bytes):
    """Write fs/filler until at most ``leave_bytes`` are free (0: until ENOSPC)."""
    with open(fs / "filler", "ab") as f:
        while True:
            free = shutil.disk_usage(fs).free
            if free <= leave_bytes:
                return
            try:
                f.write(b"\0" * min(64 * 1024, max(4096, free - leave_bytes)))
                f.flush()
            except OSError:
                return


def digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.glob("*.mcap"))}


class Stepper:
    """Plays ``small`` (B = 2) one episode at a time through a logger."""

    def __init__(self, logger, episodes):
        self.run = SimRun("small", 2, 0, episodes, episode_sink=logger)
        self.rec = None

    def episode(self):
        """Play the next episode from its step 0 to its end."""
        self.rec = self.run.start() if self.rec is None else self.run.next_episode()
        while not self.rec.episode_over:
            self.rec = self.run.advance(np.ones((2, 7), np.int64))


def test_below_the_threshold_no_episode_is_written_and_the_run_goes_on(small_fs):
    notes = []
    logger = EpisodeLogger(small_fs, "r1", "small", seed=0, algorithm="static", num_envs=2,
                           episodes_total=6, retention=EpisodeRetention.keep_all(),
                           min_free_mb=1.0, on_notice=notes.append)
    play = Stepper(logger, 6)
    play.episode()
    play.episode()
    eps = small_fs / "runs" / "r1" / "episodes"
    before = digests(eps)
    assert list(before) == ["000000.mcap", "000001.mcap"]
    fill(small_fs, 512 * 1024)  # half a MiB free: below the 1 MiB threshold
    play.episode()
    play.episode()
    assert list_episodes(small_fs, "r1") == [0, 1]
    assert digests(eps) == before  # nothing written is touched
    assert not list(eps.glob("*.part"))
    assert len(notes) == 1 and "paused at episode 2" in notes[0]
    (small_fs / "filler").unlink()
    play.episode()
    assert list_episodes(small_fs, "r1") == [0, 1, 4]
    assert "resumed at episode 4" in notes[-1]
    assert read_record(small_fs / "runs" / "r1").low_disk == [[2, 3]]


def test_a_write_that_fails_for_space_drops_only_that_episode(small_fs):
    notes = []
    logger = EpisodeLogger(small_fs, "r1", "small", seed=0, algorithm="static", num_envs=2,
                           episodes_total=4, retention=EpisodeRetention.keep_all(),
                           min_free_mb=0, on_notice=notes.append)  # the guard is off
    play = Stepper(logger, 4)
    play.episode()
    eps = small_fs / "runs" / "r1" / "episodes"
    before = digests(eps)
    fill(small_fs, 0)  # full: the next episode's writes fail with ENOSPC
    play.episode()  # no exception: the run goes on
    assert digests(eps) == before
    assert not list(eps.glob("*.part"))  # the torn partial file is gone
    assert logger.episodes_skipped_low_disk == 1
    assert "a write failed" in notes[0]
    (small_fs / "filler").unlink()
    play.episode()
    assert list_episodes(small_fs, "r1") == [0, 2]


def test_the_trainer_checkpoints_while_the_guard_holds_episode_logs(small_fs):
    from uavris_agent.run_files import load_checkpoint
    from uavris_agent.train import train

    fill(small_fs, 1536 * 1024)  # 1.5 MiB free: room for checkpoints, not for logs
    out = small_fs / "run"
    res = train("small", "ddqn", 3, 0, out, num_envs=2, progress=False, log_episodes=True,
                checkpoint_every=1, options={"learning_starts": 8, "batch_size": 8},
                retention=EpisodeRetention.keep_all())
    assert len(res.metrics) == 3
    assert load_checkpoint(out / "checkpoint.pt")["agent"]["episodes_done"] == 3
    assert not list((out / "episodes").glob("*.mcap*")) if (out / "episodes").exists() \
        else True
    assert read_record(out).low_disk == [[0, 2]]
