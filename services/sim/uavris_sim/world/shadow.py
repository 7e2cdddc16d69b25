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
from .transition import prepare_with, step_with

__all__ = ["shadow_step"]


def _positions(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


def shadow_step(state: WorldState, actions: np.ndarray, params: WorldParams, rng: BatchRng,
                uav_xy_m, user_xy_m=None) -> tuple[WorldState, SlotOutcome]:
    """One slot of every row with the UAV at ``uav_xy_m`` (B, 2) at its end, and the
    users at ``user_xy_m`` (B, K, 2) (None: the simulator's own user mobility).

    ``actions`` are validated as for ``step_world``; their move branch is not flown
    (the vehicle flies itself), their RIS and power branches act as in a simulated slot.
    """
    b, k = state.user_xy_m.shape[:2]
    observed_uav = np.minimum(np.maximum(_positions("uav_xy_m", uav_xy_m, (b, 2)),
                                         params.area_min_m), params.area_max_m)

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
    if user_xy_m is not None:
        users = _positions("user_xy_m", user_xy_m, (b, k, 2))
        users = np.minimum(np.maximum(users, params.user_min_m), params.user_max_m)
        prep = dataclasses.replace(prep, user_xy_m=users)
    return step_with(ops, state, actions, params, rng, prep)
