"""MCAP episode logs: write/read back, atomic rename, recovery of torn files."""

import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from uavris_common.episode_log import (
    EpisodeLogError,
    EpisodeWriter,
    is_partial,
    iter_episode,
    part_path,
    read_episode,
    recover_part,
    recover_truncated,
    scene_update,
)
from uavris_common.messages import Action, State, Telemetry, decode_json, encode_json

META = {"scenario": "paper-fig3", "seed": "7", "algorithm": "ddqn"}


def state(step, b=3, d=4):
    rng = np.random.default_rng(step)
    return State(run_id="r1", episode=0, step=step, observations=rng.normal(size=(b, d)),
                 rewards=rng.normal(size=b), terminated=np.zeros(b, bool),
                 truncated=np.full(b, step == 9))


def action(step, b=3):
    return Action(run_id="r1", episode=0, step=step, actions=np.full((b, 2), step % 4))


def telemetry(step, b=3, k=2):
    return Telemetry(run_id="r1", episode=0, step=step, uav_position_m=np.full((b, 3), step),
                     user_positions_m=np.zeros((b, k, 2)), rates_bps=np.ones((b, k)),
                     rate_min_bps=0.5, satisfied=np.ones((b, k), bool),
                     propulsion_power_w=np.ones(b), energy_j=np.ones(b), tx_power_w=np.ones(b),
                     reward=np.zeros(b), los={"uav_user": np.ones((b, k), bool)})


def scene(step):
    return scene_update(buildings_lo_hi=[[[0, 0, 0], [10, 20, 30]]],
                        ris_corners_m=[[0, 0, 10], [1, 0, 10], [1, 0, 11], [0, 0, 11]],
                        uav_m=[5.0, 5.0, 100.0 + step], users_m=[[1, 2], [3, 4]],
                        links=[([5, 5, 100], [1, 2, 0], True), ([5, 5, 100], [3, 4, 0], False)],
                        timestamp_ns=step * 10**8, include_static=step == 0)


def write_episode(path, steps=10, flush_every=200):
    w = EpisodeWriter(path, META, flush_every=flush_every, flush_interval_s=None)
    for i in range(steps):
        t = 1_000 + i * 10**8
        w.write_state(state(i), t)
        w.write_action(action(i), t + 1)
        w.write_telemetry(telemetry(i), t + 2)
        w.write_scene(scene(i), t + 3)
    return w


def test_write_read_back(tmp_path):
    final = tmp_path / "runs" / "r1" / "episodes" / "000000.mcap"
    w = write_episode(final)
    assert part_path(final).exists() and not final.exists()  # rename only on close
    assert w.close() == final
    assert final.exists() and not part_path(final).exists()

    summary = read_episode(final)
    assert summary.message_counts == {"/state": 10, "/action": 10, "/telemetry": 10,
                                      "/scene": 10}
    assert summary.message_count == 40
    assert (summary.start_time_ns, summary.end_time_ns) == (1_000, 1_000 + 9 * 10**8 + 3)
    episode_meta = summary.metadata["episode"]
    assert {k: episode_meta[k] for k in META} == META
    assert "version.mcap" in episode_meta and "version.python" in episode_meta
    assert summary.schemas == {"/state": "uavris.State", "/action": "uavris.Action",
                               "/telemetry": "uavris.Telemetry",
                               "/scene": "foxglove.SceneUpdate"}

    states = list(iter_episode(final, topics="/state"))
    assert [m.data["step"] for m in states] == list(range(10))
    assert [m.sequence for m in states] == list(range(10))
    assert decode_json(json.dumps(states[4].data).encode(), State) == state(4)
    acts = list(iter_episode(final, topics=["/action"]))
    assert decode_json(json.dumps(acts[3].data).encode(), Action) == action(3)
    everything = list(iter_episode(final))
    assert len(everything) == 40
    assert [m.log_time_ns for m in everything] == sorted(m.log_time_ns for m in everything)


def test_schemas_and_encodings_in_file(tmp_path):
    final = tmp_path / "e.mcap"
    write_episode(final, steps=1).close()
    with open(final, "rb") as f:
        summary = make_reader(f).get_summary()
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
        json.loads(schema.data)


def test_scene_update_structure():
    s = scene(0)
    by_id = {e["id"]: e for e in s["entities"]}
    assert set(by_id) == {"buildings", "ris", "uav", "users", "links"}
    cube = by_id["buildings"]["cubes"][0]
    assert cube["pose"]["position"] == {"x": 5.0, "y": 10.0, "z": 15.0}  # centre of lo/hi
    assert cube["size"] == {"x": 10.0, "y": 20.0, "z": 30.0}
    assert by_id["ris"]["triangles"][0]["indices"] == [0, 1, 2, 0, 2, 3]
    assert by_id["uav"]["spheres"][0]["pose"]["position"]["z"] == 100.0
    assert [p["pose"]["position"]["z"] for p in by_id["users"]["spheres"]] == [0.0, 0.0]
    lines = by_id["links"]["lines"]
    assert [ln["type"] for ln in lines] == [2, 2]  # LINE_LIST
    assert lines[0]["color"]["g"] > lines[0]["color"]["r"]  # LoS green
    assert lines[1]["color"]["r"] > lines[1]["color"]["g"]  # NLoS red
    assert len(lines[0]["points"]) == len(lines[1]["points"]) == 2
    assert by_id["uav"]["lifetime"] == {"sec": 0, "nsec": 0}
    assert {e["id"] for e in scene(3)["entities"]} == {"uav", "users", "links"}
    assert scene(15)["entities"][0]["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    with pytest.raises(ValueError, match="buildings_lo_hi"):
        scene_update([[0, 0, 0]], [[0, 0, 0]] * 4, [0, 0, 0], [], [])
    with pytest.raises(ValueError, match="ris_corners_m"):
        scene_update([], [[0, 0, 0]] * 3, [0, 0, 0], [], [])


def test_exception_in_context_leaves_part(tmp_path):
    final = tmp_path / "e.mcap"
    with pytest.raises(RuntimeError):
        with EpisodeWriter(final, META) as w:
            w.write_state(state(0), 1)
            raise RuntimeError("sim crashed")
    assert not final.exists() and part_path(final).exists()
    rec = recover_truncated(part_path(final))
    assert rec.complete and [m.topic for m in rec.messages] == ["/state"]


def test_context_manager_success_renames(tmp_path):
    final = tmp_path / "e.mcap"
    with EpisodeWriter(final, META) as w:
        w.write_action(action(0), 5)
    assert final.exists() and not part_path(final).exists()
    with pytest.raises(FileExistsError):
        EpisodeWriter(final, META)
    with pytest.raises(RuntimeError):
        w.write_action(action(1), 6)


def test_writer_input_validation(tmp_path):
    with pytest.raises(ValueError, match="metadata"):
        EpisodeWriter(tmp_path / "a.mcap", {"seed": 7})
    with pytest.raises(ValueError, match="flush_every"):
        EpisodeWriter(tmp_path / "b.mcap", META, flush_every=0)
    w = EpisodeWriter(tmp_path / "c.mcap", META)
    with pytest.raises(ValueError, match="log_time_ns"):
        w.write_state(state(0), -1)
    with pytest.raises(TypeError):
        w.write_state(action(0), 1)
    w.close()


def test_read_episode_refuses_unfinished_or_garbage(tmp_path):
    final = tmp_path / "e.mcap"
    write_episode(final, steps=2).flush()
    with pytest.raises(EpisodeLogError):
        read_episode(part_path(final))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(500))
    with pytest.raises(EpisodeLogError):
        read_episode(junk)


def test_recover_after_sigkill_at_random_offsets(tmp_path):
    # Simulated SIGKILL: write with frequent flushes, never finish, and recover copies of
    # the .part cut at random offsets. Everything flushed before the cut must come back,
    # in order, and nothing invented.
    final = tmp_path / "e.mcap"
    flush_every = 8
    # By count only: a flush by time would move the offsets this test checks.
    w = EpisodeWriter(final, META, flush_every=flush_every, flush_interval_s=None)
    written, flushed_at = [], [(os.path.getsize(w.part), 0)]  # (file size, messages) per flush
    for i in range(60):
        w.write_state(state(i), 10 + i)
        written.append(("/state", i))
        w.write_telemetry(telemetry(i), 10 + i)
        written.append(("/telemetry", i))
        if w.message_count % flush_every == 0:
            flushed_at.append((os.path.getsize(w.part), w.message_count))
    w.write_state(state(99), 1000)  # unflushed tail: lost by the kill
    size = os.path.getsize(w.part)
    assert size == flushed_at[-1][0]
    raw = w.part.read_bytes()

    rng = np.random.default_rng(0)
    offsets = sorted({*rng.integers(0, size + 1, 40).tolist(), 0, 7, 8, size,
                      *[s for s, _ in flushed_at]})
    for cut in offsets:
        torn = tmp_path / f"torn_{cut}.mcap.part"
        torn.write_bytes(raw[:cut])
        rec = recover_truncated(torn)
        got = [(m.topic, m.data["step"]) for m in rec.messages]
        assert got == written[:len(got)], cut
        guaranteed = max((n for s, n in flushed_at if s <= cut), default=0)
        assert len(got) >= guaranteed, (cut, len(got), guaranteed)
        assert rec.truncated and not rec.complete and rec.error
        if cut >= flushed_at[0][0]:
            assert {k: rec.metadata["episode"][k] for k in META} == META
    decoded = decode_json(json.dumps(rec.messages[-1].data).encode(), Telemetry)
    assert decoded == telemetry(59)
    assert rec.message_counts == {"/state": 60, "/telemetry": 60}

    # A finished file is recovered completely and flagged complete.
    w.close()
    rec = recover_truncated(final)
    assert rec.complete and not rec.truncated and len(rec.messages) == 121


def test_recover_copy_of_live_part_while_writer_open(tmp_path):
    final = tmp_path / "e.mcap"
    w = write_episode(final, steps=5, flush_every=4)  # 20 messages, flushed at 4, 8, ... 20
    snapshot = tmp_path / "copy.mcap.part"
    shutil.copyfile(w.part, snapshot)
    rec = recover_truncated(snapshot)
    assert len(rec.messages) == 20 and rec.truncated
    assert [m.topic for m in rec.messages[:4]] == ["/state", "/action", "/telemetry", "/scene"]
    assert encode_json(decode_json(json.dumps(rec.messages[0].data).encode(), State)) == \
        encode_json(state(0))
    w.close()


@pytest.mark.timeout(30)
def test_real_sigkill_loses_at_most_flush_every(tmp_path):
    # A writer process is SIGKILLed after 95 messages with flush_every=10.
    final = tmp_path / "killed.mcap"
    code = (
        "import sys, time, numpy as np\n"
        "from uavris_common.episode_log import EpisodeWriter\n"
        "from uavris_common.messages import Action\n"
        f"w = EpisodeWriter({str(final)!r}, {{'seed': '1'}}, flush_every=10,"
        " flush_interval_s=None)\n"
        "for i in range(95):\n"
        "    w.write_action(Action(run_id='r', episode=0, step=i,"
        " actions=np.zeros((2, 2), np.int64)), i)\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert not final.exists()
    rec = recover_truncated(part_path(final))
    assert [m.data["step"] for m in rec.messages] == list(range(90))
    assert rec.metadata["episode"]["seed"] == "1"


def test_a_quiet_writer_flushes_by_time(tmp_path):
    """Messages older than flush_interval_s are on disk at the next write, however few."""
    now = [0.0]
    w = EpisodeWriter(tmp_path / "t.mcap", META, flush_every=1000, flush_interval_s=1.0,
                      clock=lambda: now[0])
    snap = tmp_path / "snap.mcap.part"
    for i in range(3):
        w.write_state(state(i), i)
    shutil.copyfile(w.part, snap)
    assert recover_truncated(snap).messages == []  # under a second: not flushed yet
    now[0] = 1.5
    w.write_state(state(3), 3)
    shutil.copyfile(w.part, snap)
    assert [m.data["step"] for m in recover_truncated(snap).messages] == [0, 1, 2, 3]
    w.close()


def test_recover_part_writes_a_finished_file_marked_partial(tmp_path):
    final = tmp_path / "000003.mcap"
    w = write_episode(final, steps=6, flush_every=4)  # 28 messages, 28 flushed
    w.write_state(state(99), 10**9)  # unflushed: lost
    raw = w.part.read_bytes()
    w.abort()
    part = part_path(final)
    part.write_bytes(raw[:-5])  # and a torn last chunk, as a SIGKILL mid-write leaves
    r = recover_part(part)
    assert r.final == final and not part.exists() and r.error
    summary = read_episode(final)  # a finished, indexed file now
    assert 24 <= summary.message_count <= 28 and summary.message_count == r.messages
    assert summary.metadata["episode"] == {**META, **summary.metadata["episode"]}
    assert is_partial(summary.metadata)
    assert summary.metadata["recovered"]["source"] == "000003.mcap.part"
    steps = [m.data["step"] for m in iter_episode(final, "/state")]
    assert steps == list(range(len(steps)))
    # never over a finished episode
    again = part_path(final)
    again.write_bytes(raw)
    with pytest.raises(FileExistsError):
        recover_part(again)
    assert again.exists()
    # a .part without any message is an error, and is left alone
    empty = tmp_path / "000004.mcap.part"
    empty.write_bytes(raw[:40])
    with pytest.raises(EpisodeLogError):
        recover_part(empty)
    assert empty.exists() and not (tmp_path / "000004.mcap").exists()
