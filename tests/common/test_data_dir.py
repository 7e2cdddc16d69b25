"""A data dir that cannot be written is one line naming it and UAVRIS_DATA_DIR, from
every entry point, not a traceback at the first write (issue #29)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from uavris_common.settings import DataDirError, Settings, writable_data_dir

pytestmark = pytest.mark.timeout(120)


def test_writable_data_dir_creates_and_checks(tmp_path):
    d = tmp_path / "a" / "b"
    assert writable_data_dir(Settings(data_dir=d)) == d and d.is_dir()
    assert list(d.iterdir()) == []  # the probe file is gone


def test_a_folder_that_refuses_writes_is_named(tmp_path, monkeypatch):
    import tempfile

    def refuse(*_a, **_k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", refuse)
    with pytest.raises(DataDirError) as info:
        writable_data_dir(Settings(data_dir=tmp_path))
    msg = str(info.value)
    assert str(tmp_path) in msg and "Permission denied" in msg and "UAVRIS_DATA_DIR" in msg
    assert "\n" not in msg


@pytest.mark.parametrize("command", [["api"], ["sim"], ["agent"], ["worker"], ["up"]])
def test_every_entry_point_says_it_in_one_line(tmp_path, command):
    # as root every folder is writable: a data dir under a regular file cannot be made
    blocker = tmp_path / "file"
    blocker.write_text("")
    bad = blocker / "data"
    env = {**os.environ, "UAVRIS_DATA_DIR": str(bad), "UAVRIS_ZENOH_CONNECT": "tcp/127.0.0.1:9",
           "UAVRIS_API_PORT": "1"}
    proc = subprocess.run([sys.executable, "-m", "uavris_common.cli", *command], env=env,
                          capture_output=True, text=True, timeout=90, cwd=tmp_path)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if "UAVRIS_DATA_DIR" in ln]
    assert len(lines) == 1 and str(bad) in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not Path(bad).exists()
