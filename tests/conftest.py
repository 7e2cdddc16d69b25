"""Fixtures shared by the unit tests of the run-control protocol and the two nodes; the
compiled kernels warmed once per session."""

from __future__ import annotations

import pytest
from uavris_common.bus import InMemoryBus, InMemoryNetwork
from uavris_common.control import RunController


@pytest.fixture
def net():
    """An in-memory network that delivers on its own thread, like Zenoh."""
    return InMemoryNetwork(threaded=True)


@pytest.fixture
def ctl(net):
    """A run controller on ``net`` (tests/common/test_control.py uses shorter timeouts)."""
    c = RunController(InMemoryBus(net), control_timeout_s=5)
    yield c
    c.close()


def pytest_sessionstart(session):
    """Compile (a fresh clone) or load the numba kernels once, before any test: then no
    test's time limit, and no node process that a test starts (with its own handshake
    timeouts), pays the first compile (~1-2 min here)."""
    from uavris_sim import kernels

    if kernels.active() == "numba":
        kernels.warm()
