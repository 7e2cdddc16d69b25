"""The radio links of one slot, all at once: UAV->user k, UAV->RIS, RIS->user k.

The same physics as composing :mod:`.pathloss`, :mod:`.arrays`, :mod:`.channel` and
:mod:`.radiomap` link by link (seed eqs. (1)-(4), (7)-(8); Wu & Zhang, IEEE TWC 2019
for the RIS links), arranged so that a slot costs a few dozen whole-array operations
whatever the batch size:

- every array is laid out batch innermost, (..., B): each operation runs along rows of
  B numbers (no per-row small loops, no gathers along short axes), which is what makes
  large batches fast; :func:`draw_links` gives batch-first views of the same numbers;
- the 2K+1 links are rows of one (3, L, B) pair of segment ends, so geometry and the
  path loss are one pass each; the LoS test is one call for small batches, and for large
  ones uses the precomputed radio-map accelerators of :meth:`LinkPlan.los_maps` (the
  same booleans);
- path loss is ``a + b log10 d`` per link (the TR 36.777 UMi-AV terms or
  ``-C0 + 10 alpha log10 d``, with the NLoS branch ``max(LoS, a' + b' log10 d)``);
- every steering entry is ``exp(j 2 pi c)`` with ``c`` in cycles: ``m cos / 2`` for
  element m of a half-wavelength ULA, ``ih cos_h / 2 + iv cos_v / 2`` for the UPA and
  ``-d / lambda`` for the propagation phase. ``c`` is reduced to [-1/2, 1/2] in float64
  before the float32 sine and cosine, so the phase error is ~1e-7 rad;
- the UPA (a Kronecker product of two ULAs) and the UAV-RIS matrix ``a_RIS a_UAV^H``
  are outer products of per-axis vectors, with the path amplitude and the Rician LoS
  weight ``sqrt(K/(K+1))`` folded into one factor;
- the scattered part ``sqrt(1/(K+1)) CN(0, 1)`` comes from the polar form of the draw
  (:func:`.rng.polar_from_words`), scaled per link;
- a pure-LoS UAV-RIS link is rank one, so its matrix is returned as its two factors.

Every operation is elementwise along the batch or a gather, so a row's numbers do not
depend on the batch it is computed in (the simulator's batch-row guarantee).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import radiomap

_LN10_OVER_20 = np.log(10.0) / 20.0
# Rows per block of the channel assembly: its ~15 temporaries of (rows, ~100) stay in L2.
_ROW_BLOCK = 256
_TWO_PI_F32 = np.float32(2.0 * np.pi)
# From this many (segment, building) pairs per slot the RIS links use their fixed-end maps
# (below it the every-pair test of all links in one call is cheaper than the lookups).
_MAP_MIN_PAIRS = radiomap._FLAT_MAX_PAIRS


def rician_weights(k_factor_lin: float) -> tuple[float, float]:
    """(LoS weight sqrt(K/(K+1)), scatter weight sqrt(1/(K+1))); K = inf is pure LoS."""
    k = float(k_factor_lin)
    if np.isinf(k):
        return 1.0, 0.0
    return float(np.sqrt(k / (k + 1.0))), float(np.sqrt(1.0 / (k + 1.0)))


def axis_index(vector, name: str) -> tuple[int, float]:
    """(axis, sign) of a +-unit coordinate vector (the RIS axes and normal are)."""
    v = np.asarray(vector, dtype=np.float64)
    nz = np.flatnonzero(v)
    if v.shape != (3,) or nz.size != 1 or abs(v[nz[0]]) != 1.0:
        raise ValueError(f"{name} must be a unit coordinate vector, got {v.tolist()}")
    return int(nz[0]), float(v[nz[0]])


@dataclass(frozen=True, eq=False)
class LinkPlan:
    """Per-scenario constants of the slot's links (built once, see :meth:`build`).

    Link order: l = 0..K-1 UAV->user l, then (with a RIS) l = K UAV->RIS and
    l = K+1..2K RIS->user l-K-1. Per-link arrays have L = 2K+1 (K without RIS) entries.
    """

    num_users: int
    num_antennas: int
    num_h: int
    num_v: int
    has_ris: bool
    uav_height_m: float
    user_height_m: float
    ris_position_m: np.ndarray
    inv_wavelength_per_m: float
    # path loss (dB) = a + b log10 d; NLoS: max(that, a_nlos + b_nlos log10 d)
    pl_a: np.ndarray
    pl_b: np.ndarray
    pl_a_nlos: np.ndarray
    pl_b_nlos: np.ndarray
    shadow_std_db: tuple[float, float] | None  # UAV-user links (LoS, NLoS), or None
    w_when_los: np.ndarray  # (2, L) float32: LoS-component and scatter weights, link LoS
    w_when_nlos: np.ndarray  # (2, L) float32: the same for a blocked link
    los_model: str  # "radiomap" (buildings), "3gpp" (TR 36.777 eq. (2) draw) or "open"
    buildings: radiomap.BuildingMap | None
    los_d1_m: float
    los_p1_m: float
    uav_ris_scatter: bool  # the UAV-RIS link has a finite K (a scatter draw)
    front_axis: tuple[int, float]
    # steering slots: cycles = a_coef * unit[:, a_col] + f_coef * frac[:, f_col]
    slot_a_col: np.ndarray
    slot_a_row: np.ndarray  # the same unit-vector entries as rows axis * L + link of (3 L, B)
    slot_a_coef: np.ndarray
    slot_f_col: np.ndarray
    slot_f_coef: np.ndarray
    slot_amp_col: np.ndarray  # column of the LoS amplitude of each slot (2L = "1")
    scatter_col: np.ndarray  # column of the scatter amplitude of each scatter word (L + link)
    ends_can_meet: bool  # a RIS at a handset's or the UAV's height: distances may be 0
    z_start_m: np.ndarray | None = None  # (L,) heights of the segment ends (UAV, RIS, user)
    z_end_m: np.ndarray | None = None
    area_min_m: np.ndarray | None = None  # (2,) where the UAV and the users are (the maps' plane)
    area_max_m: np.ndarray | None = None
    _templates: dict = field(default_factory=dict, repr=False)

    @property
    def num_links(self) -> int:
        return self.pl_a.shape[0]

    @property
    def num_elements(self) -> int:
        return self.num_h * self.num_v

    @property
    def scatter_sizes(self) -> tuple[int, ...]:
        """Words per row of the scatter draws, in draw order (direct, UAV-RIS, RIS-user)."""
        k, m, n = self.num_users, self.num_antennas, self.num_elements
        if not self.has_ris:
            return (k * m,)
        return (k * m, n * m, k * n) if self.uav_ris_scatter else (k * m, k * n)

    @classmethod
    def build(cls, *, num_users, num_antennas, num_h, num_v, has_ris, uav_height_m,
              user_height_m, ris_position_m, wavelength_m, ris_axis_h, ris_axis_v,
              ris_normal, direct_model, carrier_ghz, c0_db, uav_user_exponent,
              uav_ris_exponent, ris_user_exponent, shadow_fading, direct_k_lin, ris_user_k_lin,
              uav_ris_k_lin, blocked_ris_loss_db, los_model, buildings, area_min_m=None,
              area_max_m=None) -> "LinkPlan":
        k, m, nh, nv = int(num_users), int(num_antennas), int(num_h), int(num_v)
        L = 2 * k + 1 if has_ris else k
        h = float(uav_height_m)
        log_h, f_term = np.log10(h), 20.0 * np.log10(carrier_ghz)
        a = np.empty(L)
        b = np.empty(L)
        if direct_model == "umi_av":  # TR 36.777 Table B-2 (seed eq. (1))
            a[:k], b[:k] = 30.9 + f_term, 22.25 - 0.5 * log_h
            a_n, b_n = np.full(L, 32.4 + f_term), np.full(L, 43.2 - 7.6 * log_h)
        else:
            a[:k], b[:k] = -c0_db, 10.0 * uav_user_exponent
            a_n, b_n = a.copy(), b.copy()
        if has_ris:
            a[k:], b[k], b[k + 1:] = -c0_db, 10.0 * uav_ris_exponent, 10.0 * ris_user_exponent
            # a blocked RIS link adds a fixed loss (>= 0, so the max picks it)
            a_n[k:], b_n[k:] = a[k:] + blocked_ris_loss_db, b[k:]
        if direct_model != "umi_av":
            a_n[:k], b_n[:k] = a[:k], b[:k]
        shadow = None
        if direct_model == "umi_av" and shadow_fading:
            shadow = (float(np.maximum(5.0 * np.exp(-0.01 * h), 2.0)), 8.0)
        w = np.zeros((2, 2, L))  # [LoS weight | scatter weight][link LoS | NLoS][link]
        w[:, 0, :k] = np.reshape(rician_weights(direct_k_lin), (2, 1))
        w[1, 1, :k] = 1.0  # NLoS: Rayleigh (K = 0)
        if has_ris:
            w[:, :, k] = np.reshape(rician_weights(uav_ris_k_lin), (2, 1))
            w[:, 0, k + 1:] = np.reshape(rician_weights(ris_user_k_lin), (2, 1))
            w[1, 1, k + 1:] = 1.0
        d1 = float(np.maximum(294.05 * log_h - 432.94, 18.0))
        p1 = float(233.98 * log_h - 0.95)
        # steering slots (see module doc); a_col indexes the flattened (L, 3) unit vectors
        ih_ax, ih_sign = axis_index(ris_axis_h, "ris_axis_h")
        iv_ax, iv_sign = axis_index(ris_axis_v, "ris_axis_v")
        a_col, a_coef, f_col, f_coef, amp_col = [], [], [], [], []

        def slots(link, axis, coefs, with_phase, amp):
            a_col.extend([3 * link + axis] * len(coefs))
            a_coef.extend(coefs)
            f_col.extend([link] * len(coefs))
            f_coef.extend([-1.0 if with_phase else 0.0] * len(coefs))
            amp_col.extend([link if amp else 2 * L] * len(coefs))

        half_m = [-0.5 * i for i in range(m)]  # h^H rows carry the conjugate response
        for u in range(k):
            slots(u, 0, half_m, True, True)
        if has_ris:
            # a_RIS toward the UAV uses the RIS->UAV direction, minus the UAV->RIS one
            slots(k, ih_ax, [-0.5 * ih_sign * i for i in range(nh)], False, False)
            slots(k, iv_ax, [-0.5 * iv_sign * i for i in range(nv)], False, False)
            slots(k, 0, half_m, True, True)
            for u in range(k):
                link = k + 1 + u
                slots(link, ih_ax, [-0.5 * ih_sign * i for i in range(nh)], False, False)
                slots(link, iv_ax, [-0.5 * iv_sign * i for i in range(nv)], True, True)
        n = nh * nv
        if has_ris:
            scatter = list(np.repeat(np.arange(k), m))
            if uav_ris_k_lin is not None and not np.isinf(uav_ris_k_lin):
                scatter += [k] * (n * m)
            scatter += list(np.repeat(np.arange(k + 1, 2 * k + 1), n))
        else:
            scatter = list(np.repeat(np.arange(k), m))
        return cls(
            num_users=k, num_antennas=m, num_h=nh, num_v=nv, has_ris=bool(has_ris),
            uav_height_m=h, user_height_m=float(user_height_m),
            ris_position_m=np.asarray(ris_position_m, dtype=np.float64),
            inv_wavelength_per_m=1.0 / float(wavelength_m),
            pl_a=a, pl_b=b, pl_a_nlos=a_n, pl_b_nlos=b_n, shadow_std_db=shadow,
            w_when_los=w[:, 0].astype(np.float32), w_when_nlos=w[:, 1].astype(np.float32),
            los_model=los_model, buildings=buildings, los_d1_m=d1, los_p1_m=p1,
            uav_ris_scatter=bool(has_ris and uav_ris_k_lin is not None
                                 and not np.isinf(uav_ris_k_lin)),
            front_axis=axis_index(ris_normal, "ris_normal"),
            slot_a_col=np.array(a_col, dtype=np.intp), slot_a_coef=np.array(a_coef),
            slot_a_row=np.array([(c % 3) * L + c // 3 for c in a_col], dtype=np.intp),
            slot_f_col=np.array(f_col, dtype=np.intp), slot_f_coef=np.array(f_coef),
            slot_amp_col=np.array(amp_col, dtype=np.intp),
            scatter_col=L + np.array(scatter, dtype=np.intp),
            ends_can_meet=bool(has_ris and float(ris_position_m[2]) in (float(user_height_m), h)),
            z_start_m=np.array([h] * min(k + 1, L) + [float(ris_position_m[2])] * (L - k - 1)),
            z_end_m=np.array([float(user_height_m)] * k
                             + ([float(ris_position_m[2])] + [float(user_height_m)] * k
                                if has_ris else [])),
            area_min_m=None if area_min_m is None else np.asarray(area_min_m, dtype=np.float64),
            area_max_m=None if area_max_m is None else np.asarray(area_max_m, dtype=np.float64),
        )

    def los_maps(self):
        """(UAV->user, UAV->RIS, RIS->user) radio-map accelerators (built on first use), or
        None without a radio map. The RIS is fixed and the UAV and the users move on planes
        of fixed height, so the RIS links are looked up on precomputed maps over the area,
        and the UAV-user links test only their per-cell, per-direction candidates (both
        give exactly the booleans of the segment test: :class:`.radiomap.FixedEndMap`,
        :class:`.radiomap.TwoPlaneMap`). The RIS entries are None without a RIS.
        """
        if self.los_model != "radiomap" or self.area_min_m is None:
            return None
        maps = self._templates.get("los_maps")
        if maps is None:
            bm, lo, hi = self.buildings, self.area_min_m, self.area_max_m
            uu = radiomap.TwoPlaneMap.get(bm, self.user_height_m, self.uav_height_m, lo, hi)
            ur = ru = None
            if self.has_ris:
                get = radiomap.FixedEndMap.get
                ur = get(bm, self.ris_position_m, self.uav_height_m, lo, hi, fixed_is_start=False)
                ru = get(bm, self.ris_position_m, self.user_height_m, lo, hi, fixed_is_start=True)
            maps = self._templates["los_maps"] = (uu, ur, ru)
        return maps


def _scatter_into(dst, base, block, amp):
    """dst = base + amp |z| (cos + j sin) for one scatter draw (complex64, batch innermost).

    base: the LoS part (complex64, dst's shape) or None (dst already holds it);
    block: (magnitude, cos, sin), each (n, B) float32 with n = prod(dst.shape[:-1]);
    amp: the links' scatter amplitudes (float32), broadcastable to dst.
    """
    mag, cos, sin = (x.reshape(dst.shape) for x in block)
    bm = mag * amp
    cos = cos * bm
    sin = sin * bm
    if base is None:
        dst.real += cos
        dst.imag += sin
    else:
        np.add(base.real, cos, out=dst.real)
        np.add(base.imag, sin, out=dst.imag)


class LinkChannelsT(NamedTuple):
    """The channels of a slot, batch innermost (the layout of the simulator's hot path)."""

    h_direct: np.ndarray  # (K, M, B) complex64, rows h_{U,k}^H
    h_ris_user: np.ndarray | None  # (K, N, B) complex64 (0 behind the RIS)
    H_uav_ris: np.ndarray | None  # (N, M, B) complex64; None when rank one
    los: np.ndarray  # (L, B) bool, per link (RIS-user: LoS, in front or not)
    in_front: np.ndarray | None  # (K, B) bool, user in front of the RIS
    ris_response: np.ndarray | None  # (N, B): H_uav_ris = ris_response (x) uav_factor
    uav_factor: np.ndarray | None  # (M, B)   when the UAV-RIS link is pure LoS


class LinkChannels(NamedTuple):
    h_direct: np.ndarray  # (B, K, M) complex64, rows h_{U,k}^H
    h_ris_user: np.ndarray | None  # (B, K, N) complex64, rows h_{S,k}^H (0 behind the RIS)
    H_uav_ris: np.ndarray | None  # (B, N, M) complex64; None when rank one (see below)
    los_uav_user: np.ndarray  # (B, K) bool
    los_uav_ris: np.ndarray  # (B,) bool
    los_ris_user: np.ndarray  # (B, K) bool, LoS and in front of the RIS
    ris_response: np.ndarray | None  # (B, N): H_uav_ris = ris_response (x) uav_factor when
    uav_factor: np.ndarray | None  # (B, M)   the UAV-RIS link is pure LoS, else None


def batch_first(x):
    """(..., B) -> (B, ...) view (None passes)."""
    return None if x is None else np.moveaxis(x, -1, 0)


def row_flags(plan: LinkPlan, t: LinkChannelsT):
    """(los_uav_user (B, K), los_uav_ris (B,), los_ris_user (B, K)) bool views of t's flags."""
    k = plan.num_users
    b = t.los.shape[1]
    if not plan.has_ris:
        return t.los.T, np.zeros(b, dtype=bool), np.zeros((b, k), dtype=bool)
    return t.los[:k].T, t.los[k], (t.los[k + 1 :] & t.in_front).T


def draw_links(plan: LinkPlan, uav_xy_m, user_xy_m, scatter, shadow_normal=None,
               los_uniform=None) -> LinkChannels:
    """All link channels of one slot (eqs. (1)-(4), (7)-(8)), batch first.

    uav_xy_m: (B, 2) float64, m; user_xy_m: (B, K, 2) float64, m.
    scatter: one (magnitude, cos, sin) per scatter draw, in draw order (direct, UAV-RIS
        with a finite K, RIS-user), each (B, size) float32 (sizes: plan.scatter_sizes):
        the polar form of the CN(0, 1) draws (see :func:`.rng.polar_from_words`).
    shadow_normal: (B, K) float64 N(0, 1), when the plan has shadow fading.
    los_uniform: (B, K) float64 U(0, 1), when the LoS model is "3gpp".
    The arrays are views of :func:`draw_links_t`'s (the same numbers).
    """
    t = draw_links_t(plan, np.asarray(uav_xy_m, dtype=np.float64).T,
                     np.asarray(user_xy_m, dtype=np.float64).transpose(2, 1, 0),
                     [tuple(x.T for x in blk) for blk in scatter],
                     None if shadow_normal is None else np.asarray(shadow_normal).T,
                     None if los_uniform is None else np.asarray(los_uniform).T)
    uu, ur, ru = row_flags(plan, t)
    return LinkChannels(batch_first(t.h_direct), batch_first(t.h_ris_user),
                        batch_first(t.H_uav_ris), uu, ur, ru, batch_first(t.ris_response),
                        batch_first(t.uav_factor))


class LinkRows(NamedTuple):
    """The per-link constants of a subset of a plan's links, in local row order
    (:meth:`LinkPlan.rows`): the simulator computes the RIS->user links, which no action
    changes, ahead of the UAV's links."""

    links: np.ndarray  # (n,) the plan's link indices
    num_uu: int  # rows 0..num_uu-1 are UAV->user links
    ur: int | None  # local row of the UAV->RIS link, if in the group
    ru: slice  # local rows of the RIS->user links
    z_start_m: np.ndarray
    z_end_m: np.ndarray
    pl_a: np.ndarray
    pl_b: np.ndarray
    pl_a_nlos: np.ndarray
    pl_b_nlos: np.ndarray
    w_when_los: np.ndarray  # (2, n) float32
    w_when_nlos: np.ndarray
    slot_a_row: np.ndarray  # rows of the group's (3 n, B) unit vectors
    slot_a_coef: np.ndarray
    slot_f_col: np.ndarray
    slot_f_coef: np.ndarray
    slot_amp_col: np.ndarray  # rows of the group's (2 n + 1, B) amplitudes


def _link_rows(p: LinkPlan, which: str) -> LinkRows:
    """The constants of the links "all", "uav" (UAV->user and UAV->RIS) or "ris_user"."""
    key = ("rows", which)
    rows = p._templates.get(key)
    if rows is not None:
        return rows
    k, L = p.num_users, p.num_links
    links = {"all": np.arange(L), "uav": np.arange(min(k + 1, L)),
             "ris_user": np.arange(k + 1, L)}[which]
    n = links.size
    local = np.full(L, -1)
    local[links] = np.arange(n)
    slots = np.flatnonzero(local[p.slot_f_col] >= 0)  # every slot belongs to one link
    link_of = p.slot_f_col[slots]
    axis = p.slot_a_row[slots] // L
    amp = p.slot_amp_col[slots]
    uu = int(np.sum(links < k))
    rows = LinkRows(
        links=links, num_uu=uu, ur=(int(local[k]) if p.has_ris and local[k] >= 0 else None),
        ru=slice(int(np.sum(links <= k)), n),
        z_start_m=p.z_start_m[links], z_end_m=p.z_end_m[links], pl_a=p.pl_a[links],
        pl_b=p.pl_b[links], pl_a_nlos=p.pl_a_nlos[links], pl_b_nlos=p.pl_b_nlos[links],
        w_when_los=p.w_when_los[:, links], w_when_nlos=p.w_when_nlos[:, links],
        slot_a_row=axis * n + local[link_of], slot_a_coef=p.slot_a_coef[slots],
        slot_f_col=local[link_of], slot_f_coef=p.slot_f_coef[slots],
        slot_amp_col=np.where(amp == 2 * L, 2 * n, local[np.minimum(amp, L - 1)]),
    )
    p._templates[key] = rows
    return rows


def _rows_t(p: LinkPlan, g: LinkRows, uav_xy_t, user_xy_t, shadow_t, los_uniform_t):
    """Geometry, LoS, amplitudes and steering entries of the links of ``g``.

    Returns (los (n, B) bool, in_front (K, B) bool or None, amp (2n+1, B) float32: LoS
    parts, scatter parts, 1; vec (slots, B) complex64: amplitude x steering entry).
    Elementwise along the batch and the links, so a link's numbers do not depend on the
    other links of its group.
    """
    b = (uav_xy_t if uav_xy_t is not None else user_xy_t).shape[-1]
    k, n, uu, ru = p.num_users, g.links.size, g.num_uu, g.ru
    start = np.empty((3, n, b))
    end = np.empty((3, n, b))
    start[2] = g.z_start_m[:, None]
    end[2] = g.z_end_m[:, None]
    if uu:
        start[:2, :uu] = uav_xy_t[:, None, :]
        end[:2, :uu] = user_xy_t
    ris_xy = p.ris_position_m[:2, None]
    if g.ur is not None:
        start[:2, g.ur] = uav_xy_t
        end[:2, g.ur] = ris_xy
    if ru.stop > ru.start:
        start[:2, ru] = ris_xy[:, :, None]
        end[:2, ru] = user_xy_t
    rel = end - start
    sq = rel * rel
    dist = np.sqrt(sq[0] + sq[1] + sq[2])  # (n, B)
    if p.ends_can_meet:
        np.maximum(dist, 1e-9, out=dist)  # coincident ends: finite, if meaningless, numbers
    unit = rel / dist

    if p.los_model == "radiomap":
        bm = p.buildings
        maps = p.los_maps() if b * n * bm.num_buildings > _MAP_MIN_PAIRS else None
        if maps is None:
            los = ~radiomap.blocked_rows(start.reshape(3, -1), end.reshape(3, -1),
                                         bm).reshape(n, b)
        else:  # the same booleans from the precomputed maps (LinkPlan.los_maps)
            los = np.empty((n, b), dtype=bool)
            if uu:
                los[:uu] = maps[0].blocked_rows(start[:, :uu].reshape(3, -1),
                                                end[:, :uu].reshape(3, -1)).reshape(uu, b)
            if g.ur is not None:
                los[g.ur] = maps[1].blocked_xy(uav_xy_t[0], uav_xy_t[1])
            if ru.stop > ru.start:
                los[ru] = maps[2].blocked_xy(user_xy_t[0].ravel(),
                                             user_xy_t[1].ravel()).reshape(k, b)
            np.logical_not(los, out=los)
    else:
        los = np.ones((n, b), dtype=bool)
        if p.los_model == "3gpp" and uu:  # TR 36.777 eq. (2), UAV-user links only
            d2d = np.sqrt(sq[0, :k] + sq[1, :k])
            ratio = p.los_d1_m / np.maximum(d2d, p.los_d1_m)
            far = ratio + np.exp(-d2d / p.los_p1_m) * (1.0 - ratio)
            p_los = np.where(d2d <= p.los_d1_m, 1.0, np.clip(far, 0.0, 1.0))
            los[:k] = los_uniform_t < p_los

    # large-scale loss, then the amplitudes of the LoS and scatter parts per link:
    # amp[0] = 10^(-PL/20) sqrt(K/(K+1)), amp[1] = 10^(-PL/20) sqrt(1/(K+1)), amp[2n] = 1
    log_d = np.log10(dist)
    pl = g.pl_b[:, None] * log_d
    pl += g.pl_a[:, None]
    pl_n = g.pl_b_nlos[:, None] * log_d
    pl_n += g.pl_a_nlos[:, None]
    np.maximum(pl, pl_n, out=pl_n)
    pl = np.where(los, pl, pl_n)
    if p.shadow_std_db is not None and uu:
        pl[:k] += np.where(los[:k], *p.shadow_std_db) * shadow_t
    pl *= -_LN10_OVER_20
    amp = np.empty((2 * n + 1, b), dtype=np.float32)
    amp[2 * n] = 1.0
    amp2 = amp[: 2 * n].reshape(2, n, b)
    np.multiply(np.exp(pl).astype(np.float32)[None],
                np.where(los[None], g.w_when_los[:, :, None], g.w_when_nlos[:, :, None]),
                out=amp2)
    in_front = None
    if ru.stop > ru.start:
        axis, sign = p.front_axis
        in_front = unit[axis, ru] * sign > 0.0
        amp2[:, ru] *= in_front[None]

    # steering entries exp(j 2 pi c), c in cycles (module doc), one row per slot
    frac = dist * p.inv_wavelength_per_m
    frac -= np.floor(frac)
    cyc = unit.reshape(3 * n, b).take(g.slot_a_row, axis=0)
    cyc *= g.slot_a_coef[:, None]
    cyc += frac.take(g.slot_f_col, axis=0) * g.slot_f_coef[:, None]
    cyc -= np.rint(cyc)
    ang = cyc.astype(np.float32)
    ang *= _TWO_PI_F32
    amp_slot = amp.take(g.slot_amp_col, axis=0)
    vec = np.empty(ang.shape, dtype=np.complex64)
    np.multiply(np.cos(ang), amp_slot, out=vec.real)
    np.multiply(np.sin(ang), amp_slot, out=vec.imag)
    return los, in_front, amp, vec


class RisUserLinks(NamedTuple):
    """The RIS->user links of a slot, batch innermost (:func:`draw_ris_user_t`)."""

    los: np.ndarray  # (K, B) bool
    in_front: np.ndarray  # (K, B) bool
    h_ris_user: np.ndarray  # (K, N, B) complex64 (0 behind the RIS)


def _ris_user_channels(p: LinkPlan, vec_ru, scatter_block, amp_scatter):
    """h_ris_user (K, N, B) from the RIS->user steering slots (K (nh + nv) rows)."""
    k, nh, nv = p.num_users, p.num_h, p.num_v
    b = vec_ru.shape[-1]
    ru = vec_ru.reshape(k, nh + nv, b)
    h_ru = (ru[:, :nh, None, :] * ru[:, None, nh:, :]).reshape(k, nh * nv, b)
    _scatter_into(h_ru, None, scatter_block, amp_scatter)
    return h_ru


def draw_ris_user_t(plan: LinkPlan, user_xy_t, scatter_block) -> RisUserLinks:
    """The RIS->user links alone: they depend on the users only (the RIS is fixed), so
    they can be drawn before the UAV's move is known. ``scatter_block``: the RIS-user
    scatter draw's (magnitude, cos, sin), each (K N, B) float32. The same numbers as the
    corresponding part of :func:`draw_links_t`."""
    g = _link_rows(plan, "ris_user")
    los, in_front, amp, vec = _rows_t(plan, g, None, user_xy_t, None, None)
    n = g.links.size
    h_ru = _ris_user_channels(plan, vec, scatter_block, amp[n : 2 * n, None, :])
    return RisUserLinks(los, in_front, h_ru)


def draw_links_t(plan: LinkPlan, uav_xy_t, user_xy_t, scatter_t, shadow_t=None,
                 los_uniform_t=None, ris_user: RisUserLinks | None = None) -> LinkChannelsT:
    """:func:`draw_links` batch innermost: every array is (..., B).

    uav_xy_t (2, B), user_xy_t (2, K, B) float64 in m; scatter_t: per draw (magnitude,
    cos, sin), each (size, B) float32, in draw order (the RIS-user one may be left out
    when ``ris_user`` is given); shadow_t, los_uniform_t: (K, B) float64 or None;
    ris_user: the slot's :func:`draw_ris_user_t`, drawn ahead, or None to draw them here.
    Every operation runs along the batch (rows of B numbers, no per-row small loops), and
    gives each row the numbers it gets in any other batch.
    """
    p = plan
    k, m = p.num_users, p.num_antennas
    g = _link_rows(p, "all" if ris_user is None else "uav")
    los, in_front, amp, vec = _rows_t(p, g, uav_xy_t, user_xy_t, shadow_t, los_uniform_t)
    n, b = g.links.size, vec.shape[-1]

    km = k * m
    blocks = iter(scatter_t)
    h_direct = np.empty((k, m, b), dtype=np.complex64)
    _scatter_into(h_direct, vec[:km].reshape(k, m, b), next(blocks), amp[n : n + k, None, :])
    if not p.has_ris:
        return LinkChannelsT(h_direct, None, None, los, None, None, None)
    nh, nv = p.num_h, p.num_v
    # UPA entries as products of the per-axis factors (n = ih nv + iv), along the batch
    ris_resp = (vec[km : km + nh, None, :] * vec[km + nh : km + nh + nv][None]).reshape(
        nh * nv, b)
    u0 = km + nh + nv
    uav_factor = vec[u0 : u0 + m]
    H = None
    if p.uav_ris_scatter:  # a full matrix: LoS outer product plus its scatter
        H = ris_resp[:, None, :] * uav_factor[None]
        _scatter_into(H, None, next(blocks), amp[n + k, None, None, :])
    if ris_user is None:
        h_ru = _ris_user_channels(p, vec[u0 + m :], next(blocks), amp[n + k + 1 : 2 * n, None, :])
    else:
        h_ru, in_front = ris_user.h_ris_user, ris_user.in_front
        los = np.concatenate([los, ris_user.los])
    rank_one = not p.uav_ris_scatter
    return LinkChannelsT(h_direct, h_ru, H, los, in_front, ris_resp if rank_one else None,
                         uav_factor if rank_one else None)
