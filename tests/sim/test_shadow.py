"""The shadow slot (world.shadow): the UAV and users where a real system observed them.

Fed the positions a simulated run produced, it gives that run's numbers exactly (same
draws, same physics); fed other positions, those are where the slot happens and the
energy is that of the flown displacement."""

import numpy as np
import pytest

from uavris_common.config import load_scenario
from uavris_sim import kernels
from uavris_sim.physics.rng import BatchRng
from uavris_sim.world import WorldParams, reset_world, step_world
from uavris_sim.world.shadow import shadow_step

B = 3


def _episode(params, seed, steps, act):
    """(states, outcomes) of a simulated run; actions from ``act(step)``."""
    rng = BatchRng.from_seeds(seed + np.arange(B))
    state, out = reset_world(params, rng)
    states, outs = [state], [out]
    for t in range(steps):
        state, out = step_world(state, act(t), params, rng)
        states.append(state)
        outs.append(out)
    return states, outs


def _same(a, b, exact=True):
    """Equal, bit for bit when ``exact``; else to the compiled kernels' tolerance against
    the reference (float32 channels: RATE_RTOL of test_kernels_equivalence.py)."""
    if isinstance(a, dict):
        assert set(a) == set(b)
        for key in a:
            _same(a[key], b[key], exact)
    elif a is None:
        assert b is None
    elif exact or not np.issubdtype(np.asarray(a).dtype, np.floating):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    else:
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=1e-5)


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=pytest.mark.skipif(
    not kernels.numba_available(), reason="needs numba"))])
@pytest.mark.parametrize("name,overrides", [
    ("small", {}), ("paper-default", {}), ("ris-compact", {}), ("paper-oma", {}),
    ("small", {"uav.mobility": "static"}), ("small", {"uav.move_action": "toward_user"}),
])
def test_fed_the_simulated_positions_it_is_the_simulated_run(name, overrides, backend):
    """The simulated run on either backend; the shadow slot always runs the reference
    (the compiled kernels are held bit-equal to it by their equivalence tests)."""
    params = WorldParams.from_scenario(load_scenario(name, overrides or None))
    nvec = np.asarray(params.actions.nvec)
    draws = np.random.default_rng(7)
    acts = [draws.integers(0, nvec, size=(B, len(nvec))) for _ in range(12)]
    with kernels.use(backend):
        states, outs = _episode(params, 11, 12, lambda t: acts[t])
        rng = BatchRng.from_seeds(11 + np.arange(B))
        state, out = reset_world(params, rng)
        for t in range(12):
            state, out = shadow_step(state, acts[t], params, rng, states[t + 1].uav_xy_m,
                                     states[t + 1].user_xy_m)
            sim, exact = outs[t + 1], backend == "numpy"
            _same(out.info, sim.info, exact)
            _same(out.reward, sim.reward, exact)
            _same(out.observation, sim.observation, exact)
            for field in ("uav_xy_m", "uav_speed_mps", "uav_velocity_mps", "phase_index",
                          "power_w", "prev_energy_j", "user_xy_m", "shadow_normal",
                          "last_rate_bps"):
                _same(getattr(state, field), getattr(states[t + 1], field), exact)
            # the next slot starts from the simulated state, as a live twin re-reads the
            # vehicle each slot (float drift must not compound through the NOMA pairing)
            state = states[t + 1]


def test_the_slot_happens_where_the_vehicle_and_users_are():
    params = WorldParams.from_scenario(load_scenario("ris-compact"))
    rng = BatchRng.from_seeds(np.arange(B))
    state, _ = reset_world(params, rng)
    hold = np.tile(np.asarray(params.actions.noop), (B, 1))
    uav = state.uav_xy_m + np.array([3.0, 4.0])  # 5 m in the 1 s slot
    users = state.user_xy_m[:, ::-1].copy()  # the users swapped places
    new, out = shadow_step(state, hold, params, rng, uav, users)
    np.testing.assert_array_equal(new.uav_xy_m, uav)
    np.testing.assert_array_equal(out.info["user_positions_m"], users)
    np.testing.assert_allclose(new.uav_speed_mps, 5.0 / params.slot_s)
    np.testing.assert_allclose(out.info["uav_position_m"][:, :2], uav)
    # hovering where it is: the hover energy of a slot (eq. 5 at V = 0)
    again, out2 = shadow_step(new, hold, params, rng, new.uav_xy_m, new.user_xy_m)
    moved_cost = shadow_step(new, hold, params, BatchRng.from_seeds(np.arange(B)),
                             new.uav_xy_m + 20.0 * np.array([1.0, 0.0]))[1].info["energy_j"]
    assert np.all(out2.info["propulsion_power_w"] > 0)
    assert not np.allclose(moved_cost, out2.info["energy_j"])  # flying 20 m costs otherwise


def test_positions_outside_the_area_are_kept_inside_like_any_move():
    params = WorldParams.from_scenario(load_scenario("small"))
    rng = BatchRng.from_seeds(np.arange(B))
    state, _ = reset_world(params, rng)
    hold = np.tile(np.asarray(params.actions.noop), (B, 1))
    far = np.full((B, 2), 1e6)
    new, _ = shadow_step(state, hold, params, rng, far)
    np.testing.assert_array_equal(new.uav_xy_m, np.broadcast_to(params.area_max_m, (B, 2)))


def test_bad_positions_name_the_argument():
    params = WorldParams.from_scenario(load_scenario("small"))
    rng = BatchRng.from_seeds(np.arange(B))
    state, _ = reset_world(params, rng)
    hold = np.tile(np.asarray(params.actions.noop), (B, 1))
    with pytest.raises(ValueError, match="uav_xy_m must have shape"):
        shadow_step(state, hold, params, rng, np.zeros((B, 3)))
    with pytest.raises(ValueError, match="user_xy_m must be finite"):
        bad = state.user_xy_m.copy()
        bad[0, 0, 0] = np.inf
        shadow_step(state, hold, params, rng, state.uav_xy_m, bad)
    with pytest.raises(ValueError, match="user_xy_m must have shape"):
        shadow_step(state, hold, params, rng, state.uav_xy_m, np.zeros((B, 9, 2)))


def test_an_unobserved_user_moves_by_the_simulators_mobility():
    """A NaN row: that user walks as in the simulated slot; the others are observed."""
    params = WorldParams.from_scenario(load_scenario("small"))
    hold = np.tile(np.asarray(params.actions.noop), (B, 1))
    with kernels.use("numpy"):
        rng = BatchRng.from_seeds(np.arange(B))
        state, _ = reset_world(params, rng)
        sim, _ = step_world(state, hold, params, rng)
        rng = BatchRng.from_seeds(np.arange(B))
        state, _ = reset_world(params, rng)
        users = np.full_like(state.user_xy_m, np.nan)
        users[:, 0] = [5.0, 7.0]
        new, _ = shadow_step(state, hold, params, rng, sim.uav_xy_m, users)
    np.testing.assert_array_equal(new.user_xy_m[:, 0], np.broadcast_to([5.0, 7.0], (B, 2)))
    np.testing.assert_array_equal(new.user_xy_m[:, 1:], sim.user_xy_m[:, 1:])


def test_a_shadow_episode_starts_where_the_vehicle_is():
    from uavris_sim.world.shadow import shadow_reset

    params = WorldParams.from_scenario(load_scenario("ris-compact"))
    rng = BatchRng.from_seeds(np.arange(B))
    assert np.all(params.area_min_m <= 40.0) and np.all(params.area_max_m >= 60.0)
    uav = np.tile([40.0, 60.0], (B, 1))
    users = np.full((B, params.num_users, 2), np.nan)
    users[:, 1] = [150.0, 160.0]
    state, out = shadow_reset(params, rng, uav, users)
    np.testing.assert_array_equal(state.uav_xy_m, uav)
    np.testing.assert_array_equal(out.info["uav_position_m"][:, :2], uav)
    np.testing.assert_array_equal(state.user_xy_m[:, 1], np.tile([150.0, 160.0], (B, 1)))
    rng_sim = BatchRng.from_seeds(np.arange(B))
    with kernels.use("numpy"):
        drawn, _ = reset_world(params, rng_sim)
    np.testing.assert_array_equal(state.user_xy_m[:, 0], drawn.user_xy_m[:, 0])
    np.testing.assert_array_equal(rng.counters, rng_sim.counters)  # the same draws


def test_the_advice_is_where_the_move_branch_would_fly():
    from uavris_sim.world.shadow import advised_position

    params = WorldParams.from_scenario(load_scenario("small"))
    rng = BatchRng.from_seeds(np.arange(B))
    state, _ = reset_world(params, rng)
    a = np.tile(np.asarray(params.actions.noop), (B, 1))
    a[:, 0] = np.arange(B) % params.actions.nvec[0]
    advice = advised_position(state, a, params)
    want = np.clip(state.uav_xy_m + params.plan.move_m[a[:, 0]], params.area_min_m,
                   params.area_max_m)
    np.testing.assert_array_equal(advice[:, :2], want)
    assert np.all(advice[:, 2] == params.altitude_m)


def test_the_advice_carries_the_predicted_slot_and_leaves_the_streams_alone():
    """ShadowFeed.advise: the prediction is the simulated slot of the agent's action from
    this state (the vehicle flying the advice); the run's own streams do not move."""
    from uavris_common import topics
    from uavris_common.bus import InMemoryBus, InMemoryNetwork
    from uavris_common.ingest import Advice, decode_ingest
    from uavris_sim.shadow_feed import ShadowFeed

    params = WorldParams.from_scenario(load_scenario("ris-compact"))
    net = InMemoryNetwork()
    got = []
    InMemoryBus(net).subscribe(topics.advice("tw"), lambda k, p: got.append(
        decode_ingest(p, Advice)))
    feed = ShadowFeed(InMemoryBus(net), "tw", params, "r1", check=lambda: None)
    with kernels.use("numpy"):
        rng = BatchRng.from_seeds(np.arange(1))
        state, _ = reset_world(params, rng)
        a = np.tile(np.asarray(params.actions.noop), (1, 1))
        a[0, 0] = 1  # a compass move
        before = rng.counters.copy()
        feed.advise(state, a, rng)
        np.testing.assert_array_equal(rng.counters, before)
        sim, out = step_world(state, a, params, rng)
    feed.close()
    (adv,) = got
    assert adv.target_position_m[:2] == sim.uav_xy_m[0].tolist()
    assert adv.predicted == {
        "satisfied_fraction": float(np.mean(out.info["satisfied"])),
        "sum_rate_mbps": float(out.info["sum_rate_bps"][0]) / 1e6,
        "energy_j": float(out.info["energy_j"][0]),
        "propulsion_power_w": float(out.info["propulsion_power_w"][0])}
