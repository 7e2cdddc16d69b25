"""BatchedSim.prepare(): drawing the action-independent part of the next call ahead
(what the simulator node does while the agent thinks) changes no number."""

import numpy as np
import pytest
from uavris_sim import BatchedSim
from uavris_sim.runner import SimRun


def _flat(obs, reward, info):
    out = [np.asarray(obs), np.asarray(reward)]
    for key in sorted(info):
        value = info[key]
        if isinstance(value, dict):
            out += [np.asarray(value[k]) for k in sorted(value)]
        else:
            out.append(np.asarray(value))
    return out


def _rollout(name, b, prepare_at, steps, overrides=None, seed=4):
    """Steps across episode boundaries; prepare() before the calls whose index is in
    prepare_at (a set of call numbers, or "all")."""
    sim = BatchedSim(name, b, **(overrides or {}))
    obs, info = sim.reset(seed)
    records = [_flat(obs, np.zeros(b), info)]
    nvec = np.asarray(sim.action_nvec)
    rng = np.random.default_rng(9)
    for call in range(steps):
        if prepare_at == "all" or call in prepare_at:
            sim.prepare()
        if sim.episode_over:
            obs, info = sim.reset(None)
            records.append(_flat(obs, np.zeros(b), info))
        else:
            obs, reward, _, _, info = sim.step(rng.integers(0, nvec, size=(b, len(nvec))))
            records.append(_flat(obs, reward, info))
    return records, sim


def _assert_same(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert len(ra) == len(rb)
        for x, y in zip(ra, rb):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name,b,overrides", [
    ("small", 3, None),
    ("paper-default", 8, None),  # B = 8 takes the precomputed LoS maps
    ("paper-3gpp", 2, None),  # 3GPP LoS uniforms and shadowing normals in the draw
    ("small", 2, {"ris__mode": "random"}),  # fresh random phases drawn ahead
])
def test_prepared_run_equals_plain_run(name, b, overrides):
    length = BatchedSim(name, 1, **(overrides or {})).scenario.episode.length_slots
    steps = 2 * length + 5  # two episode ends: prepared resets too
    plain, _ = _rollout(name, b, set(), steps, overrides)
    prepared, _ = _rollout(name, b, "all", steps, overrides)
    _assert_same(plain, prepared)
    some, _ = _rollout(name, b, set(range(0, steps, 3)), steps, overrides)
    _assert_same(plain, some)


def test_prepare_draws_the_next_step_ahead():
    sim = BatchedSim("small", 2)
    sim.reset(0)
    before = sim.rng.counters.copy()
    sim.prepare()
    drawn = sim.rng.counters.copy()
    assert (drawn > before).all()
    sim.step(np.tile(np.asarray(sim.params.actions.noop), (2, 1)))
    np.testing.assert_array_equal(sim.rng.counters, drawn)  # the step drew nothing more


def _steps_with(before_step, steps):
    """The records of ``_rollout("small", 2, set(), steps)``, calling
    ``before_step(sim, nvec)`` before every step."""
    sim = BatchedSim("small", 2)
    obs, info = sim.reset(4)
    records = [_flat(obs, np.zeros(2), info)]
    nvec = np.asarray(sim.action_nvec)
    rng = np.random.default_rng(9)
    for _ in range(steps):
        before_step(sim, nvec)
        obs, reward, _, _, info = sim.step(rng.integers(0, nvec, size=(2, len(nvec))))
        records.append(_flat(obs, reward, info))
    return records


def test_prepare_twice_draws_once():
    def twice(sim, _nvec):
        sim.prepare()
        sim.prepare()

    _assert_same(_rollout("small", 2, set(), 6)[0], _steps_with(twice, 6))


def test_bad_action_after_prepare_keeps_the_prep():
    def bad_first(sim, nvec):
        sim.prepare()
        with pytest.raises(ValueError, match="action"):
            sim.step(np.full((2, len(nvec)), 99))

    _assert_same(_rollout("small", 2, set(), 3)[0], _steps_with(bad_first, 3))


def test_state_dict_ignores_work_drawn_ahead():
    length = BatchedSim("small", 1).scenario.episode.length_slots
    a, sim_a = _rollout("small", 2, set(), length)
    b, sim_b = _rollout("small", 2, set(), length)
    before = sim_b.rng.counters.copy()
    sim_b.prepare()  # the next reset, drawn ahead
    assert (sim_b.rng.counters > before).all()  # it did draw
    da, db = sim_a.state_dict(), sim_b.state_dict()
    np.testing.assert_array_equal(da["rng"]["counters"], db["rng"]["counters"])
    np.testing.assert_array_equal(da["rng"]["keys"], db["rng"]["keys"])
    # a restored copy of b continues like a
    c = BatchedSim("small", 2)
    c.load_state_dict(db)
    oa, ia = sim_a.reset(None)
    oc, ic = c.reset(None)
    _assert_same([_flat(oa, np.zeros(2), ia)], [_flat(oc, np.zeros(2), ic)])
    ob, ib = sim_b.reset(None)  # and b itself uses its prepared reset
    _assert_same([_flat(oa, np.zeros(2), ia)], [_flat(ob, np.zeros(2), ib)])


def test_other_call_than_prepared_rewinds_the_streams():
    # prepared a step, then reset with the same streams: as if nothing was drawn
    sim_a, sim_b = BatchedSim("small", 2), BatchedSim("small", 2)
    sim_a.reset(1)
    sim_b.reset(1)
    sim_b.prepare()
    oa, ia = sim_a.reset(None)
    ob, ib = sim_b.reset(None)
    _assert_same([_flat(oa, np.zeros(2), ia)], [_flat(ob, np.zeros(2), ib)])
    # explicit seeds after a prepare: the new streams win
    sim_b.prepare()
    oa, ia = sim_a.reset(5)
    ob, ib = sim_b.reset(5)
    _assert_same([_flat(oa, np.zeros(2), ia)], [_flat(ob, np.zeros(2), ib)])


def test_simrun_records_same_with_prepare():
    def run(prepare):
        sim = SimRun("small", 2, 3, episodes=3)
        rng = np.random.default_rng(1)
        nvec = np.asarray(sim.sim.action_nvec)
        recs = [sim.start()]
        while True:
            if prepare:
                sim.prepare()
            if recs[-1].episode_over:
                nxt = sim.next_episode()
                if nxt is None:
                    break
            else:
                nxt = sim.advance(rng.integers(0, nvec, size=(2, len(nvec))))
            recs.append(nxt)
        return [[r.observations, r.rewards, *[r.info[k] for k in sorted(r.info)]] for r in recs]

    _assert_same(run(False), run(True))
