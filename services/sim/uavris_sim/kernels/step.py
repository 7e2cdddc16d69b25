"""The compiled implementation of the world's entry points, with the reference's
signatures: :func:`reset_world`, :func:`prepare_step`, :func:`step_world` and
:func:`draw_channels` (``world.transition``), and the only caller of :mod:`.compiled`.

``world`` runs these while the numba backend is active (``world.seam``; this package
installs the resolver). The slot is one call of :func:`.slot_nb.act_kernel` after the
slot's draw where :func:`.slot.covers` the scenario; elsewhere it is the reference's
step (``world.transition.step_with``) on the compiled primitives of :data:`COMPILED`,
call by call. Both give the same numbers bit for bit; the reference gives them within
the tolerances of ``tests/sim/test_kernels_equivalence.py``.
"""

from __future__ import annotations

import numpy as np

from ..world import transition
from ..world.ops import Ops
from . import compiled, slot


def _rates(ch, phase_index, power_w, clusters, fixed_strong, params):
    return compiled.rates_t(compiled.combined_t(ch.t, phase_index, params), power_w, clusters,
                            fixed_strong, params)


def _reward(energy_j, prev_energy_j, satisfied, rates_bps, sum_rate_bps, params):
    return compiled.reward_of(energy_j, prev_energy_j, satisfied, sum_rate_bps, params)


def _apply_action(state, a, params, prep, target, need_moved):
    # the kernel looks moves up in a table: the compass, or one row per world
    b = state.uav_xy_m.shape[0]
    move_m, move_index = ((target - state.uav_xy_m, np.arange(b)) if target is not None
                          else (params.plan.move_m, a[:, 0]))
    new_uav, speed, velocity, phase_index, moved_t = compiled.apply_action(
        state, a, params, prep.user_xy_m, need_moved, move_m, move_index)
    if params.scenario.ris.mode == "random":
        phase_index = prep.random_phase_index
    return new_uav, speed, velocity, phase_index, moved_t


COMPILED = Ops(
    draw=compiled.fused_draw, walk=compiled.walk, draw_ris_user_t=compiled.draw_ris_user_t,
    draw_links_t=compiled.draw_links_t, correlated_shadow=compiled.correlated_shadow,
    rates=_rates, slot_energy=compiled.slot_energy, summary=compiled.summary,
    reward=_reward, observe=compiled.observe, apply_action=_apply_action,
    apply_power_deltas=compiled.apply_power_deltas,
)


def reset_world(params, rng):
    return transition.reset_with(COMPILED, params, rng)


def prepare_step(state, params, rng, ris_links: bool = True, walk: bool = True):
    return transition.prepare_with(COMPILED, state, params, rng, ris_links, walk)


def draw_channels(uav_xy_m, user_xy_m, params, rng, shadow_normal=None, moved_m=None):
    return transition.draw_channels_with(COMPILED, uav_xy_m, user_xy_m, params, rng,
                                         shadow_normal, moved_m)


def step_world(state, actions, params, rng, prep=None):
    if not slot.covers(params):
        return transition.step_with(COMPILED, state, actions, params, rng, prep)
    a = transition.checked_action(state, actions, params)
    if prep is None:  # the one-call slot walks the users in its own call
        prep = transition.prepare_with(COMPILED, state, params, rng, ris_links=False,
                                       walk=False)
    else:
        transition.check_prep(state, prep)
    target = transition.move_target(state, a, params)
    if target is not None:  # one move per world; else the compass by the move branch
        return slot.step(state, a, params, prep, target - state.uav_xy_m,
                         np.arange(a.shape[0]))
    return slot.step(state, a, params, prep)
