"""The slot's primitives that an implementation may substitute, and the reference's.

The reset and step (:mod:`.transition`) and the channels (:mod:`.channels`) are written
once, against an :class:`Ops`; :data:`REFERENCE` holds the numpy functions, and
:mod:`uavris_sim.kernels.step` an ``Ops`` of compiled ones with the same signatures and
results (``tests/sim/test_kernels_equivalence.py``).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from ..physics import links, mobility
from ..physics.shadowing import correlated_shadow
from .channels import Channels, _polar_t
from .observation import observe
from .power import _apply_power_deltas
from .rates import RateOutcome, _rates, combined_t
from .reward import reward_of, slot_energy


class Ops(NamedTuple):
    # (rng, layout, scatter_sizes) -> (words (W, B) uint64, polar): a fused draw and its
    # polar form (_polar_t); advances rng as BatchRng.words_t
    draw: Callable
    # physics.mobility.walk_unchecked with the turn normals as (K, B) rows
    walk: Callable
    draw_ris_user_t: Callable  # physics.links.draw_ris_user_t
    draw_links_t: Callable  # physics.links.draw_links_t
    correlated_shadow: Callable  # physics.shadowing.correlated_shadow
    # (channels, phase_index, power_w, clusters, fixed_strong, params) -> RateOutcome
    rates: Callable
    slot_energy: Callable  # world.reward.slot_energy
    # (rate_bps, rate_min_bps, power_w) -> (satisfied, next aligned target, sum rate, power)
    summary: Callable
    # (energy_j, prev_energy_j, satisfied, rates_bps, sum_rate_bps, params) -> (r, terms)
    reward: Callable
    observe: Callable  # world.observation.observe
    # (state, a, params, prep, target, need_moved) -> (uav xy, speed, velocity,
    # phase_index, moved_t (K, B) or None): steps 1 and 3's distances of step_world
    apply_action: Callable
    apply_power_deltas: Callable  # world.power._apply_power_deltas


def fused_draw(rng, layout, scatter_sizes):
    """``rng.words_t`` of a layout (``plan._layout``) and the words' polar form."""
    sizes, columns, _, n_normal, _ = layout
    words = rng.words_t(sizes, columns)  # (words, B): each draw a block of rows
    return words, _polar_t(words, n_normal, scatter_sizes)


def walk(position_m, heading_rad, speed_mps, slot_s, turn_std_rad, area_min_m, area_max_m,
         normal_t):
    return mobility.walk_unchecked(position_m, heading_rad, speed_mps, slot_s, turn_std_rad,
                                   area_min_m, area_max_m, normal_t.T)


def rates(ch: Channels, phase_index, power_w, clusters, fixed_strong, params) -> RateOutcome:
    return _rates(combined_t(ch, phase_index, params), power_w, clusters, fixed_strong, params)


def summary(rate_bps, rate_min_bps, power_w):
    satisfied = rate_bps >= rate_min_bps
    # The aligned reference serves the user with the least rate margin next.
    target = np.argmin(rate_bps / rate_min_bps, axis=1)
    return satisfied, target, rate_bps.sum(axis=1), power_w.sum(axis=1)


def reward(energy_j, prev_energy_j, satisfied, rates_bps, sum_rate_bps, params):
    return reward_of(energy_j, prev_energy_j, satisfied, rates_bps, params)


def apply_action(state, a, params, prep, target, need_moved):
    """Step 1 of the slot for a validated action: the UAV's move (eq. 21d keeps it in the
    area; the speed is what was flown) and the RIS phases (agent deltas, or the fresh
    random phases of the 'random' baseline); then the metres both ends of each UAV-user
    link moved (for correlated shadowing, else None). target: (B, 2) the 'toward_user'
    move's goal, or None for the compass move of the move branch."""
    s, plan, lay = params.scenario, params.plan, params.actions
    b = state.uav_xy_m.shape[0]
    if s.uav.mobility == "mobile":
        if target is None:
            target = state.uav_xy_m + plan.move_m[a[:, 0]]
        new_uav = np.minimum(np.maximum(target, params.area_min_m), params.area_max_m)
        moved = new_uav - state.uav_xy_m
        speed = np.sqrt((moved * moved).sum(axis=1)) / params.slot_s
        velocity = moved / params.slot_s
    else:
        new_uav = state.uav_xy_m.copy()
        speed = np.zeros(b)
        velocity = np.zeros((b, 2))
    phase_index = state.phase_index
    if s.ris.mode == "controlled":
        # theta_n + delta in [-1, levels]: wrap by a table (same as mod, cheaper for ints)
        phase_index = plan.phase_wrap.take(phase_index + a[:, lay.phase_slice])
    elif s.ris.mode == "random":
        phase_index = prep.random_phase_index
    moved_t = None
    if need_moved:  # metres both ends of each UAV-user link moved
        d_user = prep.user_xy_m - state.user_xy_m
        d_uav = new_uav - state.uav_xy_m
        moved_t = (np.sqrt((d_user * d_user).sum(axis=2))
                   + np.sqrt((d_uav * d_uav).sum(axis=1))[:, None]).T
    return new_uav, speed, velocity, phase_index, moved_t


REFERENCE = Ops(
    draw=fused_draw, walk=walk, draw_ris_user_t=links.draw_ris_user_t,
    draw_links_t=links.draw_links_t, correlated_shadow=correlated_shadow, rates=rates,
    slot_energy=slot_energy, summary=summary, reward=reward, observe=observe,
    apply_action=apply_action, apply_power_deltas=_apply_power_deltas,
)
