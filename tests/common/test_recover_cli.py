"""``uavris recover RUN_DIR``: torn episode files become finished ones marked partial."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from uavris_common.episode_log import EpisodeWriter, is_partial, read_episode
from uavris_common.messages import State
from uavris_common.recover import main
from uavris_common.settings import episode_path, list_episodes, run_dir


def write_episode(data, run, index, steps, part=False):
    """``steps`` States of one env, finished, or left as the .part of a stopped run."""
    w = EpisodeWriter(episode_path(data, run, index), {"run_id": run}, flush_every=2)
    for k in range(steps + 1):
        w.write_state(State(run_id=run, episode=index, step=k,
                            observations=np.zeros((1, 3), np.float32), rewards=np.zeros(1),
                            terminated=np.zeros(1, bool), truncated=np.array([k == steps])),
                      k)
    if part:
        w.abort()
        return w.part
    return w.close()


def _torn(data, run, index, steps=5):
    part = write_episode(data, run, index, steps, part=True)
    part.write_bytes(part.read_bytes()[:-7])  # cut inside the footer, as a kill would
    old = time.time() - 3600
    os.utime(part, (old, old))  # abandoned an hour ago
    return part


def test_recover_a_run_folder(tmp_path, capsys):
    write_episode(tmp_path, "r1", 0, 5)
    part = _torn(tmp_path, "r1", 1)
    assert list_episodes(tmp_path, "r1") == [0]
    assert main([str(run_dir(tmp_path, "r1"))]) == 0
    out = capsys.readouterr().out
    assert "000001.mcap.part" in out and "partial" in out
    assert not part.exists() and list_episodes(tmp_path, "r1") == [0, 1]
    summary = read_episode(episode_path(tmp_path, "r1", 1))
    assert is_partial(summary.metadata) and summary.message_counts["/state"] >= 1
    assert not is_partial(read_episode(episode_path(tmp_path, "r1", 0)).metadata)
    assert main([str(run_dir(tmp_path, "r1"))]) == 0  # nothing left to do
    assert "nothing to recover" in capsys.readouterr().out


def test_a_part_being_written_is_left_unless_forced(tmp_path, capsys):
    part = write_episode(tmp_path, "r2", 0, 3, part=True)  # just written
    assert main([str(run_dir(tmp_path, "r2"))]) == 1
    assert "may still be writing" in capsys.readouterr().err and part.exists()
    assert main([str(part), "--force"]) == 0
    assert list_episodes(tmp_path, "r2") == [0]


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert main([str(tmp_path / "nope")]) == 2
    assert "no such" in capsys.readouterr().err


def test_the_command_is_on_the_uavris_cli(tmp_path):
    _torn(tmp_path, "r3", 0)
    proc = subprocess.run([sys.executable, "-m", "uavris_common.cli", "recover",
                           str(run_dir(tmp_path, "r3"))], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert list_episodes(tmp_path, "r3") == [0]
