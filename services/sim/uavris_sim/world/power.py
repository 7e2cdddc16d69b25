"""Transmit power: the initial split and the agent's power actions (eq. 21f)."""

from __future__ import annotations

import numpy as np

from .params import WorldParams


def _initial_power(b: int, clusters: np.ndarray, params: WorldParams) -> np.ndarray:
    k = params.num_users
    acc = params.scenario.access
    rows = np.arange(b)[:, None]
    if params.is_noma:
        # Each cluster gets an equal share; the weak user (clusters[..., 1], the
        # weaker at reset, pair_strong_weak) the larger part, as NOMA needs.
        if acc.power_allocation == "fixed":
            p_cluster = params.max_tx_power_w / params.num_clusters
            weak = acc.fixed_weak_power_fraction * p_cluster
            strong = p_cluster - weak
        else:  # agent-controlled: the same split in whole power steps
            units = acc.power_levels // params.num_clusters
            weak_units = int(round(acc.fixed_weak_power_fraction * units))
            weak = weak_units * params.power_step_w
            strong = (units - weak_units) * params.power_step_w
        power = np.zeros((b, k))
        power[rows, clusters[..., 0]] = strong
        power[rows, clusters[..., 1]] = weak
        return power
    if acc.power_allocation == "fixed":
        return np.full((b, k), params.max_tx_power_w / k)
    # Agent-controlled OMA: equal split in whole power steps.
    return np.full((b, k), (acc.power_levels // k) * params.power_step_w)


def _apply_power_deltas(power_w, delta, params: WorldParams):
    """Power actions in steps p~ within [0, P_max] per user and sum <= P_max (eq. 21f).

    Increases that would break the budget are undone, highest user index first,
    so the outcome is deterministic.
    """
    levels = params.scenario.access.power_levels
    units = np.rint(power_w / params.power_step_w).astype(np.int64)
    new = np.minimum(np.maximum(units + delta, 0), levels)
    increased = new > units
    excess = new.sum(axis=1) - levels
    if excess.max() > 0:
        # cumulative count of increases from the last user backwards: column i counts the
        # increases of users >= i (an integer product, cheaper than a reversed cumsum)
        k = increased.shape[1]
        undo_order = increased.astype(np.int64) @ np.tril(np.ones((k, k), dtype=np.int64))
        new = new - (increased & (undo_order <= excess[:, None]))
    return new * params.power_step_w


def _apply_power_transfers(power_w, shift, clusters, strong_index, params: WorldParams):
    """Power transfers in steps p~ inside each NOMA cluster (``access.power_action:
    transfer``): the cluster total, hence the budget, never changes.

    shift: (B, L) in {-1, 0, +1}: +1 moves one step from the cluster's strong user to its
    weak user, -1 the other way; strong = the SIC user of the last slot (``strong_index``,
    0/1 into ``clusters`` (B, L, 2)), the role the observation's feedback shows. A move
    from a user with no power left does nothing.
    """
    units = np.rint(power_w / params.power_step_w).astype(np.int64)
    rows = np.arange(units.shape[0])[:, None]
    strong = np.take_along_axis(clusters, strong_index[..., None], axis=2)[..., 0]  # (B, L)
    weak = np.take_along_axis(clusters, 1 - strong_index[..., None], axis=2)[..., 0]
    donor = np.where(shift > 0, strong, weak)
    taker = np.where(shift > 0, weak, strong)
    moved = (shift != 0) & (units[rows, donor] > 0)
    units[rows, donor] -= moved
    units[rows, taker] += moved
    return units * params.power_step_w


def _apply_power_split(weak_units, clusters, strong_index, params: WorldParams):
    """Absolute power split inside each NOMA cluster (``access.power_action: split``).

    weak_units: (B, L) in [0, U], U = power_levels // L: the steps of p~ the cluster's weak
    user gets this slot, its strong user the other U - weak_units. Weak/strong are the
    roles of the last slot (``strong_index``, as for transfers), which the observation's
    feedback shows. The cluster totals, hence the budget (eq. 21f), are fixed: L * U <=
    power_levels. The previous powers do not matter, so a choice never has to be undone.
    """
    b, n_clusters = weak_units.shape
    units_per_cluster = params.scenario.access.power_levels // n_clusters
    rows = np.arange(b)[:, None]
    strong = np.take_along_axis(clusters, strong_index[..., None], axis=2)[..., 0]  # (B, L)
    weak = np.take_along_axis(clusters, 1 - strong_index[..., None], axis=2)[..., 0]
    units = np.zeros((b, params.num_users), dtype=np.int64)
    units[rows, weak] = weak_units
    units[rows, strong] = units_per_cluster - weak_units
    return units * params.power_step_w
