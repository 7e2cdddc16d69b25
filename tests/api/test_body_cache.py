"""BodyCache: LRU of response bodies; and the store stamp its episode-list keys use."""

from __future__ import annotations

import pytest

from uavris_api.body_cache import BodyCache
from uavris_api.store import Store


def test_lru_evicts_the_least_recently_used():
    cache = BodyCache(max_entries=2)
    cache.put("a", b"1")
    cache.put("b", b"2")
    assert cache.get("a") == b"1"  # a is now the most recent
    cache.put("c", b"3")
    assert cache.get("b") is None and cache.get("a") == b"1" and cache.get("c") == b"3"
    assert len(cache) == 2 and (cache.hits, cache.misses) == (3, 1)


def test_rejects_an_empty_cache():
    with pytest.raises(ValueError, match="max_entries"):
        BodyCache(max_entries=0)


def test_metrics_stamp_moves_on_every_add_and_merge(tmp_path):
    store = Store.in_data_dir(tmp_path)
    try:
        store.create_run(run_id="r1", scenario_name="small", scenario_config={},
                         algorithm="ddqn", episodes=5, seed=0, num_envs=1, options={},
                         knobs={})
        assert store.episode_metrics_stamp("r1", 0, 4) == (0, 0.0)
        store.record_episode("r1", 2, {"reward": 1.0})
        one = store.episode_metrics_stamp("r1", 0, 4)
        assert one[0] == 1
        store.record_episode("r1", 2, {"energy_j": 5.0})  # the other node's columns
        two = store.episode_metrics_stamp("r1", 0, 4)
        assert two[0] == 1 and two[1] >= one[1] and two != (0, 0.0)
        assert store.episode_metrics_stamp("r1", 3, 4) == (0, 0.0)  # outside the page
    finally:
        store.close()
