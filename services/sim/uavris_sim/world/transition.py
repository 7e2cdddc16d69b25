"""The reset and step transitions of B worlds (paper Sec. II, Algorithm 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import kernels
from ..physics import links, mobility, noma
from ..physics.rng import BatchRng, uniform_from_words
from .channels import Channels, _channels, _polar_t, draw_channels
from .observation import observe
from .moves import toward_user_target
from .params import WorldParams
from .power import (_apply_power_deltas, _apply_power_split, _apply_power_transfers,
                    _initial_power)
from .rates import _aligned_phase_index, _rates, combined, combined_t
from .reward import reward_of, slot_energy
from .state import SlotOutcome, WorldState


def _evaluate(ch: Channels, uav_xy, user_xy, phase_index, power_w, clusters, fixed_strong,
              target_user, params: WorldParams, moved_speed_mps, prev_speed_mps,
              velocity_mps, prev_velocity_mps):
    """Non-agent phases, rates, energy and the info of a slot; no reward yet.

    Returns (phase_index, target_user, info).
    """
    mode = params.scenario.ris.mode
    if mode == "aligned":
        phase_index = _aligned_phase_index(ch, target_user, params)
    if kernels.is_compiled():
        nb = kernels.compiled
        rates = nb.rates_t(nb.combined_t(ch.t, phase_index, params), power_w, clusters,
                           fixed_strong, params)
    else:
        rates = _rates(combined_t(ch, phase_index, params), power_w, clusters, fixed_strong,
                       params)
    if kernels.is_compiled():
        power, energy_j = kernels.compiled.slot_energy(
            moved_speed_mps, prev_speed_mps, params, velocity_mps, prev_velocity_mps)
    else:
        power, energy_j = slot_energy(moved_speed_mps, prev_speed_mps, params, velocity_mps,
                                      prev_velocity_mps)
    rate = rates.rate_bps
    if kernels.is_compiled():
        satisfied, target, sum_rate, tx_power = kernels.compiled.summary(
            rate, params.rate_min_bps, power_w)
    else:
        satisfied = rate >= params.rate_min_bps
        # The aligned reference serves the user with the least rate margin next.
        target = np.argmin(rate / params.rate_min_bps, axis=1)
        sum_rate, tx_power = rate.sum(axis=1), power_w.sum(axis=1)
    b = uav_xy.shape[0]
    uav3 = np.empty((b, 3))
    uav3[:, :2] = uav_xy
    uav3[:, 2] = params.altitude_m
    info = {
        "propulsion_power_w": power,
        "energy_j": energy_j,
        "rates_bps": rate,
        "sum_rate_bps": sum_rate,
        "rate_min_bps": np.full(b, params.rate_min_bps),
        "satisfied": satisfied,
        "uav_position_m": uav3,
        "user_positions_m": user_xy.copy(),
        "tx_power_w": tx_power,
        "los_uav_user": ch.los_uav_user,
        "los_uav_ris": ch.los_uav_ris,
        "los_ris_user": ch.los_ris_user,
    }
    if params.is_noma:
        info["decoding_order"] = rates.strong_index
        info["sic_ok"] = rates.sic_ok
    return phase_index, target, info


def _shadow_state(ch: Channels, b: int) -> np.ndarray:
    """(B, K) shadowing of these channels for the state, (B, 0) without shadowing."""
    if ch.shadow_t is None:
        return np.zeros((b, 0))
    return np.ascontiguousarray(ch.shadow_t.T)


def _strong_state(info: dict, clusters: np.ndarray) -> np.ndarray:
    """(B, L) int64 SIC member of each cluster this slot; (B, 0) for OMA."""
    if "decoding_order" in info:
        return np.asarray(info["decoding_order"], dtype=np.int64)
    return np.zeros(clusters.shape[:2], dtype=np.int64)


def reset_world(params: WorldParams, rng: BatchRng) -> tuple[WorldState, SlotOutcome]:
    """Fresh episodes in every row (Algorithm 1: random UAV point, random phases)."""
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
        ch = draw_channels(uav_xy, user_xy, params, rng)
        gain = np.sum(np.abs(combined(ch, phase_index, params)) ** 2, axis=2)
        clusters = noma.pair_strong_weak(gain).astype(np.int64)
        shadow = None if ch.shadow_t is None else ch.shadow_t.T
    fixed_strong = np.zeros((b, l_count), dtype=np.int64)
    power_w = _initial_power(b, clusters, params)
    zero = np.zeros(b)
    # the same places as the pairing draw: correlated shadowing carries over unchanged
    ch = draw_channels(uav_xy, user_xy, params, rng, shadow_normal=shadow)
    target0 = np.zeros(b, dtype=np.int64)
    phase_index, target, info = _evaluate(ch, uav_xy, user_xy, phase_index, power_w, clusters,
                                          fixed_strong, target0, params, zero, zero,
                                          np.zeros((b, 2)), np.zeros((b, 2)))
    reward, terms = reward_of(
        info["energy_j"], np.full(b, params.hover_energy_j), info["satisfied"],
        info["rates_bps"], params
    )
    info["reward_terms"] = terms
    state = WorldState(
        uav_xy_m=uav_xy,
        uav_speed_mps=np.zeros(b),
        user_xy_m=user_xy,
        user_heading_rad=heading,
        user_speed_mps=speed,
        phase_index=phase_index,
        power_w=power_w,
        prev_energy_j=info["energy_j"],
        slot=np.zeros(b, dtype=np.int64),
        clusters=clusters,
        fixed_strong=fixed_strong,
        target_user=target,
        shadow_normal=_shadow_state(ch, b),
        uav_velocity_mps=np.zeros((b, 2)),
        last_rate_bps=info["rates_bps"].copy(),
        last_strong_index=_strong_state(info, clusters),
    )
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


def prepare_step(state: WorldState, params: WorldParams, rng: BatchRng,
                 ris_links: bool = True, walk: bool = True) -> StepPrep:
    """The action-independent part of ``step_world(state, ...)``; advances ``rng`` as the
    step would. ``ris_links``: also draw the RIS->user links (they depend on the users
    only); the step then computes the UAV's links alone (the same numbers; worth it when
    this runs while the agent acts, not when the step calls it: two passes over the links
    cost more numpy calls than one). ``walk=False``: leave the users' move to the step
    (user_xy_m and user_heading_rad None; the compiled slot walks them in its call)."""
    s = params.scenario
    plan = params.plan
    sizes, columns, cols, n_normal, _ = plan.step_draws
    # Every random number of the slot in one hash pass (same streams as separate draws).
    fast = kernels.is_compiled()
    if fast:
        words, polar = kernels.compiled.fused_draw(rng, plan.step_draws,
                                                   plan.links.scatter_sizes)
    else:
        words = rng.words_t(sizes, columns)  # (words, B): each draw a block of rows
    random_phase = None
    if s.ris.mode == "random":  # fresh random phases (the 'random' baseline)
        u = uniform_from_words(words[cols["phases"]])
        random_phase = np.ascontiguousarray(
            np.floor(u * s.ris.phase_levels).astype(np.int64).T)
    if not fast:
        polar = _polar_t(words, n_normal, plan.links.scatter_sizes)
    if params.trace is not None:
        t_next = (state.slot + 1) * params.slot_s
        user_xy = np.broadcast_to(params.trace.positions_at(float(t_next[0])),
                                  state.user_xy_m.shape).copy()
        heading = state.user_heading_rad
    elif not walk:
        user_xy = heading = None
    elif fast:
        user_xy, heading = kernels.compiled.walk(
            state.user_xy_m, state.user_heading_rad, state.user_speed_mps, params.slot_s,
            s.users.turn_std_rad, params.user_min_m, params.user_max_m, polar[0][cols["walk"]])
    else:
        user_xy, heading = mobility.walk_unchecked(
            state.user_xy_m, state.user_heading_rad, state.user_speed_mps, params.slot_s,
            s.users.turn_std_rad, params.user_min_m, params.user_max_m,
            polar[0][cols["walk"]].T,
        )
    ris_user = None
    if ris_links and params.has_ris:
        draw_ris_user_t = (kernels.compiled.draw_ris_user_t if kernels.is_compiled()
                           else links.draw_ris_user_t)
        ris_user = draw_ris_user_t(plan.links,
                                         np.ascontiguousarray(user_xy.transpose(2, 1, 0)),
                                         polar[1][-1])  # the RIS-user scatter: the last draw
    return StepPrep(state, words, polar, random_phase, user_xy, heading, ris_user)


def step_world(
    state: WorldState, actions: np.ndarray, params: WorldParams, rng: BatchRng,
    prep: StepPrep | None = None,
) -> tuple[WorldState, SlotOutcome]:
    """One slot of every row. ``prep``: :func:`prepare_step` of this ``state``, drawn
    ahead (then ``rng`` is not used), or None to draw it here."""
    s = params.scenario
    plan = params.plan
    b = state.uav_xy_m.shape[0]
    a = params.actions.validate(actions, b)  # before any draw: a bad action draws nothing
    lay = params.actions
    fused = kernels.is_compiled() and kernels.compiled.slot.covers(params)
    if prep is None:  # (the compiled slot walks the users in its own call)
        prep = prepare_step(state, params, rng, ris_links=False, walk=not fused)
    elif prep.state is not state:
        raise ValueError("prep was prepared from another state")

    fast = kernels.is_compiled()
    need_moved = bool(state.shadow_normal.size and s.channel.shadowing_decorrelation_m > 0)
    toward_user = s.uav.mobility == "mobile" and lay.move_action == "toward_user"
    target = (toward_user_target(state.uav_xy_m, state.user_xy_m, a[:, 0], params.move_step_m)
              if toward_user else None)
    if fused:  # the rest of the slot in one call
        if toward_user:  # one move per world; else the compass by the move branch
            return kernels.compiled.slot.step(state, a, params, prep, target - state.uav_xy_m,
                                              np.arange(b))
        return kernels.compiled.slot.step(state, a, params, prep)
    if fast:  # steps 1 and 3's distances in one compiled call (the same numbers)
        # the kernel looks moves up in a table: the compass, or one row per world
        move_m, move_index = ((target - state.uav_xy_m, np.arange(b)) if toward_user
                              else (plan.move_m, a[:, 0]))
        new_uav, speed, velocity, phase_index, moved_t = kernels.compiled.apply_action(
            state, a, params, prep.user_xy_m, need_moved, move_m, move_index)
        if s.ris.mode == "random":
            phase_index = prep.random_phase_index
    else:
        # 1. UAV move (eq. 21d keeps it in the area); the speed is what was flown.
        if s.uav.mobility == "mobile":
            if not toward_user:
                target = state.uav_xy_m + plan.move_m[a[:, 0]]
            new_uav = np.minimum(np.maximum(target, params.area_min_m), params.area_max_m)
            moved = new_uav - state.uav_xy_m
            speed = np.sqrt((moved * moved).sum(axis=1)) / params.slot_s
            velocity = moved / params.slot_s
        else:
            new_uav = state.uav_xy_m.copy()
            speed = np.zeros(b)
            velocity = np.zeros((b, 2))

        # RIS phases: agent deltas, or fresh random phases (the 'random' baseline).
        phase_index = state.phase_index
        if s.ris.mode == "controlled":
            # theta_n + delta in [-1, levels]: wrap by a table (same as mod, cheaper for ints)
            phase_index = plan.phase_wrap.take(phase_index + a[:, lay.phase_slice])
        elif s.ris.mode == "random":
            phase_index = prep.random_phase_index

    power_w = state.power_w
    if s.access.power_allocation == "agent":
        if lay.power_action == "transfer":
            power_w = _apply_power_transfers(power_w, a[:, lay.power_slice] - 1, state.clusters,
                                             state.last_strong_index, params)
        elif lay.power_action == "split":
            power_w = _apply_power_split(a[:, lay.power_slice], state.clusters,
                                         state.last_strong_index, params)
        elif kernels.is_compiled():
            power_w = kernels.compiled.apply_power_deltas(power_w, a[:, lay.power_slice] - 1,
                                                          params)
        else:
            power_w = _apply_power_deltas(power_w, a[:, lay.power_slice] - 1, params)

    # 2. Users move (in the prep); 3. channels at the new positions.
    slot = state.slot + 1
    user_xy, heading = prep.user_xy_m, prep.user_heading_rad
    if not fast:
        moved_t = None
    if need_moved and not fast:
        # metres both ends of each UAV-user link moved (i.i.d. shadowing needs none)
        d_user = user_xy - state.user_xy_m
        d_uav = new_uav - state.uav_xy_m
        moved_t = (np.sqrt((d_user * d_user).sum(axis=2))
                   + np.sqrt((d_uav * d_uav).sum(axis=1))[:, None]).T
    ch = _channels(new_uav, user_xy, params, prep.words, plan.step_draws, prep.polar,
                   prep.ris_user, shadow_prev_t=None if moved_t is None else state.shadow_normal.T,
                   moved_t=moved_t)

    # 4-5. Rates, energy, reward.
    phase_index, target, info = _evaluate(
        ch, new_uav, user_xy, phase_index, power_w, state.clusters, state.fixed_strong,
        state.target_user, params, speed, state.uav_speed_mps, velocity, state.uav_velocity_mps,
    )
    if kernels.is_compiled():
        reward, terms = kernels.compiled.reward_of(info["energy_j"], state.prev_energy_j,
                                                   info["satisfied"], info["sum_rate_bps"],
                                                   params)
    else:
        reward, terms = reward_of(info["energy_j"], state.prev_energy_j, info["satisfied"],
                                  info["rates_bps"], params)
    info["reward_terms"] = terms
    new_state = WorldState(
        uav_xy_m=new_uav,
        uav_speed_mps=speed,
        user_xy_m=user_xy,
        user_heading_rad=heading,
        user_speed_mps=state.user_speed_mps,
        phase_index=phase_index,
        power_w=power_w,
        prev_energy_j=info["energy_j"],
        slot=slot,
        clusters=state.clusters,
        fixed_strong=state.fixed_strong,
        target_user=target,
        shadow_normal=_shadow_state(ch, b),
        uav_velocity_mps=velocity,
        last_rate_bps=info["rates_bps"].copy(),
        last_strong_index=_strong_state(info, state.clusters),
    )
    truncated = slot >= s.episode.length_slots
    obs = (kernels.compiled.observe(new_state, params) if kernels.is_compiled()
           else observe(new_state, params))
    return new_state, SlotOutcome(obs, reward, truncated, info)
