"""ris-compact, the geometry where the RIS matters: its invariants, from hand geometry and
the link-budget closed forms (TR 36.777 UMi-AV for the direct link, C0 d^-alpha with
Table II's exponents for the RIS links), not from the simulator's own output."""

import math

import numpy as np
import pytest
from uavris_common.config import load_scenario
from uavris_sim.physics import ris
from uavris_sim.physics.rng import BatchRng
from uavris_sim.world import WorldParams, combined, draw_channels

RIS_M = np.array([150.0, 0.0, 20.0])
UAV_Z_M, USER_Z_M, FC_GHZ = 30.0, 1.5, 2.0
# the hot-spot's centre and three more points of it; UAV positions far from the courtyard
USERS_XY = np.array([[150.0, 12.0], [144.0, 6.0], [156.0, 18.0], [143.0, 19.0]])
FAR_UAVS_XY = np.array([[150.0, 250.0], [20.0, 20.0], [290.0, 150.0], [60.0, 280.0]])


def _channels(scenario, uav_xy, user_xy, batch):
    params = WorldParams.from_scenario(scenario)
    uav = np.broadcast_to(np.asarray(uav_xy, float), (batch, 2))
    users = np.broadcast_to(np.asarray(user_xy, float), (batch, len(user_xy), 2))
    rng = BatchRng.from_seeds(np.arange(batch))
    return params, draw_channels(uav, users, params, rng)


@pytest.mark.parametrize("variant, differs", [
    ("ris-compact-oma", {"access": {"multiple_access": "oma"}}),
    ("ris-compact-random", {"ris": {"mode": "random"}}),
    ("ris-compact-no-ris", {"ris": {"mode": "none"}}),
])
def test_variants_are_ris_compact_but_for_one_switch(variant, differs):
    base = load_scenario("ris-compact").model_dump(mode="json")
    other = load_scenario(variant).model_dump(mode="json")
    for section, fields in differs.items():
        for key, value in fields.items():
            assert other[section][key] == value
            other[section][key] = base[section][key]
    for key in ("name", "description"):
        other[key] = base[key]
    assert other == base


def test_geometry_is_in_the_umi_av_range_and_the_ris_above_the_roofs():
    s = load_scenario("ris-compact")
    assert 22.5 < s.uav.altitude_m <= 300.0  # TR 36.777 UMi-AV validity
    roofs = [b.height_m for b in s.buildings.boxes if b.y_min_m >= 0.0]  # the courtyard
    assert s.ris.position_m[2] > max(roofs)
    assert s.users.region == "hotspot" and s.ris.mode == "aligned"


def test_direct_links_blocked_ris_links_clear():
    # Hand geometry: the RIS (20 m) is above the 15 m blocks and the UAV (30 m) above it, so
    # the RIS->UAV segment rises from 20 m and meets no roof: LoS for every UAV position
    # (the tower is behind the facade, y < 0). The hot-spot [142, 158] x [4, 20] lies inside
    # the open courtyard [140, 160] x [0, 30] in front of the RIS: RIS-user LoS. A user at
    # (150, 12) seen from a UAV at (150, 250) crosses the north block's face y = 30 at
    # z = 1.5 + 28.5 * 18/238 = 3.7 m < 15 m: blocked; likewise from the other far points
    # (west/east blocks, or the north block).
    s = load_scenario("ris-compact")
    for uav in FAR_UAVS_XY:
        _, ch = _channels(s, uav, USERS_XY, 1)
        assert not ch.los_uav_user.any(), uav
        assert ch.los_uav_ris.all() and ch.los_ris_user.all(), uav
    gx, gy = np.meshgrid(np.linspace(0, 300, 13), np.linspace(0, 300, 13))
    uavs = np.stack([gx.ravel(), gy.ravel()], axis=1)
    params = WorldParams.from_scenario(s)
    ch = draw_channels(uavs, np.broadcast_to(USERS_XY, (len(uavs), 4, 2)), params,
                       BatchRng.from_seeds(np.arange(len(uavs))))
    assert ch.los_uav_ris.all()
    # directly over the courtyard the UAV sees its users (the blocks are lower than it)
    _, ch = _channels(s, (150.0, 12.0), USERS_XY, 1)
    assert ch.los_uav_user.all()


def _db10(x):
    return 10.0 ** (-np.asarray(x) / 10.0)


@pytest.mark.parametrize("uav_xy, promise_db", [((150.0, 250.0), 3.0), ((20.0, 20.0), 2.0)])
def test_designed_ris_beats_random_phases_in_channel_gain(uav_xy, promise_db):
    # Shadowing off, the UAV far from the courtyard: every direct link NLoS (Rayleigh), the
    # UAV-RIS link pure LoS (|b_m|^2 = g1), the RIS-user links Rician K = 10 dB (per
    # element sqrt(g2) (sqrt(K/(K+1)) e^{j psi} + sqrt(1/(K+1)) z)). With M antennas and N
    # elements, per user, over the fading:
    #   no RIS          E ||h_d||^2 = M g_d
    #   random phases   E ||h||^2   = M g_d + N g2 M g1           (uniform phases: no cross terms)
    #   aligned (MRT closed form, phases quantised to pi/10, c = cos(pi/20)):
    #     >= M g_d + c^2 K/(K+1) N^2 g2 M g1 + 2 c sqrt(K/(K+1)) N sqrt(g2) sqrt(pi/4 M g1 g_d)
    #     <= (sqrt(M g_d) + N sqrt(g2 M g1))^2
    # with g_d from TR 36.777 UMi-AV NLoS (eq. (1)), g1 = C0 d1^-2.2, g2 = C0 d2^-2.8,
    # C0 = -30 dB (Table II). The chosen geometry puts the aligned bound >= 3 dB above
    # random phases at every hot-spot point for a UAV 240 m away, >= 2 dB at 130 m (the
    # direct link is stronger there); the simulator must reproduce the bounds.
    s = load_scenario("ris-compact", {"channel.shadow_fading": False})
    M, N, levels = s.uav.num_antennas, s.ris.num_elements, s.ris.phase_levels
    k_lin = 10.0 ** (s.channel.ris_user_rician_k_db / 10.0)
    batch = 4096
    params, ch = _channels(s, uav_xy, USERS_XY, batch)
    assert not ch.los_uav_user.any() and ch.los_ris_user.all() and ch.los_uav_ris.all()

    uav = np.array([*uav_xy, UAV_Z_M])
    users = np.column_stack([USERS_XY, np.full(4, USER_Z_M)])
    d_direct = np.linalg.norm(users - uav, axis=1)
    d1 = np.linalg.norm(uav - RIS_M)
    d2 = np.linalg.norm(users - RIS_M, axis=1)
    log_h = math.log10(UAV_Z_M)
    pl_los = 30.9 + (22.25 - 0.5 * log_h) * np.log10(d_direct) + 20 * math.log10(FC_GHZ)
    pl_nlos = 32.4 + (43.2 - 7.6 * log_h) * np.log10(d_direct) + 20 * math.log10(FC_GHZ)
    g_d = _db10(np.maximum(pl_los, pl_nlos))
    g1 = _db10(30.0 + 22.0 * math.log10(d1))
    g2 = _db10(30.0 + 28.0 * np.log10(d2))
    c = math.cos(math.pi / levels)
    kk = k_lin / (k_lin + 1.0)
    e_none = M * g_d
    e_random = M * g_d + N * g2 * M * g1
    lower = (M * g_d + c * c * kk * N * N * g2 * M * g1
             + 2 * c * math.sqrt(kk) * N * np.sqrt(g2) * np.sqrt(math.pi / 4 * M * g1 * g_d))
    upper = (np.sqrt(M * g_d) + N * np.sqrt(g2 * M * g1)) ** 2
    promise = 10 ** (promise_db / 10)
    assert np.all(lower / e_random >= promise)  # the geometry's promise, closed form only

    none = np.sum(np.abs(ch.h_direct) ** 2, axis=2).mean(axis=0)
    phases = np.random.default_rng(1).integers(0, levels, size=(batch, N))
    rand = np.sum(np.abs(combined(ch, phases, params)) ** 2, axis=2).mean(axis=0)
    aligned = np.empty(4)
    for k in range(4):
        theta = ris.mrt_aligned_phases(ch.h_direct[:, k], ch.h_ris_user[:, k], ch.H_uav_ris)
        idx = ris.quantise_phase_index(theta, levels)
        aligned[k] = np.mean(np.sum(np.abs(combined(ch, idx, params)[:, k]) ** 2, axis=1))
    # 4096 draws of a 4-term Rayleigh sum: the mean is within 4 % (5 standard errors)
    np.testing.assert_allclose(none, e_none, rtol=0.04)
    np.testing.assert_allclose(rand, e_random, rtol=0.04)
    assert np.all(aligned >= 0.96 * lower) and np.all(aligned <= 1.04 * upper)
    assert np.all(aligned >= promise * rand)
