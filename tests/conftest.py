"""Fixtures shared by the unit tests of the run-control protocol and the two nodes."""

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
