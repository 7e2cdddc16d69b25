"""The one builder of the next state (world.state.world_state), used by the reference and
the compiled slot: it fills a WorldState without its __init__ (for speed), so it must give
what the constructor gives."""

import dataclasses

import numpy as np
from uavris_sim.world.state import WorldState, slot_info, world_state


def _fields(b=3, k=4, clusters=2):
    r = np.random.default_rng(0)
    return dict(uav_xy_m=r.random((b, 2)), uav_speed_mps=r.random(b),
                uav_velocity_mps=r.random((b, 2)), user_xy_m=r.random((b, k, 2)),
                user_heading_rad=r.random((b, k)), user_speed_mps=r.random((b, k)),
                phase_index=np.zeros((b, 5), dtype=np.int64), power_w=r.random((b, k)),
                energy_j=r.random(b), slot=np.ones(b, dtype=np.int64),
                clusters=np.zeros((b, clusters, 2), dtype=np.int64),
                fixed_strong=np.zeros((b, clusters), dtype=np.int64),
                target_user=np.zeros(b, dtype=np.int64))


def test_world_state_is_what_the_constructor_gives():
    assert not hasattr(WorldState, "__post_init__")  # nothing that world_state would skip
    f = _fields()
    shadow_t, rate = np.random.default_rng(1).random((4, 3)), np.full((3, 4), 2.0)
    strong = np.ones((3, 2), dtype=np.int64)
    got = world_state(**f, shadow_t=shadow_t, rate_bps=rate, strong_index=strong)
    energy = f.pop("energy_j")
    want = WorldState(**f, prev_energy_j=energy, shadow_normal=shadow_t.T, last_rate_bps=rate,
                      last_strong_index=strong)
    for field in dataclasses.fields(WorldState):
        np.testing.assert_array_equal(getattr(got, field.name), getattr(want, field.name))
    assert got.shadow_normal.flags.c_contiguous and got.last_rate_bps is not rate  # a copy
    assert dataclasses.asdict(got).keys() == dataclasses.asdict(want).keys()
    try:
        got.slot = None
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("world_state's WorldState must stay frozen")


def test_without_shadowing_or_noma_the_empty_columns():
    f = _fields(clusters=0)
    got = world_state(**f, shadow_t=None, rate_bps=np.zeros((3, 4)), strong_index=None)
    assert got.shadow_normal.shape == (3, 0) and got.last_strong_index.shape == (3, 0)
    assert got.last_strong_index.dtype == np.int64


def test_slot_info_has_the_telemetry_keys_and_noma_adds_two():
    arrays = {key: np.zeros(2) for key in (
        "propulsion_power_w", "energy_j", "rates_bps", "sum_rate_bps", "rate_min_bps",
        "satisfied", "uav_position_m", "user_positions_m", "tx_power_w", "los_uav_user",
        "los_uav_ris", "los_ris_user")}
    oma = slot_info(**arrays)
    assert list(oma) == list(arrays)
    assert oma["user_positions_m"] is not arrays["user_positions_m"]  # a copy
    noma = slot_info(**arrays, decoding_order=np.zeros(2), sic_ok=np.ones(2))
    assert list(noma) == [*arrays, "decoding_order", "sic_ok"]
