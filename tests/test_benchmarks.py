"""The benchmark scripts stay runnable: each parses its arguments and imports what it
needs (the timed runs themselves are not part of the suite: tests never time things)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).resolve().parents[1] / "benchmarks").glob("bench_*.py"))


def test_there_are_benchmarks():
    assert {p.stem for p in BENCHMARKS} >= {"bench_env", "bench_train", "bench_transport",
                                            "bench_api"}


@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.stem)
def test_help(script):
    out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "usage" in out.stdout.lower()
