"""Fixtures of the gateway tests: an app on a temporary data dir, with or without nodes."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

with warnings.catch_warnings():
    # Starlette 1.10 suggests httpx2 for TestClient; httpx still works.
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from uavris_api.gateway import ApiOptions
from uavris_api.main import create_app
from uavris_common.bus import InMemoryBus, InMemoryNetwork
from uavris_common.settings import Settings

from .fakes import FakeNode

FAST = ApiOptions(dispatch_interval_s=0.05, reconcile_every_s=0.1, startup_grace_s=0.2,
                  sse_poll_s=0.05, submit_wait_s=2.0)


@contextmanager
def client_for(settings: Settings, *, bus=None, zenoh: bool = False,
               options: ApiOptions = FAST) -> Iterator[TestClient]:
    app = create_app(settings, options=options, bus=bus, zenoh=zenoh)
    with TestClient(app) as client:
        yield client


@pytest.fixture
def settings(tmp_path) -> Settings:
    return Settings(data_dir=tmp_path / "data")


@pytest.fixture
def client(settings) -> Iterator[TestClient]:
    """No bus: scenarios, stored runs, episodes, metrics."""
    with client_for(settings) as c:
        yield c


class Twin:
    """An InMemoryNetwork with a fake sim and agent node; the gateway gets its own bus."""

    def __init__(self, data_dir, **node_kw):
        self.network = InMemoryNetwork()
        self.buses: list[InMemoryBus] = []
        self.sim = self.add_node("sim", "sim-1", data_dir, **node_kw.get("sim", {}))
        self.agent = self.add_node("agent", "agent-1", data_dir, **node_kw.get("agent", {}))
        self.gateway_bus = InMemoryBus(self.network)

    def add_node(self, kind: str, node_id: str, data_dir, **kw) -> FakeNode:
        bus = InMemoryBus(self.network)
        self.buses.append(bus)
        node = FakeNode(kind, bus, node_id, data_dir, status_period_s=0.1, **kw)
        node.start()
        node.bus_ref = bus
        return node

    def kill(self, node: FakeNode) -> None:
        """The node's process dies: its session (and liveliness token) goes away."""
        node._stopped.set()
        node.bus_ref.close()

    def close(self) -> None:
        for bus in self.buses:
            bus.close()
        self.gateway_bus.close()


@pytest.fixture
def twin(settings) -> Iterator[Twin]:
    t = Twin(settings.data_dir)
    yield t
    t.close()


@pytest.fixture
def twin_client(settings, twin) -> Iterator[TestClient]:
    with client_for(settings, bus=twin.gateway_bus) as c:
        yield c
