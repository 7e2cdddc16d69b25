"""``uavris api`` entry point: bad settings are a usage error, not a traceback."""

from __future__ import annotations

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
