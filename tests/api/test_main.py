"""``uavris api`` entry point: bad settings are a usage error, not a traceback."""

from __future__ import annotations

import os

import pytest

from uavris_api.__main__ import exposure, is_loopback, main
from uavris_common.settings import Settings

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


@pytest.mark.parametrize("host, loopback", [
    ("127.0.0.1", True), ("127.1.2.3", True), ("::1", True), ("[::1]", True),
    ("localhost", True), ("0.0.0.0", False), ("::", False), ("192.168.1.5", False),
    ("gateway.example", False),
])
def test_loopback_addresses(host, loopback):
    assert is_loopback(host) is loopback


def test_no_token_warns_on_loopback_and_refuses_other_addresses_unless_insecure():
    loop = Settings(api_host="127.0.0.1")
    ok, msg = exposure(loop, insecure=False)
    assert ok and "WARNING" in msg and "UAVRIS_API_TOKEN" in msg
    wide = Settings(api_host="0.0.0.0")
    ok, msg = exposure(wide, insecure=False)
    assert not ok and "--insecure" in msg and "0.0.0.0:8000" in msg
    ok, msg = exposure(wide, insecure=True)
    assert ok and "WARNING" in msg and "the network" in msg
    assert exposure(Settings(api_host="0.0.0.0", api_token="t0k"), insecure=False) == (True, None)


def test_a_non_loopback_bind_without_token_exits_2_before_serving(capsys, monkeypatch):
    monkeypatch.delenv("UAVRIS_API_TOKEN", raising=False)
    monkeypatch.delenv("UAVRIS_API_INSECURE", raising=False)
    assert main(["--host", "0.0.0.0", "--no-zenoh"]) == 2
    err = capsys.readouterr().err
    assert "UAVRIS_API_TOKEN" in err and "--insecure" in err


def test_the_server_prints_the_warning_at_start(tmp_path):
    """A real ``uavris api`` on a free loopback port: the warning is on stderr."""
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k not in ("UAVRIS_API_TOKEN",)}
    env["UAVRIS_DATA_DIR"] = str(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "uavris_api", "--no-zenoh", "--port",
                             str(port), "--niceness", "0"], env=env, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)
    try:
        line = proc.stderr.readline()  # the first thing the server says
    finally:
        proc.terminate()
        proc.communicate(timeout=20)
    assert "WARNING: UAVRIS_API_TOKEN is not set" in line and f"127.0.0.1:{port}" in line


def test_algorithm_names_are_the_shared_list():
    """The gateway reads the names from the agent's registry (validation and the OpenAPI
    enum); they must be the shared list, so a new controller cannot be runnable on one
    side only."""
    from uavris_agent.algorithms import ALGORITHMS as REGISTRY
    from uavris_api.main import create_app
    from uavris_common.algorithms import ALGORITHMS

    assert tuple(REGISTRY) == ALGORITHMS
    schema = create_app(Settings(), zenoh=False).openapi()
    enum = schema["components"]["schemas"]["RunCreate"]["properties"]["algorithm"]["enum"]
    assert tuple(enum) == ALGORITHMS
