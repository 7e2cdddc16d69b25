"""The channels of one slot from the fused counter-based draw (eqs. (1)-(4), (7)-(8)).

The public :func:`draw_channels` is in :mod:`.transition` (it picks the implementation).
"""

from __future__ import annotations

import itertools

import numpy as np

from ..physics import links
from ..physics.rng import BatchRng, polar_from_words, uniform_from_words
from .params import WorldParams

_SQRT2 = np.sqrt(2.0)


class Channels:
    """The channels of one slot (eqs. (7)-(8)); complex64, batch first.

    h_direct (B, K, M), h_ris_user (B, K, N) or None, H_uav_ris (B, N, M) or None (no
    RIS); los_uav_user (B, K), los_uav_ris (B,), los_ris_user (B, K) bool. A pure-LoS
    UAV-RIS link is rank one, H_uav_ris = ris_response (B, N) (x) uav_factor (B, M):
    then only the factors are kept and the matrix is formed on first access.
    The arrays are views of the batch-innermost channels ``t`` (:class:`.links.LinkChannelsT`),
    which the hot path uses directly.
    """

    __slots__ = ("t", "_H", "los_uav_user", "los_uav_ris", "los_ris_user", "shadow_t")

    def __init__(self, t: links.LinkChannelsT, plan: links.LinkPlan, shadow_t=None):
        self.t, self._H = t, None
        # (K, B) float64 standardised shadowing of the UAV-user links, or None (no shadowing)
        self.shadow_t = shadow_t
        self.los_uav_user, self.los_uav_ris, self.los_ris_user = links.row_flags(plan, t)

    h_direct = property(lambda self: links.batch_first(self.t.h_direct))
    h_ris_user = property(lambda self: links.batch_first(self.t.h_ris_user))
    ris_response = property(lambda self: links.batch_first(self.t.ris_response))
    uav_factor = property(lambda self: links.batch_first(self.t.uav_factor))

    @property
    def H_uav_ris(self) -> np.ndarray | None:
        if self._H is None:
            if self.t.H_uav_ris is not None:
                self._H = links.batch_first(self.t.H_uav_ris)
            elif self.t.ris_response is not None:
                self._H = self.ris_response[:, :, None] * self.uav_factor[:, None, :]
        return self._H


# Words per block of the polar conversion (its temporaries: ~5 numbers per word).
_POLAR_BLOCK = 32768


def _polar_t(words_t: np.ndarray, n_normal: int, sizes) -> tuple:
    """(normals (n_normal, B) float64, [(magnitude, cos, sin) (n, B) per scatter draw]).

    words_t: a fused batch-innermost draw whose first n_normal rows are normals, then the
    scatter draws of the given sizes: every block is a contiguous row range, so one pass
    converts them all.
    """
    edges = list(itertools.accumulate(sizes, initial=n_normal))
    rows, b = edges[-1], words_t.shape[1]
    step = max(1, _POLAR_BLOCK // b)
    if step >= rows:
        magnitude, phase = polar_from_words(words_t[:rows])
        cos, sin = np.cos(phase), np.sin(phase[n_normal:])
    else:  # blocks of rows, so that the temporaries of the conversion stay in L2
        magnitude = np.empty((rows, b), dtype=np.float32)
        cos = np.empty((rows, b), dtype=np.float32)
        sin = np.empty((rows - n_normal, b), dtype=np.float32)
        for r0 in range(0, rows, step):
            r1 = min(rows, r0 + step)
            magnitude[r0:r1], phase = polar_from_words(words_t[r0:r1])
            np.cos(phase, out=cos[r0:r1])
            if r1 > n_normal:
                lo = max(r0, n_normal)
                np.sin(phase[lo - r0 :], out=sin[lo - n_normal : r1 - n_normal])
    normals = magnitude[:n_normal] * cos[:n_normal]
    blocks = [(magnitude[a:z], cos[a:z], sin[a - n_normal : z - n_normal])
              for a, z in zip(edges[:-1], edges[1:])]
    return _SQRT2 * normals.astype(np.float64), blocks


def _channels(ops, uav_xy_m, user_xy_m, params: WorldParams, words_t, layout, polar,
              ris_user: links.RisUserLinks | None = None, shadow_prev_t=None,
              moved_t=None) -> Channels:
    """Channels from the words of a fused batch-innermost draw laid out by ``layout`` and
    their polar form (``ops.draw``); ``ris_user``: the RIS->user links, drawn ahead from
    the same words, or None. ``ops``: the implementation's primitives (:mod:`.ops`).

    shadow_prev_t: (K, B) the standardised shadowing of the last slot, or None (a fresh
    value); moved_t: (K, B) metres both ends of each UAV-user link moved since then
    (:mod:`.physics.shadowing`)."""
    _, _, cols, _, _ = layout
    lp = params.plan.links
    normals, scatter = polar
    shadow = None
    if "shadow" in cols:
        shadow = ops.correlated_shadow(shadow_prev_t, normals[cols["shadow"]], moved_t,
                                       params.scenario.channel.shadowing_decorrelation_m)
    los_u = uniform_from_words(words_t[cols["los"]]) if "los" in cols else None
    t = ops.draw_links_t(lp, np.ascontiguousarray(uav_xy_m.T),
                         np.ascontiguousarray(user_xy_m.transpose(2, 1, 0)), scatter, shadow,
                         los_u, ris_user)
    return Channels(t, lp, shadow)


def draw_channels_with(ops, uav_xy_m, user_xy_m, params: WorldParams, rng: BatchRng,
                       shadow_normal=None, moved_m=None) -> Channels:
    """:func:`.transition.draw_channels` on the primitives ``ops`` (:mod:`.ops`)."""
    layout = params.plan.channel_draws
    words_t, polar = ops.draw(rng, layout, params.plan.links.scatter_sizes)
    prev_t = moved_t = None
    if shadow_normal is not None and np.size(shadow_normal):
        prev_t = np.asarray(shadow_normal, dtype=np.float64).T
        moved_t = np.zeros_like(prev_t) if moved_m is None else np.asarray(
            moved_m, dtype=np.float64).T
    return _channels(ops, np.asarray(uav_xy_m, dtype=np.float64),
                     np.asarray(user_xy_m, dtype=np.float64), params, words_t, layout,
                     polar, shadow_prev_t=prev_t, moved_t=moved_t)
