"""Rician fading: E|h|^2 = path gain and E[h] = sqrt(K/(K+1)) los (Rician definition)."""

import numpy as np
import pytest

from uavris_sim.physics.channel import cascade_los_matrix, link_channel, rician_fading
from uavris_sim.physics.rng import BatchRng, GeneratorSource


class RecordingRng:
    def __init__(self, inner):
        self.inner, self.shapes = inner, []

    def complex_normal(self, shape):
        self.shapes.append(tuple(shape))
        return self.inner.complex_normal(shape)


class NoDrawRng:
    def complex_normal(self, shape):  # pragma: no cover - must not be called
        raise AssertionError("no draw expected when every K is inf")


def _unit_los(B, n, seed=0):
    phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, (B, n))
    return np.exp(1j * phase).astype(np.complex64)


@pytest.mark.parametrize("k_lin", [0.0, 3.0, 10.0])
@pytest.mark.parametrize("source", ["generator", "batch"])
def test_mean_power_is_path_gain(k_lin, source):
    B, n, pl_db = 20000, 4, 100.0
    rng = (
        GeneratorSource(np.random.default_rng(7))
        if source == "generator"
        else BatchRng.from_seeds(np.arange(B))
    )
    los = _unit_los(B, n)
    h = link_channel(pl_db, los, k_lin, rng)
    assert h.shape == (B, n) and h.dtype == np.complex64
    power = np.mean(np.abs(h.astype(np.complex128)) ** 2) / 10 ** (-pl_db / 10)
    # 80000 samples, std(|h|^2) <= 1 -> standard error <= 0.0036; tolerance 0.02 (> 5 SE)
    assert abs(power - 1.0) < 0.02
    # first moment along the LoS: E[h / los] = sqrt(K/(K+1)) (0 for Rayleigh)
    mean_los = np.mean(h / (los * 10 ** (-pl_db / 20)))
    assert abs(mean_los - np.sqrt(k_lin / (k_lin + 1))) < 0.02


def test_k_inf_is_exactly_los_and_draws_nothing():
    los = _unit_los(5, 3)
    np.testing.assert_array_equal(rician_fading(los, np.inf, NoDrawRng()), los)
    h = link_channel(np.full(5, 60.0), los, np.full(5, np.inf), NoDrawRng())
    np.testing.assert_allclose(h, 1e-3 * los, rtol=1e-6)


def test_mixed_k_draws_batch_first_and_keeps_inf_rows():
    B, n = 6, 5
    los = _unit_los(B, n)
    k = np.array([np.inf, 0.0, 3.0, np.inf, 10.0, 1.0])
    rng = RecordingRng(BatchRng.from_seeds(np.arange(B)))
    h = rician_fading(los, k, rng)
    assert rng.shapes == [(B, n)]
    np.testing.assert_array_equal(h[[0, 3]], los[[0, 3]])


def test_per_link_k_over_extra_dims():
    B, K, n = 4, 3, 2
    los = np.ones((B, K, n), np.complex64)
    k = np.where(np.arange(K) == 1, 0.0, np.inf)[None, :].repeat(B, 0)
    rng = RecordingRng(GeneratorSource(np.random.default_rng(1)))
    h = rician_fading(los, k, rng)
    assert rng.shapes == [(B, K, n)]
    np.testing.assert_array_equal(h[:, [0, 2]], los[:, [0, 2]])


def test_cascade_los_matrix_outer_product():
    a_ris = np.exp(1j * np.array([[0.1, 0.7, -1.2]])).astype(np.complex64)
    a_uav = np.exp(1j * np.array([[0.4, 2.0]])).astype(np.complex64)
    H = cascade_los_matrix(a_ris, a_uav)
    assert H.shape == (1, 3, 2) and H.dtype == np.complex64
    np.testing.assert_allclose(H[0], np.outer(a_ris[0], a_uav[0].conj()), rtol=1e-6)


def test_bad_input():
    with pytest.raises(ValueError, match="k_factor_lin"):
        rician_fading(np.ones((2, 2)), -1.0, NoDrawRng())
    with pytest.raises(ValueError, match="los_component"):
        rician_fading(np.ones(3), 1.0, NoDrawRng())
    with pytest.raises(ValueError, match="pathloss_db"):
        link_channel(np.nan, np.ones((2, 2)), np.inf, NoDrawRng())


def test_full_shape_pathloss_for_matrix_channel():
    # (B, 1, 1) path loss against a (B, N, M) LoS matrix broadcasts to the full shape
    los = np.ones((2, 3, 4), np.complex64)
    h = link_channel(np.array([20.0, 40.0])[:, None, None], los, np.inf, NoDrawRng())
    np.testing.assert_allclose(h[:, 0, 0], [0.1, 0.01], rtol=1e-6)
    assert h.shape == (2, 3, 4)
