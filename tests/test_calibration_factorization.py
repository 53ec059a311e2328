"""The shared SVD core ``calibration.factorize``: rank choice, reconstruction, gap, errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from calibration import Factorization, RankDeficiencyError, WeakRankGapWarning, factorize


def low_rank(rng: np.random.Generator, n: int, p: int, r: int) -> np.ndarray:
    """Exactly rank-``r`` data ``(n, p)`` with well-separated, O(1) singular values."""
    return rng.normal(size=(n, r)) @ rng.normal(size=(r, p))


@pytest.mark.parametrize("method", ["gram", "svd"])
@pytest.mark.parametrize("r", [1, 2, 3, 4, 6])
def test_auto_rank_finds_the_rank_and_reconstructs(method: str, r: int) -> None:
    rng = np.random.default_rng(10 + r)
    n, p = 300, 10
    Z = low_rank(rng, n, p, r)
    fac = factorize(Z, "auto", method=method)
    assert isinstance(fac, Factorization)
    assert fac.rank == r
    assert fac.motion.shape == (n, r)
    assert fac.shape.shape == (r, p)
    assert fac.singular_values.shape == (min(n, p),)
    assert np.all(np.diff(fac.singular_values) <= 1e-12 * fac.singular_values[0])
    scale = np.abs(Z).max()
    np.testing.assert_allclose(fac.motion @ fac.shape, Z, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(fac.reconstruct(), Z, rtol=0, atol=1e-10 * scale)
    # Exact rank-r data: the reported gap is enormous (Gram round-off limits it to ~1/√eps).
    assert fac.gap > 1e6
    assert fac.diagnostics["rank"] == r
    assert fac.diagnostics["method"] == method


def test_factor_convention_motion_and_shape_share_sigma() -> None:
    """M̂ = U_r Σ^½ and Ŝ = Σ^½ V_rᵀ: M̂ᵀM̂ = Σ_r = ŜŜᵀ, with V_r orthonormal."""
    rng = np.random.default_rng(3)
    Z = low_rank(rng, 200, 8, 3)
    fac = factorize(Z, 3)
    sigma = np.diag(fac.singular_values[:3])
    np.testing.assert_allclose(fac.motion.T @ fac.motion, sigma, atol=1e-9 * sigma[0, 0])
    np.testing.assert_allclose(fac.shape @ fac.shape.T, sigma, atol=1e-9 * sigma[0, 0])
    np.testing.assert_allclose(fac.basis.T @ fac.basis, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("method", ["gram", "svd"])
def test_centred_factorization_finds_affine_rank(method: str) -> None:
    rng = np.random.default_rng(4)
    offset = 50.0 * rng.normal(size=9)
    Z = low_rank(rng, 250, 9, 3) + offset
    fac = factorize(Z, "auto", center=True, method=method)
    assert fac.rank == 3
    np.testing.assert_allclose(fac.mean, Z.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(fac.reconstruct(), Z, atol=1e-9 * np.abs(Z).max())
    # Centred motion has zero mean.
    np.testing.assert_allclose(fac.motion.mean(axis=0), 0.0, atol=1e-10)
    # Without centring the offset adds one dimension.
    assert factorize(Z, "auto", method=method).rank == 4


def test_gram_and_svd_methods_agree_on_noisy_data() -> None:
    rng = np.random.default_rng(5)
    Z = low_rank(rng, 400, 10, 3) + 0.01 * rng.normal(size=(400, 10))
    fg = factorize(Z, 3, method="gram")
    fs = factorize(Z, 3, method="svd")
    s0 = fs.singular_values[0]
    # The Gram path squares the conditioning: |δs_k| ≲ ε s₀² / s_k (≤ 1e-13 s₀ here) and the gap
    # s₂/s₃ loses ε (s₀/s₃)² = 3e-11 relatively; the bounds below leave a factor of 100 or more.
    np.testing.assert_allclose(fg.singular_values, fs.singular_values, rtol=0, atol=1e-9 * s0)
    np.testing.assert_allclose(fg.gap, fs.gap, rtol=1e-8)
    np.testing.assert_allclose(fg.reconstruct(), fs.reconstruct(), atol=1e-9 * np.abs(Z).max())
    # Same subspace (columns may differ in sign): |V_gᵀ V_s| = I.
    np.testing.assert_allclose(np.abs(fg.basis.T @ fs.basis), np.eye(3), atol=1e-9)
    np.testing.assert_allclose(np.abs(fg.motion), np.abs(fs.motion), atol=1e-8)


def test_gap_is_reported_as_ratio_of_singular_values() -> None:
    rng = np.random.default_rng(6)
    Z = low_rank(rng, 500, 8, 3) + 0.05 * rng.normal(size=(500, 8))
    fac = factorize(Z, 3)
    sv = fac.singular_values
    assert fac.gap == pytest.approx(sv[2] / sv[3], rel=1e-12)
    assert fac.diagnostics["gap"] == pytest.approx(fac.gap)
    np.testing.assert_allclose(fac.diagnostics["singular_values"], sv)
    # The noise estimate from the discarded singular values is close to the true 0.05.
    assert fac.diagnostics["noise_std"] == pytest.approx(0.05, rel=0.1)


def test_weak_gap_warns() -> None:
    rng = np.random.default_rng(7)
    # Decaying spectrum without a gap: any rank choice is uncertain.
    Z = rng.normal(size=(300, 10)) * np.linspace(10.0, 1.0, 10)
    with pytest.warns(WeakRankGapWarning, match="gap"):
        fac = factorize(Z, 3)
    assert fac.gap < 5.0


def test_clear_gap_does_not_warn() -> None:
    rng = np.random.default_rng(8)
    Z = low_rank(rng, 300, 10, 3) + 1e-3 * rng.normal(size=(300, 10))
    with warnings.catch_warnings():
        warnings.simplefilter("error", WeakRankGapWarning)
        fac = factorize(Z, 3)
    assert fac.gap > 100


@pytest.mark.parametrize("method", ["gram", "svd", "auto"])
@pytest.mark.parametrize(("n", "p", "rank"), [(5, 8, 6), (300, 4, 5), (300, 10, 11), (50, 6, 0)])
def test_rank_beyond_min_n_p_raises(method: str, n: int, p: int, rank: int) -> None:
    rng = np.random.default_rng(9)
    Z = rng.normal(size=(n, p))
    with pytest.raises(RankDeficiencyError, match="rank"):
        factorize(Z, rank, method=method)


@pytest.mark.parametrize("method", ["gram", "svd"])
def test_rank_above_the_data_rank_raises(method: str) -> None:
    """Asking for rank 4 of exactly rank-3 data: σ_4 is round-off, for either method."""
    rng = np.random.default_rng(11)
    Z = low_rank(rng, 300, 10, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", WeakRankGapWarning)
        with pytest.raises(RankDeficiencyError, match="round-off"):
            factorize(Z, 4, method=method)


def test_channel_scale_is_a_change_of_units() -> None:
    """Channels re-expressed in other units and scaled back give the same motion; the shape
    comes out in the new units."""
    rng = np.random.default_rng(12)
    Z = low_rank(rng, 300, 6, 3) + 0.01 * rng.normal(size=(300, 6))
    k = np.array([1.0, 10.0, 100.0, 0.1, 3.0, 1000.0])
    plain = factorize(Z, 3, method="svd")
    scaled = factorize(Z * k, 3, channel_scale=k, method="svd")
    np.testing.assert_allclose(scaled.singular_values, plain.singular_values, rtol=1e-10)
    np.testing.assert_allclose(np.abs(scaled.motion), np.abs(plain.motion), atol=1e-9)
    np.testing.assert_allclose(np.abs(scaled.shape), np.abs(plain.shape) * k, rtol=1e-8)
    np.testing.assert_allclose(scaled.reconstruct(), plain.reconstruct() * k, rtol=1e-8,
                               atol=1e-9)


def test_bad_channel_scale_names_it() -> None:
    Z = np.random.default_rng(0).normal(size=(50, 4))
    with pytest.raises(ValueError, match="channel_scale"):
        factorize(Z, 2, channel_scale=np.array([1.0, -1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="channel_scale"):
        factorize(Z, 2, channel_scale=np.ones(3))


def test_bad_method_and_bad_data() -> None:
    rng = np.random.default_rng(1)
    Z = rng.normal(size=(50, 4))
    with pytest.raises(ValueError, match="method"):
        factorize(Z, 2, method="qr")
    with pytest.raises(ValueError, match="2-D"):
        factorize(Z[:, 0], 1)
    Z[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        factorize(Z, 2)
