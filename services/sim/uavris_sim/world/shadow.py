"""A shadow slot: the UAV and the users are where a real system says they are.

A live twin (issue #27) mirrors a flying vehicle: its position comes from the vehicle
(``uavris_common.ingest``), not from the move the agent picks, and the users' from their
receivers, not from the random walk. Everything else of the slot is the simulator's
physics, unchanged: the channels at those positions (LoS, shadowing continued along
both ends' paths, RIS links), the RIS phases and powers of the action, NOMA/OMA rates,
and the propulsion energy of the motion the vehicle actually flew (eq. 5 from the
observed displacement over the slot).

:func:`shadow_step` is :func:`.transition.step_with` on the reference primitives with
two substitutions: the UAV's new position is the observed one (kept in the area, eq.
21d, like any move) and the prep's user positions are the observed ones. The slot
draws the same random numbers as a simulated slot, so fed the positions a simulated run
produced it gives that run's numbers exactly (tests/sim/test_shadow.py).

It runs the numpy reference on either backend: a live twin steps one world a slot in
real time, where the compiled path buys nothing.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..physics.rng import BatchRng
from .ops import REFERENCE
from .ops import apply_action as _simulated_apply
from .params import WorldParams
from .state import SlotOutcome, WorldState
from .transition import checked_action, prepare_with, reset_with, step_with

__all__ = ["advised_position", "shadow_reset", "shadow_step"]


def _positions(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


def _observed(params: WorldParams, b: int, k: int, uav_xy_m, user_xy_m):
    """Checked positions, the UAV kept in the area (eq. 21d, as any move); users are
    where they are (NaN rows: not seen)."""
    uav = np.minimum(np.maximum(_positions("uav_xy_m", uav_xy_m, (b, 2)),
                                params.area_min_m), params.area_max_m)
    users = None
    if user_xy_m is not None:
        users = np.asarray(user_xy_m, dtype=np.float64)
        if users.shape != (b, k, 2):
            raise ValueError(f"user_xy_m must have shape {(b, k, 2)}, got {users.shape}")
        if np.isinf(users).any():
            raise ValueError("user_xy_m must be finite (NaN marks a user not observed)")
    return uav, users


def shadow_reset(params: WorldParams, rng: BatchRng, uav_xy_m, user_xy_m=None
                 ) -> tuple[WorldState, SlotOutcome]:
    """A fresh episode in every row with the UAV and users where they were observed
    (users with NaN rows, or all with None: the simulator's drawn start)."""
    b, k = rng.batch_size, params.num_users
    uav, users = _observed(params, b, k, uav_xy_m, user_xy_m)
    return reset_with(REFERENCE, params, rng, uav, users)


def shadow_step(state: WorldState, actions: np.ndarray, params: WorldParams, rng: BatchRng,
                uav_xy_m, user_xy_m=None) -> tuple[WorldState, SlotOutcome]:
    """One slot of every row with the UAV at ``uav_xy_m`` (B, 2) at its end, and the
    users at ``user_xy_m`` (B, K, 2; a NaN row, or all with None: that user moves by
    the simulator's own mobility).

    ``actions`` are validated as for ``step_world``; their move branch is not flown
    (the vehicle flies itself), their RIS and power branches act as in a simulated slot.
    """
    b, k = state.user_xy_m.shape[:2]
    observed_uav, users = _observed(params, b, k, uav_xy_m, user_xy_m)
    actions = checked_action(state, actions, params)  # before any draw, as step_world

    def apply_observed(state, a, params, prep, target, need_moved):
        # step 1 of a simulated slot for the RIS phases; the UAV's part is the flown
        # displacement (also in a 'static' scenario: the real vehicle moves anyway)
        if params.scenario.uav.mobility == "mobile":
            return _simulated_apply(state, a, params, prep, observed_uav, need_moved)
        _, _, _, phase_index, _ = _simulated_apply(state, a, params, prep, None, False)
        moved = observed_uav - state.uav_xy_m
        speed = np.sqrt((moved * moved).sum(axis=1)) / params.slot_s
        moved_t = None
        if need_moved:
            d_user = prep.user_xy_m - state.user_xy_m
            moved_t = (np.sqrt((d_user * d_user).sum(axis=2))
                       + (speed * params.slot_s)[:, None]).T
        return observed_uav.copy(), speed, moved / params.slot_s, phase_index, moved_t

    ops = REFERENCE._replace(apply_action=apply_observed)
    prep = prepare_with(REFERENCE, state, params, rng, ris_links=False)
    if users is not None:
        seen = np.isfinite(users).all(axis=2)[:, :, None]
        prep = dataclasses.replace(prep, user_xy_m=np.where(seen, users, prep.user_xy_m))
    return step_with(ops, state, actions, params, rng, prep)


def advised_position(state: WorldState, actions: np.ndarray, params: WorldParams
                     ) -> np.ndarray:
    """(B, 3) where the action's move branch would take the UAV from ``state`` (the
    advice a live twin gives its vehicle): the compass step or the 'toward_user' goal,
    kept in the area, at the scenario's altitude; the same place for a static UAV."""
    from .transition import move_target

    a = checked_action(state, actions, params)
    xy = state.uav_xy_m
    if params.scenario.uav.mobility == "mobile":
        target = move_target(state, a, params)
        if target is None:
            target = xy + params.plan.move_m[a[:, 0]]
        xy = np.minimum(np.maximum(target, params.area_min_m), params.area_max_m)
    out = np.empty((xy.shape[0], 3))
    out[:, :2] = xy
    out[:, 2] = params.altitude_m
    return out
