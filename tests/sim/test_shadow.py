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
        bad[0, 0, 0] = np.nan
        shadow_step(state, hold, params, rng, state.uav_xy_m, bad)
