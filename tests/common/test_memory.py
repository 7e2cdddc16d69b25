"""uavris_common.memory: glibc's malloc thresholds for the node processes."""

import ctypes
import platform

import pytest
from uavris_common import memory


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_glibc_takes_the_thresholds():
    assert memory.keep_freed_memory() is True


def test_without_mallopt_it_does_nothing(monkeypatch):
    def no_libc(*_args, **_kwargs):
        raise OSError("no C library here")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    assert memory.keep_freed_memory() is False


def test_nodes_set_it_before_opening_the_bus(monkeypatch):
    # serve_node must call it before the zenoh session starts its threads
    import signal

    # patched where serve_node reads them (the package only re-exports them)
    from uavris_common.control import process

    monkeypatch.setattr(signal, "signal", lambda *_: None)  # keep pytest's handlers
    calls = []
    monkeypatch.setattr(process, "keep_freed_memory", lambda: calls.append("memory"))

    def fake_bus(_settings):
        calls.append("bus")
        raise RuntimeError("stop here")

    monkeypatch.setattr(process, "open_bus", fake_bus)

    class Node:
        kind = "sim"

    with pytest.raises(RuntimeError, match="stop here"):
        process.serve_node(Node, ["--node-id", "n1"])
    assert calls == ["memory", "bus"]
