"""Protocol-faithful stand-ins for the sim and agent nodes, on an InMemoryBus.

They are real ``uavris_common.control.RunNode`` subclasses (control queryable,
liveliness token, Status heartbeat), but their runs do no physics: each episode waits
for a permit from the test (``FakeNode.advance(n)``) or, with ``auto=True``, goes at
once, then reports ``episodes_done`` like the real nodes do.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from uavris_common.control import RunEnded, RunNode, RunRequest, RunWorker


class FakeWorker(RunWorker):
    def __init__(self, node: FakeNode, run_id, assignment_id, request: RunRequest, peer_id):
        super().__init__(node, run_id, assignment_id, request, peer_id)
        self.peer_kind = "agent" if node.kind == "sim" else "sim"
        self.watch_peer()

    def run(self) -> None:
        node: FakeNode = self.node  # type: ignore[assignment]
        self.state = "running"
        self.publish_status()
        for e in range(self.request.episodes):
            self.episode = e
            while not node.take_permit():
                self.next_item(0.01)  # raises RunEnded when stopped or the peer is lost
            if node.fail_at == e:
                raise RunEnded("failed", f"injected failure in episode {e}")
            done = e + 1
            if node.kind == "agent":
                self.metrics = {"episode": float(e), "reward": -1.0 * done,
                                "energy_j": 100.0 + done, "episodes_done": float(done)}
            else:
                self.metrics = {"episodes_done": float(done), "episode_reward": -0.5 * done,
                                "env_steps_per_s": 1000.0}
            self.publish_status()
        self.episode = self.request.episodes - 1


class FakeNode(RunNode):
    def __init__(self, kind: str, bus, node_id: str, data_dir: Any, *, auto: bool = False,
                 refuse: str | None = None, fail_at: int | None = None, **kw):
        self.kind = kind
        super().__init__(bus, node_id, data_dir, **kw)
        self.auto = auto
        self.refuse = refuse
        self.fail_at = fail_at
        self._permits = 0
        self._plock = threading.Lock()

    def create_worker(self, run_id, assignment_id, request, payload) -> FakeWorker:
        if self.refuse is not None:
            raise ValueError(self.refuse)
        return FakeWorker(self, run_id, assignment_id, request, payload["peer"])

    def take_permit(self) -> bool:
        if self.auto:
            return True
        with self._plock:
            if self._permits > 0:
                self._permits -= 1
                return True
            return False

    def advance(self, episodes: int = 1) -> None:
        with self._plock:
            self._permits += episodes


def wait_for(predicate, timeout: float = 10.0, what: str = "condition", every: float = 0.02):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = predicate()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last!r})")


def write_episode(data_dir, run_id: str, index: int, steps: int, *,
                  result: dict[str, str] | None = None, part: bool = False):
    """An episode file like the simulator's: reset + ``steps`` steps of one env (B=1, K=2).

    ``part=True`` leaves it unfinished (``.mcap.part``), as a running episode is.
    """
    import numpy as np
    from uavris_common.episode_log import EpisodeWriter
    from uavris_common.messages import Action, State, Telemetry
    from uavris_common.settings import episode_path

    w = EpisodeWriter(episode_path(data_dir, run_id, index), {"run_id": run_id,
                                                               "episode": str(index)})
    for k in range(steps + 1):
        t = k * 1_000_000_000
        if k:
            w.write_action(Action(run_id=run_id, episode=index, step=k - 1,
                                  actions=np.zeros((1, 3), np.int64)), t - 1_000_000_000)
        w.write_state(State(run_id=run_id, episode=index, step=k,
                            observations=np.zeros((1, 4), np.float32), rewards=np.zeros(1),
                            terminated=np.zeros(1, bool), truncated=np.array([k == steps])), t)
        w.write_telemetry(Telemetry(
            run_id=run_id, episode=index, step=k, uav_position_m=[[0.0, 0.0, 100.0]],
            user_positions_m=[[[1.0, 2.0], [3.0, 4.0]]], rates_bps=[[1e6, 2e6]],
            rate_min_bps=1e6, satisfied=[[True, True]], propulsion_power_w=[150.0],
            energy_j=[150.0], tx_power_w=[0.1], reward=[-1.0]), t)
    if result is not None:
        w.add_metadata("result", result)
    if part:
        w.abort()
        return w.part
    return w.close()
