"""EpisodeRetention: which episodes are written and kept, and why one is absent.

Closed-form cases worked by hand, and brute-force counts over the rule as the module
docstring states it (write e when e % k == 0, the first and the last; keep the newest N
files and every e % M == 0)."""

import json

import pytest

from uavris_common.retention import (
    EpisodeRetention,
    RetentionRecord,
    absence_reason,
    finished_episode_files,
    prune,
    read_record,
    write_record,
)


def brute_logged(e, total, k):
    return e % k == 0 or e == 0 or e == total - 1


def test_logged_every_kth_plus_first_and_last():
    p = EpisodeRetention(log_every=4, keep_last=0, keep_every=0)
    assert [e for e in range(10) if p.logged(e, 10)] == [0, 4, 8, 9]
    assert [e for e in range(9) if p.logged(e, 9)] == [0, 4, 8]
    assert [e for e in range(3) if EpisodeRetention(log_every=7).logged(e, 3)] == [0, 2]


def test_kept_newest_and_thinned():
    p = EpisodeRetention(log_every=1, keep_last=3, keep_every=5)
    assert p.kept(range(12)) == {0, 5, 9, 10, 11}
    assert EpisodeRetention(keep_last=0).kept([3, 1, 2]) == {1, 2, 3}
    assert EpisodeRetention(keep_last=2, keep_every=0).kept(range(5)) == {0, 3, 4}


@pytest.mark.parametrize("k,n,m,episodes", [(1, 1000, 100, 50_000), (10, 100, 50, 5_000),
                                            (3, 7, 4, 101), (1, 0, 0, 37), (5, 2, 0, 23)])
def test_kept_count_is_the_rule_counted(k, n, m, episodes):
    p = EpisodeRetention(log_every=k, keep_last=n, keep_every=m)
    logged = [e for e in range(episodes) if brute_logged(e, episodes, k)]
    if n == 0:
        want = len(logged)
    else:
        want = len(set(logged[-n:]) | {e for e in logged if e == 0 or (m and e % m == 0)})
    assert p.kept_count(episodes) == want


def test_defaults_keep_a_50000_episode_run_under_1500_files():
    # 1,000 newest + every 100th (500, 10 of them among the newest): 1,490 files; at the
    # largest packaged episode (ris-compact, ~190 KB) that is ~280 MB, under 1 GB
    assert EpisodeRetention().kept_count(50_000) == 1490


@pytest.mark.parametrize("k", [1, 2, 3, 7])
def test_logged_between_counts(k):
    p = EpisodeRetention(log_every=k)
    for total in (1, 5, 20, 21):
        for a in range(total + 1):
            for b in range(a, total + 2):
                want = sum(brute_logged(e, total, k) for e in range(a, min(b, total)))
                assert p.logged_between(a, min(b, total), total) == want, (a, b, total)


def test_bad_policies_name_the_field():
    for kw, field in [({"log_every": 0}, "log_every"), ({"keep_last": -1}, "keep_last"),
                      ({"keep_every": 1.5}, "keep_every"), ({"log_every": True}, "log_every")]:
        with pytest.raises(ValueError, match=field):
            EpisodeRetention(**kw)


def _touch(folder, names):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(name.encode())


def test_prune_deletes_what_the_policy_drops_and_never_a_part(tmp_path):
    eps = tmp_path / "episodes"
    _touch(eps, [f"{e:06d}.mcap" for e in range(8)] + ["000008.mcap.part", "notes.txt"])
    gone = prune(eps, EpisodeRetention(keep_last=2, keep_every=3))
    assert gone == [1, 2, 4, 5]
    assert sorted(p.name for p in eps.iterdir()) == [
        "000000.mcap", "000003.mcap", "000006.mcap", "000007.mcap", "000008.mcap.part",
        "notes.txt"]
    assert (eps / "000003.mcap").read_bytes() == b"000003.mcap"  # kept files untouched
    assert sorted(finished_episode_files(eps)) == [0, 3, 6, 7]
    assert prune(eps, EpisodeRetention(keep_last=0)) == []


def test_record_ranges_merge_and_clear(tmp_path):
    rec = RetentionRecord(EpisodeRetention(log_every=2), episodes_total=20, min_free_mb=50)
    for e in (4, 5, 6, 9, 9, 10):
        rec.add_low_disk(e)
    assert rec.low_disk == [[4, 6], [9, 10]]
    assert rec.skipped_low_disk(5) and not rec.skipped_low_disk(7)
    write_record(tmp_path, rec)
    data = json.loads((tmp_path / "retention.json").read_text())
    assert data["policy"] == {"log_every": 2, "keep_last": 1000, "keep_every": 100}
    back = read_record(tmp_path)
    assert back.low_disk == [[4, 6], [9, 10]] and back.min_free_mb == 50
    assert back.clear_from(6) and back.low_disk == [[4, 5]]
    assert not back.clear_from(6)
    assert read_record(tmp_path / "nowhere") is None


def test_absence_reasons():
    rec = RetentionRecord(EpisodeRetention(log_every=2, keep_last=3, keep_every=10),
                          episodes_total=100)
    rec.add_low_disk(40)
    why = lambda e, done=60, present=False: absence_reason(  # noqa: E731
        e, record=rec, episodes_done=done, present=present)
    assert why(10, present=True) == "logged"
    assert why(70).startswith("not finished yet")
    assert "log_every=2" in why(11)
    assert "disk guard" in why(40)
    assert why(12).startswith("pruned: keep_last=3")
    # 56 and 58 are the only written episodes after 54: 54 is among the newest 3
    assert why(54).startswith("missing")
    assert why(20).startswith("missing")  # every 10th is kept
    assert "logs no episodes" in absence_reason(3, record=None, episodes_done=9,
                                                present=False)


def test_absence_counts_follow_the_per_episode_rule():
    """The array count and the per-episode rule agree on every episode, on a run with
    logged, skipped, pruned, thinned and missing episodes."""
    from uavris_common.retention import absence, absence_counts

    rec = RetentionRecord(EpisodeRetention(log_every=3, keep_last=4, keep_every=9),
                          episodes_total=200)
    rec.add_low_disk(30)
    rec.add_low_disk(31)
    rec.add_low_disk(33)
    done = 100
    kept = EpisodeRetention(log_every=3, keep_last=4, keep_every=9).kept(
        e for e in range(done) if e % 3 == 0 and e not in (30, 33))
    present = kept - {81}  # 81 (every 9th) was deleted by hand
    counts = absence_counts(rec, done, present)
    loop = {}
    for ep in range(done):
        kind = absence(ep, record=rec, episodes_done=done, present=ep in present)[0]
        loop[kind] = loop.get(kind, 0) + 1
    assert counts == {k: loop.get(k, 0) for k in counts}
    assert counts["missing"] == 1 and counts["low_disk"] == 2
    assert counts["not_logged"] == 100 - 34  # 0, 3, ..., 99
    assert absence_counts(None, 5, [0, 1]) == {"no_record": 3}
