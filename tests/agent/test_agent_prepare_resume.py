"""A resumed run whose files came from the gateway's store: the agent keeps its
checkpoint only when the simulator's checkpoint of the same episode came too and it
leaves episodes to run."""

from __future__ import annotations

import shutil

from uavris_common.bus import InMemoryBus, InMemoryNetwork
from uavris_common.config import load_scenario
from uavris_common.control import RunRequest
from uavris_common.settings import CHECKPOINT_FILE, run_dir, sim_checkpoint_file

from uavris_agent.node import AgentNode
from uavris_agent.train import train


def test_unpaired_checkpoint_is_set_aside_and_a_paired_one_kept(tmp_path):
    train("small", "random", episodes=2, seed=0, num_envs=2, out_dir=tmp_path / "t",
          progress=False, checkpoint_every=2)
    data = tmp_path / "data"
    folder = run_dir(data, "r1")
    folder.mkdir(parents=True)
    shutil.copy(tmp_path / "t" / CHECKPOINT_FILE, folder / CHECKPOINT_FILE)
    bus = InMemoryBus(InMemoryNetwork())

    def request(run_id="r1", episodes=4):
        return RunRequest(run_id=run_id, scenario=load_scenario("small").model_dump(
            mode="json"), algorithm="random", episodes=episodes, resume=True)
    try:
        node = AgentNode(bus, "a1", data)
        node.prepare_resume(request())  # no sim/000002.npz: the run must start over
        assert not (folder / CHECKPOINT_FILE).exists()
        assert (folder / f"{CHECKPOINT_FILE}.unpaired").is_file()
        shutil.copy(tmp_path / "t" / CHECKPOINT_FILE, folder / CHECKPOINT_FILE)
        sim_checkpoint_file(folder, 2).parent.mkdir()
        sim_checkpoint_file(folder, 2).write_bytes(b"x")
        node.prepare_resume(request())
        assert (folder / CHECKPOINT_FILE).is_file()
        # a checkpoint of the whole run (2 of 2 episodes): nothing to resume, start over
        node.prepare_resume(request(episodes=2))
        assert not (folder / CHECKPOINT_FILE).exists()
        node.prepare_resume(request("no-such-run"))  # nothing to do
    finally:
        bus.close()
