"""The world: a batched, pure transition over B independent copies.

``reset_world`` and ``step_world`` are pure functions of (state, action,
params, rng): the environment classes are thin shells around them
(ARCHITECTURE habit 3). Everything is vectorised over the batch rows; the only
randomness comes from the ``BatchRng`` passed in, and the *number and shape*
of random draws depend on the scenario only, never on the data, so row ``i``
of a batch evolves exactly like a one-row batch with the same seed.

Order of one slot (paper Sec. II, Algorithm 1):
1. apply the action: UAV move, RIS phase deltas, power deltas (eq. 21d, 21f);
2. users move (random walk or trace);
3. draw the channels at the new positions (eqs. 1-4, 7-8);
4. ZF precoding and rates, OMA (eqs. 9-11) or NOMA with the decoding order
   (eqs. 15-21e);
5. propulsion energy of the slot (eq. 5) and the reward (eqs. 24-25).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from uavris_common.config import ScenarioConfig

from .layout import MOVE_DIRECTIONS, ActionLayout, ObservationLayout
from .physics import arrays, channel, energy, mobility, noma, oma, pathloss, radiomap, ris
from .physics.rng import BatchRng

SPEED_OF_LIGHT_MPS = 299_792_458.0

_FACING = {
    # outward normal, horizontal axis of the UPA along the facade
    "+x": (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])),
    "-x": (np.array([-1.0, 0, 0]), np.array([0, 1.0, 0])),
    "+y": (np.array([0, 1.0, 0]), np.array([1.0, 0, 0])),
    "-y": (np.array([0, -1.0, 0]), np.array([1.0, 0, 0])),
}


def _db_to_lin(db):
    return 10.0 ** (np.asarray(db, dtype=np.float64) / 10.0)


@dataclass(frozen=True)
class WorldParams:
    """Everything derived once from a ScenarioConfig (arrays, units in names)."""

    scenario: ScenarioConfig
    actions: ActionLayout
    observations: ObservationLayout
    num_users: int
    num_antennas: int
    num_elements: int
    num_clusters: int
    area_min_m: np.ndarray
    area_max_m: np.ndarray
    altitude_m: float
    move_step_m: float
    slot_s: float
    wavelength_m: float
    noise_w: float
    bandwidth_hz: float
    max_tx_power_w: float
    power_step_w: float
    rate_min_bps: float
    ris_position_m: np.ndarray
    ris_normal: np.ndarray
    ris_axis_h: np.ndarray
    ris_axis_v: np.ndarray
    buildings: radiomap.BuildingMap | None
    propulsion: energy.RotaryWingParams
    energy_variant: str
    hover_energy_j: float
    trace: mobility.TraceMobility | None

    @property
    def has_ris(self) -> bool:
        return self.scenario.ris.mode != "none"

    @property
    def is_noma(self) -> bool:
        return self.scenario.access.multiple_access == "noma"

    @classmethod
    def from_scenario(cls, scenario: ScenarioConfig) -> "WorldParams":
        s = scenario
        area_min = np.array([s.area.x_min_m, s.area.y_min_m])
        area_max = np.array([s.area.x_max_m, s.area.y_max_m])
        normal, axis_h = _FACING[s.ris.facing]
        prop_fields = {f.name for f in fields(energy.RotaryWingParams)}
        prop = energy.RotaryWingParams(
            **{k: v for k, v in s.uav.propulsion.model_dump().items() if k in prop_fields}
        )
        variant = s.uav.propulsion.model
        buildings = None
        if s.channel.mode == "radiomap":
            if s.buildings.source == "list":
                buildings = radiomap.BuildingMap.from_list(
                    [b.model_dump() for b in s.buildings.boxes]
                )
            elif s.buildings.source == "generated":
                rx, ry, _ = s.ris.position_m
                # keep the RIS facade itself free: a 20 m square in front of it
                keep_out = [(rx - 10.0, ry - 10.0, rx + 10.0, ry + 10.0)]
                buildings = radiomap.generate_buildings_itu_p1410(
                    s.area.size_m[0],
                    s.area.size_m[1],
                    s.buildings.built_up_ratio,
                    s.buildings.buildings_per_km2,
                    s.buildings.height_scale_m,
                    np.random.default_rng(s.buildings.map_seed),
                    keep_out_xy_m=keep_out,
                    max_height_m=s.buildings.max_height_m,
                    origin_m=(s.area.x_min_m, s.area.y_min_m),
                )
        trace = None
        if s.users.mobility == "trace":
            trace = mobility.TraceMobility.from_csv(s.users.trace_path)
            if trace.num_users != s.users.num_users:
                raise ValueError(
                    f"users.trace_path has {trace.num_users} users, users.num_users is "
                    f"{s.users.num_users}"
                )
        p_max = s.access.max_tx_power_w
        noise_dbm = s.channel.noise_psd_dbm_hz + 10 * np.log10(s.channel.bandwidth_per_user_hz)
        k = s.users.num_users
        return cls(
            scenario=s,
            actions=ActionLayout.for_scenario(s),
            observations=ObservationLayout.for_scenario(s),
            num_users=k,
            num_antennas=s.uav.num_antennas,
            num_elements=s.ris.num_elements,
            num_clusters=k // 2 if s.access.multiple_access == "noma" else 0,
            area_min_m=area_min,
            area_max_m=area_max,
            altitude_m=s.uav.altitude_m,
            move_step_m=s.uav.speed_mps * s.episode.slot_s,
            slot_s=s.episode.slot_s,
            wavelength_m=SPEED_OF_LIGHT_MPS / (s.channel.carrier_ghz * 1e9),
            noise_w=float(10 ** ((noise_dbm - 30.0) / 10.0)),
            bandwidth_hz=s.channel.bandwidth_per_user_hz,
            max_tx_power_w=p_max,
            power_step_w=p_max / s.access.power_levels,
            rate_min_bps=s.users.rate_min_bps,
            ris_position_m=np.asarray(s.ris.position_m, dtype=np.float64),
            ris_normal=normal,
            ris_axis_h=axis_h,
            ris_axis_v=np.array([0, 0, 1.0]),
            buildings=buildings,
            propulsion=prop,
            energy_variant=variant,
            hover_energy_j=float(energy.rotary_wing_power_w(0.0, prop, variant)) * s.episode.slot_s,
            trace=trace,
        )


@dataclass(frozen=True)
class WorldState:
    """State of B worlds. All arrays have the batch as first dimension."""

    uav_xy_m: np.ndarray  # (B, 2)
    uav_speed_mps: np.ndarray  # (B,) speed in the last slot
    user_xy_m: np.ndarray  # (B, K, 2)
    user_heading_rad: np.ndarray  # (B, K)
    user_speed_mps: np.ndarray  # (B, K)
    phase_index: np.ndarray  # (B, N) int64, theta = 2 pi index / levels
    power_w: np.ndarray  # (B, K) radiated power per beam
    prev_energy_j: np.ndarray  # (B,) E(t) of eq. (25)
    slot: np.ndarray  # (B,) int64 slots elapsed in the episode
    clusters: np.ndarray  # (B, L, 2) NOMA pairs (user indices)
    fixed_strong: np.ndarray  # (B, L) SIC user per cluster for a fixed order
    target_user: np.ndarray  # (B,) user the 'aligned' RIS serves next

    @property
    def batch_size(self) -> int:
        return int(self.uav_xy_m.shape[0])

    def take(self, rows) -> "WorldState":
        return WorldState(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name).copy() for f in fields(self)}


@dataclass(frozen=True)
class SlotOutcome:
    """What one slot produced (per row), beyond the next state."""

    observation: np.ndarray  # (B, D) float32
    reward: np.ndarray  # (B,)
    truncated: np.ndarray  # (B,) bool
    info: dict[str, np.ndarray]


# -- observation ---------------------------------------------------------------


def observe(state: WorldState, params: WorldParams) -> np.ndarray:
    span = params.area_max_m - params.area_min_m
    parts = []
    if params.observations.num_phases:
        parts.append(state.phase_index / params.scenario.ris.phase_levels)
    parts.append((state.uav_xy_m - params.area_min_m) / span)
    parts.append(((state.user_xy_m - params.area_min_m) / span).reshape(state.batch_size, -1))
    parts.append(state.power_w / params.max_tx_power_w)
    return np.clip(np.concatenate(parts, axis=1), 0.0, 1.0).astype(np.float32)


# -- channels ------------------------------------------------------------------


@dataclass(frozen=True)
class Channels:
    h_direct: np.ndarray  # (B, K, M)
    h_ris_user: np.ndarray | None  # (B, K, N)
    H_uav_ris: np.ndarray | None  # (B, N, M)
    los_uav_user: np.ndarray  # (B, K)
    los_uav_ris: np.ndarray  # (B,)
    los_ris_user: np.ndarray  # (B, K)


def _propagation_phase(distance_m: np.ndarray, wavelength_m: float) -> np.ndarray:
    return np.exp(-2j * np.pi * np.mod(distance_m / wavelength_m, 1.0)).astype(np.complex64)


def draw_channels(uav_xy_m, user_xy_m, params: WorldParams, rng: BatchRng) -> Channels:
    """Eqs. (1)-(4) for the direct link, C0 d^-alpha RIS links (Table II)."""
    s = params.scenario
    b, k = user_xy_m.shape[:2]
    h = params.altitude_m
    uav3 = np.concatenate([uav_xy_m, np.full((b, 1), h)], axis=1)  # (B,3)
    users3 = np.concatenate([user_xy_m, np.full((b, k, 1), s.users.height_m)], axis=2)  # (B,K,3)
    rel = users3 - uav3[:, None, :]
    d3d = np.linalg.norm(rel, axis=2)
    d2d = np.linalg.norm(rel[..., :2], axis=2)

    # LoS of the UAV-user links: radio map geometry or TR 36.777 eq. (2) draw.
    if params.buildings is not None:
        los_uu = ~radiomap.segments_blocked(
            np.broadcast_to(uav3[:, None, :], users3.shape), users3, params.buildings
        )
    elif s.channel.mode == "3gpp":
        los_uu = rng.uniform((b, k)) < pathloss.los_probability_umi_av(d2d, h)
    else:  # radio map without buildings: open field
        los_uu = np.ones((b, k), dtype=bool)

    if s.channel.direct_link_model == "umi_av":
        pl_db = pathloss.pathloss_umi_av_db(d3d, h, s.channel.carrier_ghz, los_uu)
        if s.channel.shadow_fading:
            pl_db = pl_db + pathloss.shadow_fading_std_db(h, los_uu) * rng.normal((b, k))
    else:
        pl_db = pathloss.pathloss_exponent_db(d3d, s.channel.ris_c0_db, s.channel.uav_user_exponent)
    # ULA along x at the UAV; a row h^H carries the conjugate response.
    cos_x = rel[..., 0] / d3d
    los_row = np.conj(arrays.ula_response(cos_x, params.num_antennas)) * _propagation_phase(
        d3d, params.wavelength_m
    )[..., None]
    k_direct = np.where(los_uu, _db_to_lin(s.channel.direct_los_rician_k_db), 0.0)
    h_direct = channel.link_channel(pl_db, los_row, k_direct, rng)

    if not params.has_ris:
        empty = np.zeros((b, k), dtype=bool)
        return Channels(h_direct, None, None, los_uu, np.zeros(b, dtype=bool), empty)

    ris3 = params.ris_position_m
    # UAV-RIS link: LoS geometry (both ends elevated), blockage adds a loss.
    rel_ur = ris3[None, :] - uav3  # UAV -> RIS
    d_ur = np.linalg.norm(rel_ur, axis=1)
    if params.buildings is not None:
        los_ur = ~radiomap.segments_blocked(uav3, np.broadcast_to(ris3, uav3.shape), params.buildings)
    else:
        los_ur = np.ones(b, dtype=bool)
    pl_ur_db = pathloss.pathloss_exponent_db(
        d_ur, s.channel.ris_c0_db, s.channel.uav_ris_exponent
    ) + np.where(los_ur, 0.0, s.channel.blocked_ris_link_loss_db)
    to_uav = -rel_ur / d_ur[:, None]  # RIS -> UAV unit vector
    a_ris_uav = arrays.upa_response(
        to_uav @ params.ris_axis_h,
        to_uav @ params.ris_axis_v,
        s.ris.num_elements_h,
        s.ris.num_elements_v,
    )
    a_uav_ris = arrays.ula_response(rel_ur[:, 0] / d_ur, params.num_antennas)
    H_los = channel.cascade_los_matrix(a_ris_uav, a_uav_ris) * _propagation_phase(
        d_ur, params.wavelength_m
    )[:, None, None]
    k_ur = np.inf if s.channel.uav_ris_rician_k_db is None else _db_to_lin(s.channel.uav_ris_rician_k_db)
    H_uav_ris = channel.link_channel(pl_ur_db[:, None, None], H_los, k_ur, rng)

    # RIS-user links: only users in front of the facade see the panel.
    rel_ru = users3 - ris3[None, None, :]
    d_ru = np.linalg.norm(rel_ru, axis=2)
    in_front = (rel_ru @ params.ris_normal) > 0
    if params.buildings is not None:
        los_ru = ~radiomap.segments_blocked(
            np.broadcast_to(ris3, users3.shape), users3, params.buildings
        )
    else:
        los_ru = np.ones((b, k), dtype=bool)
    pl_ru_db = pathloss.pathloss_exponent_db(
        d_ru, s.channel.ris_c0_db, s.channel.ris_user_exponent
    ) + np.where(los_ru, 0.0, s.channel.blocked_ris_link_loss_db)
    unit_ru = rel_ru / d_ru[..., None]
    a_ris_user = arrays.upa_response(
        unit_ru @ params.ris_axis_h,
        unit_ru @ params.ris_axis_v,
        s.ris.num_elements_h,
        s.ris.num_elements_v,
    )
    ru_row = np.conj(a_ris_user) * _propagation_phase(d_ru, params.wavelength_m)[..., None]
    k_ru = np.where(los_ru, _db_to_lin(s.channel.ris_user_rician_k_db), 0.0)
    h_ris_user = channel.link_channel(pl_ru_db, ru_row, k_ru, rng)
    h_ris_user = h_ris_user * in_front[..., None]
    return Channels(h_direct, h_ris_user, H_uav_ris, los_uu, los_ur, los_ru & in_front)


# -- rates -----------------------------------------------------------------------


def _aligned_phase_index(ch: Channels, target_user: np.ndarray, params: WorldParams) -> np.ndarray:
    """Closed-form RIS alignment (Wu & Zhang 2019) on one user per row.

    The UAV beam toward that user is MRT on its direct link; every reflected
    term is rotated onto the direct term, then quantised to the RIS levels.
    """
    rows = np.arange(ch.h_direct.shape[0])
    hd = ch.h_direct[rows, target_user]  # (B, M) row h_d^H
    norm = np.linalg.norm(hd, axis=1, keepdims=True)
    w = np.conj(hd) / np.maximum(norm, 1e-30)
    direct_term = np.sum(hd * w, axis=1)
    cascade = ch.h_ris_user[rows, target_user] * np.einsum("bnm,bm->bn", ch.H_uav_ris, w)
    theta = ris.coherent_phases(direct_term, cascade)
    return ris.quantise_phase_index(theta, params.scenario.ris.phase_levels)


def combined(ch: Channels, phase_index: np.ndarray, params: WorldParams) -> np.ndarray:
    if not params.has_ris:
        return ch.h_direct
    theta = ris.phase_from_index(phase_index, params.scenario.ris.phase_levels)
    phi = ris.reflection_coefficients(theta, params.scenario.ris.amplitude)
    return ris.combined_channel(ch.h_direct, ch.h_ris_user, ch.H_uav_ris, phi)


@dataclass(frozen=True)
class RateOutcome:
    rate_bps: np.ndarray  # (B, K)
    sinr: np.ndarray  # (B, K)
    strong_index: np.ndarray | None  # (B, L)
    sic_ok: np.ndarray | None  # (B, L)


def compute_rates(Hh, state: WorldState, params: WorldParams) -> RateOutcome:
    if params.is_noma:
        fixed = params.scenario.access.decoding_order == "fixed"
        out = noma.noma_rates_bps(
            Hh,
            state.power_w,
            state.clusters,
            params.noise_w,
            params.bandwidth_hz,
            params.rate_min_bps,
            strong_index=state.fixed_strong if fixed else None,
        )
        return RateOutcome(out.rate_bps, out.sinr, out.strong_index, out.sic_ok)
    out = oma.oma_rates_bps(Hh, state.power_w, params.noise_w, params.bandwidth_hz)
    return RateOutcome(out.rate_bps, out.sinr, None, None)


# -- energy and reward -------------------------------------------------------------


def slot_energy(speed_mps, prev_speed_mps, params: WorldParams):
    """(propulsion power W, slot energy J) per row, eq. (5) / Zeng eq. (12)."""
    power = energy.rotary_wing_power_w(speed_mps, params.propulsion, params.energy_variant)
    e = energy.slot_energy_j(
        speed_mps,
        params.slot_s,
        params.propulsion,
        params.energy_variant,
        previous_speed_mps=prev_speed_mps,
        include_acceleration=params.scenario.uav.propulsion.include_acceleration_energy,
    )
    return np.asarray(power, dtype=np.float64), np.asarray(e, dtype=np.float64)


def reward_of(energy_j, prev_energy_j, satisfied, rate_bps, params: WorldParams):
    """Eq. (25) ('paper'), the shaped variant, or the max-EE objective; plus terms."""
    cfg = params.scenario.reward
    k = params.num_users
    n_sat = satisfied.sum(axis=1).astype(np.float64)
    all_sat = n_sat == k
    c = cfg.penalty_c
    if cfg.variant == "paper":
        # Eq. (25) lists E(t+1) > E(t) and E(t+1) = E(t); a decrease is read as
        # "did not increase" (the = branch). Relative tolerance for float equality.
        increased = energy_j > prev_energy_j * (1 + 1e-9) + 1e-12
        deficit = n_sat - k
        r = np.where(
            all_sat,
            np.where(increased, -energy_j, energy_j),
            np.where(increased, c * deficit * energy_j, deficit * energy_j),
        )
        terms = {"increased": increased.astype(np.float64), "deficit": deficit}
    elif cfg.variant == "shaped":
        energy_term = -energy_j / params.hover_energy_j
        sat_term = -c * (k - n_sat) / k
        r = energy_term + sat_term
        terms = {"energy_term": energy_term, "satisfaction_term": sat_term}
    else:
        # Sum rate per joule, normalised by (K R_min) / E_hover so that 1 means
        # "every user at R_min while hovering"; the same rate penalty as 'shaped'.
        ee = rate_bps.sum(axis=1) / energy_j
        ee_norm = ee / (k * params.rate_min_bps / params.hover_energy_j)
        sat_term = -c * (k - n_sat) / k
        r = ee_norm + sat_term
        terms = {"energy_efficiency_bits_per_j": ee, "satisfaction_term": sat_term}
    terms["num_satisfied"] = n_sat
    return r.astype(np.float64), terms


# -- transitions ---------------------------------------------------------------------


def _evaluate(
    state: WorldState, params: WorldParams, rng: BatchRng, moved_speed_mps, prev_speed_mps
) -> tuple[WorldState, dict]:
    """Draw channels, set non-agent phases, compute rates, energy; no reward yet."""
    ch = draw_channels(state.uav_xy_m, state.user_xy_m, params, rng)
    mode = params.scenario.ris.mode
    phase_index = state.phase_index
    if mode == "aligned":
        phase_index = _aligned_phase_index(ch, state.target_user, params)
    Hh = combined(ch, phase_index, params)
    rates = compute_rates(Hh, replace(state, phase_index=phase_index), params)
    power_w, energy_j = slot_energy(moved_speed_mps, prev_speed_mps, params)
    satisfied = rates.rate_bps >= params.rate_min_bps
    # The aligned reference serves the user with the least rate margin next.
    target = np.argmin(rates.rate_bps / params.rate_min_bps, axis=1)
    state = replace(state, phase_index=phase_index, target_user=target)
    b = state.batch_size
    info = {
        "propulsion_power_w": power_w,
        "energy_j": energy_j,
        "rates_bps": rates.rate_bps,
        "sum_rate_bps": rates.rate_bps.sum(axis=1),
        "rate_min_bps": np.full(b, params.rate_min_bps),
        "satisfied": satisfied,
        "uav_position_m": np.concatenate(
            [state.uav_xy_m, np.full((b, 1), params.altitude_m)], axis=1
        ),
        "user_positions_m": state.user_xy_m.copy(),
        "tx_power_w": state.power_w.sum(axis=1),
        "los_uav_user": ch.los_uav_user,
        "los_uav_ris": ch.los_uav_ris,
        "los_ris_user": ch.los_ris_user,
    }
    if params.is_noma:
        info["decoding_order"] = rates.strong_index
        info["sic_ok"] = rates.sic_ok
    return state, info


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
        user_xy = params.area_min_m + rng.uniform((b, k, 2)) * span
    heading = 2 * np.pi * rng.uniform((b, k))
    speed = s.users.speed_mps * (0.5 + rng.uniform((b, k)))
    if params.has_ris:
        phase_index = np.floor(rng.uniform((b, n)) * s.ris.phase_levels).astype(np.int64)
    else:
        phase_index = np.zeros((b, 0), dtype=np.int64)
    l_count = max(params.num_clusters, 0)
    state = WorldState(
        uav_xy_m=uav_xy,
        uav_speed_mps=np.zeros(b),
        user_xy_m=user_xy,
        user_heading_rad=heading,
        user_speed_mps=speed,
        phase_index=phase_index,
        power_w=np.zeros((b, k)),
        prev_energy_j=np.full(b, params.hover_energy_j),
        slot=np.zeros(b, dtype=np.int64),
        clusters=np.zeros((b, l_count, 2), dtype=np.int64),
        fixed_strong=np.zeros((b, l_count), dtype=np.int64),
        target_user=np.zeros(b, dtype=np.int64),
    )
    if params.is_noma:
        # Pair by the combined channel gain at reset: strongest with weakest.
        ch = draw_channels(uav_xy, user_xy, params, rng)
        gain = np.sum(np.abs(combined(ch, phase_index, params)) ** 2, axis=2)
        clusters = noma.pair_strong_weak(gain)
        state = replace(state, clusters=clusters.astype(np.int64))
    state = replace(state, power_w=_initial_power(b, state.clusters, params))
    zero = np.zeros(b)
    state, info = _evaluate(state, params, rng, zero, zero)
    reward, terms = reward_of(
        info["energy_j"], state.prev_energy_j, info["satisfied"], info["rates_bps"], params
    )
    info["reward_terms"] = terms
    state = replace(state, prev_energy_j=info["energy_j"])
    return state, SlotOutcome(observe(state, params), np.zeros(b), np.zeros(b, dtype=bool), info)


def _apply_power_deltas(power_w, delta, params: WorldParams):
    """Power actions in steps p~ within [0, P_max] per user and sum <= P_max (eq. 21f).

    Increases that would break the budget are undone, highest user index first,
    so the outcome is deterministic.
    """
    levels = params.scenario.access.power_levels
    units = np.rint(power_w / params.power_step_w).astype(np.int64)
    new = np.clip(units + delta, 0, levels)
    increased = (new > units).astype(np.int64)
    excess = np.maximum(new.sum(axis=1) - levels, 0)
    # cumulative count of increases from the last user backwards
    undo_order = np.cumsum(increased[:, ::-1], axis=1)[:, ::-1]
    undo = (increased == 1) & (undo_order <= excess[:, None])
    new = new - undo
    return new * params.power_step_w


def step_world(
    state: WorldState, actions: np.ndarray, params: WorldParams, rng: BatchRng
) -> tuple[WorldState, SlotOutcome]:
    s = params.scenario
    b = state.batch_size
    a = params.actions.validate(actions, b)
    lay = params.actions

    # 1. UAV move (eq. 21d keeps it in the area); the speed is what was flown.
    if s.uav.mobility == "mobile":
        direction = MOVE_DIRECTIONS[a[:, 0]]
        target = state.uav_xy_m + direction * params.move_step_m
        new_uav = np.clip(target, params.area_min_m, params.area_max_m)
    else:
        new_uav = state.uav_xy_m
    speed = np.linalg.norm(new_uav - state.uav_xy_m, axis=1) / params.slot_s

    # RIS phases: agent deltas, or fresh random phases (the 'random' baseline).
    phase_index = state.phase_index
    if s.ris.mode == "controlled":
        delta = a[:, lay.phase_slice] - 1
        phase_index = np.mod(phase_index + delta, s.ris.phase_levels)
    elif s.ris.mode == "random":
        phase_index = np.floor(
            rng.uniform((b, params.num_elements)) * s.ris.phase_levels
        ).astype(np.int64)

    power_w = state.power_w
    if s.access.power_allocation == "agent":
        power_w = _apply_power_deltas(power_w, a[:, lay.power_slice] - 1, params)

    # 2. Users move.
    t_next = (state.slot + 1) * params.slot_s
    if params.trace is not None:
        user_xy = np.broadcast_to(params.trace.positions_at(float(t_next[0])), state.user_xy_m.shape).copy()
        heading = state.user_heading_rad
    else:
        user_xy, heading = mobility.random_walk_step(
            state.user_xy_m,
            state.user_heading_rad,
            state.user_speed_mps,
            params.slot_s,
            s.users.turn_std_rad,
            params.area_min_m,
            params.area_max_m,
            rng,
        )
    moved = replace(
        state,
        uav_xy_m=new_uav,
        uav_speed_mps=speed,
        user_xy_m=user_xy,
        user_heading_rad=heading,
        phase_index=phase_index,
        power_w=power_w,
        slot=state.slot + 1,
    )
    # 3-5. Channels, rates, energy, reward.
    moved, info = _evaluate(moved, params, rng, speed, state.uav_speed_mps)
    reward, terms = reward_of(
        info["energy_j"], state.prev_energy_j, info["satisfied"], info["rates_bps"], params
    )
    info["reward_terms"] = terms
    moved = replace(moved, prev_energy_j=info["energy_j"])
    truncated = moved.slot >= s.episode.length_slots
    return moved, SlotOutcome(observe(moved, params), reward, truncated, info)
