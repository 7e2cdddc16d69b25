"""``uavris api`` entry point: bad settings are a usage error, not a traceback."""

from __future__ import annotations

import os

import pytest

from uavris_api.__main__ import main

pytestmark = pytest.mark.timeout(30)


def test_bad_port_is_a_usage_error(capsys):
    assert main(["--port", "70000"]) == 2
    assert "api_port" in capsys.readouterr().err


def test_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "--no-zenoh" in capsys.readouterr().out


def test_bad_niceness_is_a_usage_error(capsys):
    assert main(["--niceness", "25"]) == 2
    assert "api_niceness" in capsys.readouterr().err


def test_lower_priority_only_ever_lowers():
    """Run in a child so the test process keeps its priority."""
    import subprocess
    import sys

    code = ("import os; from uavris_api.__main__ import lower_priority as f; "
            "a = f(7); b = f(3); c = f(0); print(a, b, c, os.getpriority(os.PRIO_PROCESS, 0))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=20).stdout.split()
    start = os.getpriority(os.PRIO_PROCESS, 0)
    expect = max(start, 7)
    assert out == [str(expect)] * 4


def test_algorithm_names_are_the_shared_list():
    """The gateway's Literal spells the names for the OpenAPI schema; it must be the
    shared list, so a new controller cannot be runnable on one side only."""
    import typing

    from uavris_api.schemas import Algorithm
    from uavris_common.algorithms import ALGORITHMS

    assert typing.get_args(Algorithm) == ALGORITHMS
