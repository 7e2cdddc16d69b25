"""The reset and step transitions of B worlds (paper Sec. II, Algorithm 1).

The public entry points (:func:`reset_world`, :func:`prepare_step`, :func:`step_world`,
:func:`draw_channels`) ask :mod:`.seam` once which implementation runs: the compiled one
(:mod:`uavris_sim.kernels.step`, with the same signatures) while the numba backend is
active, else the reference below, written once against the primitives of :mod:`.ops`
(the ``*_with`` functions, which the compiled path also runs where its one-call slot does
not cover a scenario).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics import links, mobility, noma
from ..physics.rng import BatchRng, uniform_from_words
from . import seam
from .channels import Channels, _channels, draw_channels_with
from .moves import toward_user_target
from .observation import observe
from .ops import REFERENCE, Ops
from .params import WorldParams
from .power import _apply_power_split, _apply_power_transfers, _initial_power
from .rates import _aligned_phase_index, combined
from .reward import reward_of
from .state import SlotOutcome, WorldState, slot_info, world_state


def _evaluate(ops: Ops, ch: Channels, uav_xy, user_xy, phase_index, power_w, clusters,
              fixed_strong, target_user, params: WorldParams, moved_speed_mps,
              prev_speed_mps, velocity_mps, prev_velocity_mps):
    """Non-agent phases, rates, energy and the info of a slot; no reward yet.

    Returns (phase_index, target_user, info).
    """
    mode = params.scenario.ris.mode
    if mode == "aligned":
        phase_index = _aligned_phase_index(ch, target_user, params)
    rates = ops.rates(ch, phase_index, power_w, clusters, fixed_strong, params)
    power, energy_j = ops.slot_energy(moved_speed_mps, prev_speed_mps, params, velocity_mps,
                                      prev_velocity_mps)
    rate = rates.rate_bps
    satisfied, target, sum_rate, tx_power = ops.summary(rate, params.rate_min_bps, power_w)
    b = uav_xy.shape[0]
    uav3 = np.empty((b, 3))
    uav3[:, :2] = uav_xy
    uav3[:, 2] = params.altitude_m
    info = slot_info(
        propulsion_power_w=power, energy_j=energy_j, rates_bps=rate, sum_rate_bps=sum_rate,
        rate_min_bps=np.full(b, params.rate_min_bps), satisfied=satisfied,
        uav_position_m=uav3, user_positions_m=user_xy, tx_power_w=tx_power,
        los_uav_user=ch.los_uav_user, los_uav_ris=ch.los_uav_ris,
        los_ris_user=ch.los_ris_user,
        decoding_order=rates.strong_index if params.is_noma else None,
        sic_ok=rates.sic_ok if params.is_noma else None)
    return phase_index, target, info


def reset_world(params: WorldParams, rng: BatchRng) -> tuple[WorldState, SlotOutcome]:
    """Fresh episodes in every row (Algorithm 1: random UAV point, random phases)."""
    fast = seam.compiled()
    if fast is not None:
        return fast.reset_world(params, rng)
    return reset_with(REFERENCE, params, rng)


def prepare_step(state: WorldState, params: WorldParams, rng: BatchRng,
                 ris_links: bool = True, walk: bool = True) -> "StepPrep":
    """The action-independent part of ``step_world(state, ...)``; advances ``rng`` as the
    step would. ``ris_links``: also draw the RIS->user links (they depend on the users
    only); the step then computes the UAV's links alone (the same numbers; worth it when
    this runs while the agent acts, not when the step calls it: two passes over the links
    cost more numpy calls than one). ``walk=False``: leave the users' move to the step
    (user_xy_m and user_heading_rad None; the compiled slot walks them in its call)."""
    fast = seam.compiled()
    if fast is not None:
        return fast.prepare_step(state, params, rng, ris_links, walk)
    return prepare_with(REFERENCE, state, params, rng, ris_links, walk)


def step_world(
    state: WorldState, actions: np.ndarray, params: WorldParams, rng: BatchRng,
    prep: "StepPrep | None" = None,
) -> tuple[WorldState, SlotOutcome]:
    """One slot of every row. ``prep``: :func:`prepare_step` of this ``state``, drawn
    ahead (then ``rng`` is not used), or None to draw it here."""
    fast = seam.compiled()
    if fast is not None:
        return fast.step_world(state, actions, params, rng, prep)
    return step_with(REFERENCE, state, actions, params, rng, prep)


def draw_channels(uav_xy_m, user_xy_m, params: WorldParams, rng: BatchRng,
                  shadow_normal=None, moved_m=None) -> Channels:
    """Eqs. (1)-(4) for the direct link, C0 d^-alpha RIS links (Table II).

    Draws, in this order: the 3GPP LoS uniforms (3gpp mode), the shadowing
    normals (UMi-AV with shadow fading), the CN(0, 1) scatter of the direct, the
    UAV-RIS (finite K only) and the RIS-user links. See :mod:`.physics.links`.
    shadow_normal: (B, K) standardised shadowing to continue (e.g. a state's
    ``shadow_normal``), or None for a fresh one; moved_m: (B, K) metres the link ends
    moved since (default 0: the same places, so the same shadowing when it is correlated).
    """
    fast = seam.compiled()
    if fast is not None:
        return fast.draw_channels(uav_xy_m, user_xy_m, params, rng, shadow_normal, moved_m)
    return draw_channels_with(REFERENCE, uav_xy_m, user_xy_m, params, rng, shadow_normal,
                              moved_m)


def reset_with(ops: Ops, params: WorldParams, rng: BatchRng, uav_xy_m=None,
               user_xy_m=None) -> tuple[WorldState, SlotOutcome]:
    """:func:`reset_world` on the primitives ``ops``. ``uav_xy_m`` (B, 2) / ``user_xy_m``
    (B, K, 2; NaN rows: not given) put the UAV and users where a live system observed
    them (``world.shadow.shadow_reset``) instead of the drawn start; the draws are the
    same either way."""
    s = params.scenario
    b = rng.batch_size
    k, n = params.num_users, params.num_elements
    span = params.area_max_m - params.area_min_m
    if s.uav.start == "random":
        uav_xy = params.area_min_m + rng.uniform((b, 2)) * span
    else:
        uav_xy = np.broadcast_to(params.area_min_m + span / 2, (b, 2)).copy()
    if params.trace is not None:
        user_xy = np.broadcast_to(params.trace.positions_at(0.0), (b, k, 2)).copy()
    else:
        user_xy = mobility.start_unchecked(rng.uniform((b, k, 2)), params.user_min_m,
                                          params.user_max_m)
    if uav_xy_m is not None:
        uav_xy = uav_xy_m
    if user_xy_m is not None:
        user_xy = np.where(np.isfinite(user_xy_m).all(axis=2)[:, :, None], user_xy_m, user_xy)
    heading = 2 * np.pi * rng.uniform((b, k))
    speed = s.users.speed_mps * (0.5 + rng.uniform((b, k)))
    if params.has_ris:
        phase_index = np.floor(rng.uniform((b, n)) * s.ris.phase_levels).astype(np.int64)
    else:
        phase_index = np.zeros((b, 0), dtype=np.int64)
    l_count = max(params.num_clusters, 0)
    clusters = np.zeros((b, l_count, 2), dtype=np.int64)
    shadow = None
    if params.is_noma:
        # Pair by the combined channel gain at reset: strongest with weakest.
        ch = draw_channels_with(ops, uav_xy, user_xy, params, rng)
        gain = np.sum(np.abs(combined(ch, phase_index, params)) ** 2, axis=2)
        clusters = noma.pair_strong_weak(gain).astype(np.int64)
        shadow = None if ch.shadow_t is None else ch.shadow_t.T
    fixed_strong = np.zeros((b, l_count), dtype=np.int64)
    power_w = _initial_power(b, clusters, params)
    zero = np.zeros(b)
    # the same places as the pairing draw: correlated shadowing carries over unchanged
    ch = draw_channels_with(ops, uav_xy, user_xy, params, rng, shadow_normal=shadow)
    target0 = np.zeros(b, dtype=np.int64)
    phase_index, target, info = _evaluate(ops, ch, uav_xy, user_xy, phase_index, power_w,
                                          clusters, fixed_strong, target0, params, zero, zero,
                                          np.zeros((b, 2)), np.zeros((b, 2)))
    # the reward terms and observation of a reset by the reference on either backend
    reward, terms = reward_of(
        info["energy_j"], np.full(b, params.hover_energy_j), info["satisfied"],
        info["rates_bps"], params
    )
    info["reward_terms"] = terms
    state = world_state(
        uav_xy_m=uav_xy, uav_speed_mps=np.zeros(b), uav_velocity_mps=np.zeros((b, 2)),
        user_xy_m=user_xy, user_heading_rad=heading, user_speed_mps=speed,
        phase_index=phase_index, power_w=power_w, energy_j=info["energy_j"],
        slot=np.zeros(b, dtype=np.int64), clusters=clusters, fixed_strong=fixed_strong,
        target_user=target, shadow_t=ch.shadow_t, rate_bps=info["rates_bps"],
        strong_index=info.get("decoding_order"))
    return state, SlotOutcome(observe(state, params), np.zeros(b), np.zeros(b, dtype=bool), info)


@dataclass(frozen=True, eq=False)
class StepPrep:
    """The part of the next slot that no action can change, drawn ahead of the action.

    Every random number of the slot (one fused draw), the users' move, the RIS->user
    links at the new positions and, for the 'random' RIS baseline, the fresh phases.
    :func:`step_world` with a prep gives the
    same numbers as without one: the RNG is counter based, so drawing earlier draws the
    same words. The simulator node computes it while the agent thinks.
    """

    state: WorldState  # the state it was prepared from
    words: np.ndarray  # (words, B) uint64, the slot's fused draw (plan.step_draws)
    polar: tuple  # _polar_t(words): normals and the scatter draws' polar form
    random_phase_index: np.ndarray | None  # (B, N) int64, 'random' RIS mode only
    user_xy_m: np.ndarray  # (B, K, 2) positions at the end of the slot
    user_heading_rad: np.ndarray  # (B, K)
    ris_user: links.RisUserLinks | None = None  # the RIS->user links at those positions


def prepare_with(ops: Ops, state: WorldState, params: WorldParams, rng: BatchRng,
                 ris_links: bool = True, walk: bool = True) -> StepPrep:
    """:func:`prepare_step` on the primitives ``ops``."""
    s = params.scenario
    plan = params.plan
    cols = plan.step_draws[2]
    # Every random number of the slot in one hash pass (same streams as separate draws).
    words, polar = ops.draw(rng, plan.step_draws, plan.links.scatter_sizes)
    random_phase = None
    if s.ris.mode == "random":  # fresh random phases (the 'random' baseline)
        u = uniform_from_words(words[cols["phases"]])
        random_phase = np.ascontiguousarray(
            np.floor(u * s.ris.phase_levels).astype(np.int64).T)
    if params.trace is not None:
        t_next = (state.slot + 1) * params.slot_s
        user_xy = np.broadcast_to(params.trace.positions_at(float(t_next[0])),
                                  state.user_xy_m.shape).copy()
        heading = state.user_heading_rad
    elif not walk:
        user_xy = heading = None
    else:
        user_xy, heading = ops.walk(
            state.user_xy_m, state.user_heading_rad, state.user_speed_mps, params.slot_s,
            s.users.turn_std_rad, params.user_min_m, params.user_max_m, polar[0][cols["walk"]])
    ris_user = None
    if ris_links and params.has_ris:
        ris_user = ops.draw_ris_user_t(plan.links,
                                       np.ascontiguousarray(user_xy.transpose(2, 1, 0)),
                                       polar[1][-1])  # the RIS-user scatter: the last draw
    return StepPrep(state, words, polar, random_phase, user_xy, heading, ris_user)


def checked_action(state: WorldState, actions: np.ndarray, params: WorldParams) -> np.ndarray:
    """The validated (B, branches) action; before any draw, so a bad action draws nothing."""
    return params.actions.validate(actions, state.uav_xy_m.shape[0])


def check_prep(state: WorldState, prep: StepPrep) -> None:
    if prep.state is not state:
        raise ValueError("prep was prepared from another state")


def move_target(state: WorldState, a: np.ndarray, params: WorldParams) -> np.ndarray | None:
    """(B, 2) the 'toward_user' move's goal (one move per world), or None for the compass
    move of the move branch."""
    if params.scenario.uav.mobility == "mobile" and params.actions.move_action == "toward_user":
        return toward_user_target(state.uav_xy_m, state.user_xy_m, a[:, 0], params.move_step_m)
    return None


def step_with(ops: Ops, state: WorldState, actions: np.ndarray, params: WorldParams,
              rng: BatchRng, prep: StepPrep | None = None) -> tuple[WorldState, SlotOutcome]:
    """:func:`step_world` on the primitives ``ops``, call by call."""
    s = params.scenario
    plan = params.plan
    a = checked_action(state, actions, params)
    lay = params.actions
    if prep is None:
        prep = prepare_with(ops, state, params, rng, ris_links=False)
    else:
        check_prep(state, prep)
    need_moved = bool(state.shadow_normal.size and s.channel.shadowing_decorrelation_m > 0)
    target = move_target(state, a, params)

    # 1. UAV move and RIS phases (with step 3's distances moved, for the shadowing).
    new_uav, speed, velocity, phase_index, moved_t = ops.apply_action(
        state, a, params, prep, target, need_moved)

    power_w = state.power_w
    if s.access.power_allocation == "agent":
        if lay.power_action == "transfer":
            power_w = _apply_power_transfers(power_w, a[:, lay.power_slice] - 1, state.clusters,
                                             state.last_strong_index, params)
        elif lay.power_action == "split":
            power_w = _apply_power_split(a[:, lay.power_slice], state.clusters,
                                         state.last_strong_index, params)
        else:
            power_w = ops.apply_power_deltas(power_w, a[:, lay.power_slice] - 1, params)

    # 2. Users move (in the prep); 3. channels at the new positions.
    slot = state.slot + 1
    user_xy, heading = prep.user_xy_m, prep.user_heading_rad
    ch = _channels(ops, new_uav, user_xy, params, prep.words, plan.step_draws, prep.polar,
                   prep.ris_user, shadow_prev_t=None if moved_t is None else state.shadow_normal.T,
                   moved_t=moved_t)

    # 4-5. Rates, energy, reward.
    phase_index, target, info = _evaluate(
        ops, ch, new_uav, user_xy, phase_index, power_w, state.clusters, state.fixed_strong,
        state.target_user, params, speed, state.uav_speed_mps, velocity, state.uav_velocity_mps,
    )
    reward, terms = ops.reward(info["energy_j"], state.prev_energy_j, info["satisfied"],
                               info["rates_bps"], info["sum_rate_bps"], params)
    info["reward_terms"] = terms
    new_state = world_state(
        uav_xy_m=new_uav, uav_speed_mps=speed, uav_velocity_mps=velocity, user_xy_m=user_xy,
        user_heading_rad=heading, user_speed_mps=state.user_speed_mps,
        phase_index=phase_index, power_w=power_w, energy_j=info["energy_j"], slot=slot,
        clusters=state.clusters, fixed_strong=state.fixed_strong, target_user=target,
        shadow_t=ch.shadow_t, rate_bps=info["rates_bps"],
        strong_index=info.get("decoding_order"))
    truncated = slot >= s.episode.length_slots
    return new_state, SlotOutcome(ops.observe(new_state, params), reward, truncated, info)
