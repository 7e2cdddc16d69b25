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


@njit(**_JIT)
def summary_kernel(rate, rate_min, power_w):
    """Per row: satisfied (B, K), the user with the least rate margin (B,), the sum rate
    and the radiated power (B,), as ``world.transition._evaluate`` (sums in index order,
    numpy's order for rows this short)."""
    b_count, k = rate.shape
    satisfied = np.empty((b_count, k), dtype=np.bool_)
    target = np.empty(b_count, dtype=np.int64)
    sum_rate = np.empty(b_count)
    tx_power = np.empty(b_count)
    for b in range(b_count):
        s = 0.0
        p = 0.0
        best = 0
        best_v = np.inf
        for i in range(k):
            r = rate[b, i]
            satisfied[b, i] = r >= rate_min
            v = r / rate_min
            if v < best_v:  # the first minimum, as np.argmin
                best, best_v = i, v
            s += r
            p += power_w[b, i]
        target[b] = best
        sum_rate[b] = s
        tx_power[b] = p
    return satisfied, target, sum_rate, tx_power


REWARD_PAPER, REWARD_SHAPED, REWARD_EE = 0, 1, 2


@njit(**_JIT)
def reward_kernel(energy_j, prev_energy_j, satisfied, sum_rate, variant, c, hover_j, ee_scale):
    """``world.reward.reward_of``: (reward, term 1, term 2, satisfied count) per row; the
    terms are (increased, deficit), (energy, satisfaction) or (bits per J, satisfaction)."""
    b_count, k = satisfied.shape
    r = np.empty(b_count)
    t1 = np.empty(b_count)
    t2 = np.empty(b_count)
    n_sat = np.empty(b_count)
    for b in range(b_count):
        n = 0
        for i in range(k):
            n += satisfied[b, i]
        ns = np.float64(n)
        n_sat[b] = ns
        e = energy_j[b]
        if variant == REWARD_PAPER:
            increased = e > prev_energy_j[b] * (1 + 1e-9) + 1e-12
            deficit = ns - k
            if ns == k:
                r[b] = -e if increased else e
            else:
                r[b] = c * deficit * e if increased else deficit * e
            t1[b] = 1.0 if increased else 0.0
            t2[b] = deficit
        elif variant == REWARD_SHAPED:
            t1[b] = -e / hover_j
            t2[b] = -c * (k - ns) / k
            r[b] = t1[b] + t2[b]
        else:
            t1[b] = sum_rate[b] / e
            t2[b] = -c * (k - ns) / k
            r[b] = t1[b] / ee_scale + t2[b]
    return r, t1, t2, n_sat


@njit(**_JIT)
def observe_kernel(phase_index, uav_xy, user_xy, power_w, offset, scale):
    """``world.observation.observe`` without feedback: (B, D) float32 in [0, 1]."""
    b_count = uav_xy.shape[0]
    n, k = phase_index.shape[1], user_xy.shape[1]
    d = offset.shape[0]
    out = np.empty((b_count, d), dtype=np.float32)
    for b in range(b_count):
        j = 0
        for i in range(n):
            out[b, j] = min(max((np.float64(phase_index[b, i]) - offset[j]) / scale[j], 0.0),
                            1.0)
            j += 1
        for a in range(2):
            out[b, j] = min(max((uav_xy[b, a] - offset[j]) / scale[j], 0.0), 1.0)
            j += 1
        for u in range(k):
            for a in range(2):
                out[b, j] = min(max((user_xy[b, u, a] - offset[j]) / scale[j], 0.0), 1.0)
                j += 1
        for u in range(k):
            out[b, j] = min(max((power_w[b, u] - offset[j]) / scale[j], 0.0), 1.0)
            j += 1
    return out


@njit(**_JIT)
def action_kernel(uav_xy, move_m, move_index, area_min, area_max, slot_s, mobile,
                  phase_index, phase_wrap, phase_delta, controlled, user_prev, user_new,
                  need_moved):
    """The action part of ``world.transition.step_world``: the UAV move (kept in the
    area), its speed and velocity, the RIS phases (wrapped deltas) and the metres both
    ends of each UAV-user link moved, (K, B) (for correlated shadowing)."""
    b_count = uav_xy.shape[0]
    new_uav = np.empty((b_count, 2))
    speed = np.zeros(b_count)
    velocity = np.zeros((b_count, 2))
    for b in range(b_count):
        if mobile:
            m0, m1 = move_m[move_index[b], 0], move_m[move_index[b], 1]
            x = min(max(uav_xy[b, 0] + m0, area_min[0]), area_max[0])
            y = min(max(uav_xy[b, 1] + m1, area_min[1]), area_max[1])
            d0, d1 = x - uav_xy[b, 0], y - uav_xy[b, 1]
            new_uav[b, 0], new_uav[b, 1] = x, y
            speed[b] = np.sqrt(d0 * d0 + d1 * d1) / slot_s
            velocity[b, 0], velocity[b, 1] = d0 / slot_s, d1 / slot_s
        else:
            new_uav[b, 0], new_uav[b, 1] = uav_xy[b, 0], uav_xy[b, 1]
    if controlled:
        phases = np.empty_like(phase_index)
        for b in range(b_count):
            for i in range(phase_index.shape[1]):
                phases[b, i] = phase_wrap[phase_index[b, i] + phase_delta[b, i]]
    else:
        phases = phase_index
    k = user_new.shape[1]
    moved_t = np.empty((k if need_moved else 0, b_count))
    if need_moved:
        for b in range(b_count):
            d0, d1 = new_uav[b, 0] - uav_xy[b, 0], new_uav[b, 1] - uav_xy[b, 1]
            d_uav = np.sqrt(d0 * d0 + d1 * d1)
            for u in range(k):
                e0 = user_new[b, u, 0] - user_prev[b, u, 0]
                e1 = user_new[b, u, 1] - user_prev[b, u, 1]
                moved_t[u, b] = np.sqrt(e0 * e0 + e1 * e1) + d_uav
    return new_uav, speed, velocity, phases, moved_t


@njit(**_JIT)
def shadow_kernel(prev_t, innovation, moved_t, decorrelation_m):
    """``physics.shadowing.correlated_shadow`` (d_corr > 0): one AR(1) step, (K, B)."""
    out = np.empty(innovation.shape)
    for u in range(innovation.shape[0]):
        for b in range(innovation.shape[1]):
            rho = np.exp(-moved_t[u, b] / decorrelation_m)
            out[u, b] = rho * prev_t[u, b] + np.sqrt(1.0 - rho * rho) * innovation[u, b]
    return out
