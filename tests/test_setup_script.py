"""`make test` sets up the browser and compose tests itself (scripts/test_setup.sh, the
same script .ci/run runs strictly) and otherwise says, before the tests run, what will
be skipped and the one command that enables it (issue #29)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "test_setup.sh"


def _run(*args, **env):
    return subprocess.run([str(SCRIPT), *args], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "UAVRIS_TEST_SETUP_DRY": "1", **env})


def test_what_cannot_be_set_up_is_listed_with_the_command_that_enables_it(tmp_path):
    proc = _run(CHROMIUM=str(tmp_path / "no-chromium"), PODMAN_SETUP="/bin/false")
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "will skip" in ln]
    assert len(lines) == 2, proc.stderr
    assert "test_dashboard_e2e.py" in lines[0] and "apt-get install chromium" in lines[0]
    assert "test_compose_stack.py" in lines[1] and "scripts/podman_setup.sh" in lines[1]
    strict = _run("--strict", CHROMIUM=str(tmp_path / "no-chromium"), PODMAN_SETUP="/bin/false")
    assert strict.returncode == 1


def test_nothing_is_listed_when_both_are_ready(tmp_path):
    chromium = tmp_path / "chromium"
    chromium.write_text("#!/bin/sh\n")
    chromium.chmod(0o755)
    proc = _run("--strict", CHROMIUM=str(chromium), PODMAN_SETUP="/bin/true")
    assert proc.returncode == 0 and "will skip" not in proc.stderr
    assert "nothing will be skipped" in proc.stderr


def test_make_test_and_ci_run_it_before_the_tests():
    make = (ROOT / "Makefile").read_text()
    target = re.search(r"^test: .*\n((?:\t.*\n)+)", make, re.M).group(1).splitlines()
    assert target[0].strip() == "scripts/test_setup.sh"
    assert "pytest" in target[1]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "scripts/test_setup.sh --strict" in ci
    assert ci.index("scripts/test_setup.sh --strict") < re.search(r"^make test", ci, re.M).start()
