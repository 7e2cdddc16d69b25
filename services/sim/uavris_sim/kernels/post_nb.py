"""Compiled per-row bookkeeping of a slot: the power actions (``world.power.
_apply_power_deltas``) and the propulsion energy (``world.reward.slot_energy`` with
``physics.energy``), in the reference's float64 operation order (no transcendentals:
the same numbers)."""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, error_model="numpy")

ACCEL_NONE, ACCEL_SPEED, ACCEL_VECTOR = 0, 1, 2


@njit(**_JIT)
def power_deltas_kernel(power_w, delta, step_w, levels):
    """Power steps within [0, levels] per user, sum <= levels; increases that break the
    budget undone from the highest user index down. power_w (B, K), delta (B, K) int."""
    b_count, k = power_w.shape
    out = np.empty((b_count, k))
    units = np.empty(k, dtype=np.int64)
    new = np.empty(k, dtype=np.int64)
    for b in range(b_count):
        total = 0
        for i in range(k):
            units[i] = np.int64(np.rint(power_w[b, i] / step_w))
            new[i] = min(max(units[i] + delta[b, i], 0), levels)
            total += new[i]
        excess = total - levels
        if excess > 0:
            later = 0  # increases of users >= i
            for i in range(k - 1, -1, -1):
                if new[i] > units[i]:
                    later += 1
                    if later <= excess:
                        new[i] -= 1
        for i in range(k):
            out[b, i] = new[i] * step_w
    return out


@njit(**_JIT)
def energy_kernel(speed, prev_speed, velocity, prev_velocity, p_blade, tip2, v0_2, p_induced,
                  zeng, c_parasite, slot_s, half_mass, mass, accel):
    """(propulsion power W, slot energy J) per row (Zeng eq. (12) / seed eq. (5) plus the
    acceleration cost). speed, prev_speed (B,), velocity, prev_velocity (B, 2)."""
    b_count = speed.shape[0]
    power = np.empty(b_count)
    energy = np.empty(b_count)
    for b in range(b_count):
        v = speed[b]
        v2 = v * v
        profile = p_blade * (1.0 + 3.0 * v2 / tip2)
        x = v2 / (2.0 * v0_2)
        bracket = 1.0 / (np.sqrt(1.0 + x * x) + x)
        induced = p_induced * (np.sqrt(bracket) if zeng else bracket)
        pw = profile + induced + c_parasite * v2 * v
        power[b] = pw
        e = pw * slot_s
        if accel == ACCEL_SPEED:
            vp = prev_speed[b]
            e = e + half_mass * abs(v * v - vp * vp)
        elif accel == ACCEL_VECTOR:
            d0 = velocity[b, 0] - prev_velocity[b, 0]
            d1 = velocity[b, 1] - prev_velocity[b, 1]
            a = d0 * prev_velocity[b, 0] + d1 * prev_velocity[b, 1]
            bb = d0 * d0 + d1 * d1
            if (a >= 0.0) or (a + bb <= 0.0):  # the root -a/b is outside (0, 1)
                w = abs(a + 0.5 * bb)
            else:
                w = (a * a + (a + bb) ** 2) / (2.0 * bb)
            e = e + mass * w
        energy[b] = e
    return power, energy
