"""Combined channels (eqs. (7)-(8)), the aligned RIS reference and the rates (eqs. 9-21e)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics import links, noma, oma, ris
from .channels import Channels
from .params import WorldParams
from .state import WorldState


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
    """Combined rows h_k^H = h_direct + (h_ris_user * phi) @ H_uav_ris (eqs. (7)-(8)).

    (B, K, M) complex64: a view of :func:`combined_t`.
    """
    return links.batch_first(combined_t(ch, phase_index, params))


def _fold_sum(x: np.ndarray) -> np.ndarray:
    """Sum over axis 1 by halving it: elementwise adds only, so every row of the batch
    gets the same numbers whatever the batch size (a reduction would sum a one-row
    batch in another order)."""
    n = x.shape[1]
    while n > 1:
        h = n // 2
        y = x[:, :h] + x[:, h : 2 * h]
        if n % 2:
            y[:, 0] += x[:, 2 * h]
        x, n = y, h
    return x[:, 0]


def combined_t(ch: Channels, phase_index: np.ndarray, params: WorldParams) -> np.ndarray:
    """:func:`combined` batch innermost: (K, M, B) complex64.

    With a pure-LoS UAV-RIS link H_uav_ris = a b^T is rank one, and the product is
    ((h_ris_user * phi) . a) b^T: a dot product per user instead of a matrix product.
    """
    t = ch.t
    if not params.has_ris:
        return t.h_direct
    phi_t = params.plan.phi.take(phase_index.T)  # (N, B)
    if t.ris_response is not None:
        weights = phi_t * t.ris_response  # (N, B)
        s = _fold_sum(t.h_ris_user * weights[None])  # (K, B)
        out = s[:, None, :] * t.uav_factor[None]
        out += t.h_direct
        return out
    Hh = ris.combined_channel(ch.h_direct, ch.h_ris_user, ch.H_uav_ris, phi_t.T)
    return np.ascontiguousarray(np.moveaxis(Hh, 0, -1))


@dataclass(frozen=True)
class RateOutcome:
    rate_bps: np.ndarray  # (B, K)
    sinr: np.ndarray  # (B, K)
    strong_index: np.ndarray | None  # (B, L)
    sic_ok: np.ndarray | None  # (B, L)


def compute_rates(Hh, state: WorldState, params: WorldParams) -> RateOutcome:
    """Rates of combined rows Hh (B, K, M)."""
    return _rates(np.moveaxis(Hh, 0, -1), state.power_w, state.clusters, state.fixed_strong,
                  params)


def _rates(Hh_t, power_w, clusters, fixed_strong, params: WorldParams) -> RateOutcome:
    """Rates from the batch-innermost combined rows Hh_t (K, M, B)."""
    if params.is_noma:
        # The world's inputs are valid by construction: the unchecked kernel.
        fixed = params.scenario.access.decoding_order == "fixed"
        out = noma.noma_rates_t(
            Hh_t,
            power_w,
            clusters,
            params.noise_w,
            params.bandwidth_hz,
            params.rate_min_bps,
            strong_index=fixed_strong if fixed else None,
        )
        return RateOutcome(out.rate_bps, out.sinr, out.strong_index, out.sic_ok)
    out = oma.oma_rates_bps(links.batch_first(Hh_t), power_w, params.noise_w,
                            params.bandwidth_hz)
    return RateOutcome(out.rate_bps, out.sinr, None, None)
