"""Episode listing, MCAP download (Range), summaries, and crafted ids / indices."""

from __future__ import annotations

import io

import pytest
from mcap.reader import make_reader

from .fakes import write_episode

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def run_id(client, settings):
    rid = client.post("/runs", json={"scenario": "small", "episodes": 3}).json()["id"]
    write_episode(settings.data_dir, rid, 0, 5, result={"reward_mean": "-2.5",
                                                        "energy_j_mean": "750.0"})
    write_episode(settings.data_dir, rid, 1, 7)
    write_episode(settings.data_dir, rid, 2, 3, part=True)  # still being written
    return rid


def test_list_only_finished_files(client, run_id, settings):
    eps = client.get(f"/runs/{run_id}/episodes").json()["episodes"]
    assert [e["index"] for e in eps] == [0, 1]
    assert [e["steps"] for e in eps] == [5, 7]
    assert eps[0]["reward"] == -2.5 and eps[0]["energy_j"] == 750.0
    assert eps[1]["reward"] is None  # no result record, no metrics row
    folder = settings.data_dir / "runs" / run_id / "episodes"
    assert eps[1]["bytes"] == (folder / "000001.mcap").stat().st_size


def test_download_is_the_file_with_range_support(client, run_id, settings):
    path = settings.data_dir / "runs" / run_id / "episodes" / "000000.mcap"
    r = client.get(f"/runs/{run_id}/episodes/0")
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/vnd.mcap"
    assert int(r.headers["content-length"]) == path.stat().st_size
    assert r.content == path.read_bytes()
    reader = make_reader(io.BytesIO(r.content))
    counts = reader.get_summary().statistics.channel_message_counts
    assert sorted(counts.values()) == [5, 6, 6]  # actions; states and telemetry incl. reset
    part = client.get(f"/runs/{run_id}/episodes/0", headers={"Range": "bytes=0-7"})
    assert part.status_code == 206 and part.content == path.read_bytes()[:8]
    assert client.get(f"/runs/{run_id}/episodes/2").status_code == 404  # .part never served
    assert client.get(f"/runs/{run_id}/episodes/9").status_code == 404


def test_summary(client, run_id):
    s = client.get(f"/runs/{run_id}/episodes/0/summary").json()
    assert s["message_counts"] == {"/state": 6, "/action": 5, "/telemetry": 6, "/scene": 0}
    assert s["steps"] == 5 and s["message_count"] == 17
    assert s["schemas"]["/telemetry"] == "uavris.Telemetry"
    assert s["metadata"]["episode"]["run_id"] == run_id
    assert s["metadata"]["result"]["reward_mean"] == "-2.5"
    assert (s["reward"], s["energy_j"]) == (-2.5, 750.0)
    assert s["end_time_ns"] - s["start_time_ns"] == 5_000_000_000
    assert client.get(f"/runs/{run_id}/episodes/2/summary").status_code == 404


def test_unreadable_file_is_reported_not_a_500(client, run_id, settings):
    path = settings.data_dir / "runs" / run_id / "episodes" / "000003.mcap"
    path.write_bytes(b"not an mcap file")
    assert client.get(f"/runs/{run_id}/episodes/3/summary").status_code == 409
    eps = {e["index"]: e for e in client.get(f"/runs/{run_id}/episodes").json()["episodes"]}
    assert eps[3]["steps"] == 0


@pytest.mark.parametrize("path", [
    "/runs/..%2F..%2Fetc/episodes",
    "/runs/%2e%2e/episodes/0",
    "/runs/../../etc/passwd",
    "/runs/.hidden/episodes",
    "/runs/a%00b/episodes",
    "/runs/a%0A/episodes",
    "/runs/run%2F..%2F..%2Fgateway.sqlite3/episodes/0",
    "/runs/_x/episodes/0",
])
def test_crafted_run_ids_never_reach_the_filesystem(client, run_id, path):
    r = client.get(path)
    assert r.status_code in (404, 422), (path, r.status_code)
    assert r.headers["content-type"].startswith("application/json")


@pytest.mark.parametrize("index", ["-1", "1.0", "0x1", "1e3", "true", "%2e%2e", "1000000",
                                   "00000a"])
def test_crafted_indices(client, run_id, index):
    r = client.get(f"/runs/{run_id}/episodes/{index}")
    assert r.status_code in (404, 422), (index, r.status_code)
    assert r.headers["content-type"].startswith("application/json")


def test_unknown_run(client):
    assert client.get("/runs/does-not-exist/episodes").status_code == 404
    assert client.get("/runs/does-not-exist/episodes/0").status_code == 404


def test_listing_follows_new_files_and_metric_rows(client, run_id, settings):
    """The body cache never serves a stale listing: a finished file, a metrics row of
    an episode without a result record, or another page are new keys."""
    from uavris_api.store import Store

    first = client.get(f"/runs/{run_id}/episodes").json()
    assert first == client.get(f"/runs/{run_id}/episodes").json()  # from the cache
    assert first["total"] == 2 and first["episodes"][1]["reward"] is None
    store = Store.in_data_dir(settings.data_dir)
    try:
        store.record_episode(run_id, 1, {"reward": -4.0, "energy_j": 900.0})
    finally:
        store.close()
    second = client.get(f"/runs/{run_id}/episodes").json()["episodes"]
    assert (second[1]["reward"], second[1]["energy_j"]) == (-4.0, 900.0)
    # The simulator renames the .part file when the episode ends.
    folder = settings.data_dir / "runs" / run_id / "episodes"
    (folder / "000002.mcap.part").rename(folder / "000002.mcap")
    third = client.get(f"/runs/{run_id}/episodes").json()
    assert third["total"] == 3 and [e["index"] for e in third["episodes"]] == [0, 1, 2]
    assert third["episodes"][2]["steps"] == 3
    page = client.get(f"/runs/{run_id}/episodes", params={"offset": 1, "limit": 1}).json()
    assert [e["index"] for e in page["episodes"]] == [1] and page["total"] == 3
    empty = client.get(f"/runs/{run_id}/episodes", params={"offset": 5}).json()
    assert empty["episodes"] == [] and empty["total"] == 3


def test_a_recovered_episode_is_listed_and_summarised_as_partial(client, run_id, settings):
    from uavris_common.episode_log import recover_part

    part = settings.data_dir / "runs" / run_id / "episodes" / "000002.mcap.part"
    recover_part(part)  # what `uavris recover` does with the torn episode
    eps = client.get(f"/runs/{run_id}/episodes").json()["episodes"]
    assert [(e["index"], e["partial"]) for e in eps] == [(0, False), (1, False), (2, True)]
    assert eps[2]["steps"] == 3
    summary = client.get(f"/runs/{run_id}/episodes/2/summary").json()
    assert summary["partial"] is True and summary["metadata"]["recovered"]["partial"] == "true"
    assert client.get(f"/runs/{run_id}/episodes/0/summary").json()["partial"] is False
    assert client.get(f"/runs/{run_id}/episodes/2").status_code == 200


def test_the_listing_says_which_episodes_exist_and_why_others_do_not(client, settings):
    """A run of 30 episodes with log_every=2, keep_last=3, keep_every=10, whose disk
    guard skipped 14-16: its files are 0, 10, 20, 24, 26, 28 (the newest three and every
    10th); the listing counts the rest by reason, and a missing one's 404 names it."""
    from uavris_api.store import RunUpdate, Store
    from uavris_common.retention import EpisodeRetention, RetentionRecord, write_record
    from uavris_common.settings import run_dir

    body = {"scenario": "small", "episodes": 30, "log_every": 2, "keep_last": 3,
            "keep_every": 10}
    created = client.post("/runs", json=body).json()
    rid = created["id"]
    assert {k: created["knobs"][k] for k in ("log_every", "keep_last", "keep_every")} == \
        {"log_every": 2, "keep_last": 3, "keep_every": 10}
    rec = RetentionRecord(EpisodeRetention(2, 3, 10), episodes_total=30, min_free_mb=300)
    for e in (14, 15, 16):
        rec.add_low_disk(e)
    write_record(run_dir(settings.data_dir, rid), rec)
    for e in (0, 10, 20, 24, 26, 28):
        write_episode(settings.data_dir, rid, e, 2)
    store = Store.in_data_dir(settings.data_dir)
    try:
        store.update_run(rid, RunUpdate(episode=29))
    finally:
        store.close()
    listing = client.get(f"/runs/{rid}/episodes").json()
    assert [e["index"] for e in listing["episodes"]] == [0, 10, 20, 24, 26, 28]
    assert listing["episodes_done"] == 29
    assert listing["retention"] == {"log_every": 2, "keep_last": 3, "keep_every": 10,
                                    "min_free_mb": 300.0, "low_disk": [[14, 16]]}
    # 0..28: 14 odd ones not logged; 14 and 16 skipped by the guard; of the other 13
    # even ones, 0/10/20/24/26/28 are files and 2, 4, 6, 8, 12, 18, 22 were pruned
    assert listing["absent"] == {"not_logged": 14, "low_disk": 2, "pruned": 7}
    for index, words in [(3, "log_every=2"), (14, "disk guard"), (12, "pruned: keep_last=3"),
                         (29, "not finished yet")]:
        r = client.get(f"/runs/{rid}/episodes/{index}")
        assert r.status_code == 404 and words in r.json()["detail"], (index, r.json())


@pytest.mark.parametrize("field,value", [("log_every", 0), ("keep_last", -1),
                                         ("keep_every", "x")])
def test_bad_retention_is_a_422_naming_the_field(client, field, value):
    r = client.post("/runs", json={"scenario": "small", "episodes": 3, field: value})
    assert r.status_code == 422
    assert any(d["loc"][-1] == field for d in r.json()["detail"]), r.json()
