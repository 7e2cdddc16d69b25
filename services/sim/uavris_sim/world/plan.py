"""Per-scenario constants of the hot path: link plan, fused draw layouts, tables."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..layout import FEEDBACK_RATE_CAP, MOVE_DIRECTIONS
from ..physics import links, ris

if TYPE_CHECKING:
    from .params import WorldParams


def _db_to_lin(db):
    return 10.0 ** (np.asarray(db, dtype=np.float64) / 10.0)


def _layout(draws):
    """Columns of a fused draw: normals, then CN(0, 1) words, then uniforms.

    draws: (name, kind, size) in counter order, kind "normal" | "cn" | "uniform".
    Returns (sizes, columns, {name: slice}, n_normal, n_polar).
    """
    order = [d for kind in ("normal", "cn", "uniform") for d in draws if d[1] == kind]
    start, col = {}, 0
    for name, _, size in order:
        start[name] = col
        col += size
    n_normal = sum(size for _, kind, size in draws if kind == "normal")
    n_polar = n_normal + sum(size for _, kind, size in draws if kind == "cn")
    return (tuple(size for _, _, size in draws), tuple(start[name] for name, _, _ in draws),
            {name: slice(start[name], start[name] + size) for name, _, size in draws},
            n_normal, n_polar)


@dataclass(frozen=True, eq=False)
class StepPlan:
    """Per-scenario constants and draw layouts of reset/step (built once)."""

    links: links.LinkPlan
    channel_draws: tuple  # _layout(...) of draw_channels
    step_draws: tuple  # _layout(...) of step_world
    move_m: np.ndarray  # (5, 2) MOVE_DIRECTIONS * move step
    phi: np.ndarray | None  # (levels,) complex64 reflection coefficient per phase index
    phase_wrap: np.ndarray | None  # (levels + 2,): (index + delta + 1) -> index mod levels
    obs_offset: np.ndarray  # (D,) observation column x -> (x - offset) / scale
    obs_scale: np.ndarray

    @classmethod
    def build(cls, p: "WorldParams") -> "StepPlan":
        s = p.scenario
        ch = s.channel
        has_ris = s.ris.mode != "none"
        los_model = "radiomap" if p.buildings is not None else (
            "3gpp" if ch.mode == "3gpp" else "open")
        k_ur = np.inf if ch.uav_ris_rician_k_db is None else _db_to_lin(ch.uav_ris_rician_k_db)
        lp = links.LinkPlan.build(
            num_users=p.num_users, num_antennas=p.num_antennas, num_h=s.ris.num_elements_h,
            num_v=s.ris.num_elements_v, has_ris=has_ris, uav_height_m=p.altitude_m,
            user_height_m=s.users.height_m, ris_position_m=p.ris_position_m,
            wavelength_m=p.wavelength_m, ris_axis_h=p.ris_axis_h, ris_axis_v=p.ris_axis_v,
            ris_normal=p.ris_normal, direct_model=ch.direct_link_model,
            carrier_ghz=ch.carrier_ghz, c0_db=ch.ris_c0_db,
            uav_user_exponent=ch.uav_user_exponent, uav_ris_exponent=ch.uav_ris_exponent,
            ris_user_exponent=ch.ris_user_exponent, shadow_fading=ch.shadow_fading,
            direct_k_lin=float(_db_to_lin(ch.direct_los_rician_k_db)),
            ris_user_k_lin=float(_db_to_lin(ch.ris_user_rician_k_db)),
            uav_ris_k_lin=float(k_ur), blocked_ris_loss_db=ch.blocked_ris_link_loss_db,
            los_model=los_model, buildings=p.buildings, area_min_m=p.area_min_m,
            area_max_m=p.area_max_m,
        )
        k = p.num_users
        channel = []
        if los_model == "3gpp":
            channel.append(("los", "uniform", k))
        if lp.shadow_std_db is not None:
            channel.append(("shadow", "normal", k))
        channel += [(f"scatter{i}", "cn", n) for i, n in enumerate(lp.scatter_sizes)]
        step = []
        if s.ris.mode == "random":
            step.append(("phases", "uniform", p.num_elements))
        if p.trace is None:
            step.append(("walk", "normal", k))
        step += channel
        phi = wrap = None
        if has_ris:
            levels = s.ris.phase_levels
            idx = np.arange(levels)[None, :]
            phi = ris.reflection_coefficients(ris.phase_from_index(idx, levels), s.ris.amplitude)[0]
            wrap = np.mod(np.arange(-1, levels + 1), levels)
        lay = p.observations.slices()
        offset, scale = np.zeros(p.observations.dim), np.ones(p.observations.dim)
        scale[lay["phase"]] = s.ris.phase_levels
        for sl in (lay["uav_xy"], lay["user_xy"]):
            offset[sl] = np.resize(p.area_min_m, sl.stop - sl.start)
            scale[sl] = np.resize(p.area_max_m - p.area_min_m, sl.stop - sl.start)
        scale[lay["power"]] = p.max_tx_power_w
        if "rate" in lay:  # feedback: rate / (cap R_min); flags as they are; indices / max
            scale[lay["rate"]] = FEEDBACK_RATE_CAP * p.rate_min_bps
        if "partner" in lay:
            scale[lay["partner"]] = max(p.num_users - 1, 1)
            scale[lay["cluster"]] = max(p.num_clusters - 1, 1)
        return cls(
            links=lp, channel_draws=_layout(channel), step_draws=_layout(step),
            move_m=MOVE_DIRECTIONS * p.move_step_m, phi=phi, phase_wrap=wrap,
            obs_offset=offset, obs_scale=scale,
        )
