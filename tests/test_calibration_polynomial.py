"""``LeastSquaresCalibrator(degree=2)``: every monomial of degree <= 2 of the bias-free counts,
cross-checked against scikit-learn's pipeline; ``Calibration`` with quadratic terms on file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration import Calibration, CalibrationFileError, LeastSquaresCalibrator
from calibration.exceptions import CalibrationError, RankDeficiencyError
from calibration.model import FORMAT, quadratic_monomials
from sfm_envs.sensors import StrainGaugeSensor

EPS = np.finfo(float).eps


def wrenches(rng: np.random.Generator, n: int) -> np.ndarray:
    """``W (n, 6)``: forces up to 30 N, torques up to 3 N·m, every direction."""
    return np.c_[rng.uniform(-30, 30, size=(n, 3)), rng.uniform(-3, 3, size=(n, 3))]


def nonlinear_data(seed: int, n: int, nonlinearity: float = 0.1, noise: float = 2.0):
    sensor = StrainGaugeSensor(seed=seed, noise_std=noise, nonlinearity=nonlinearity,
                               force_range=30.0, torque_range=3.0)
    rng = np.random.default_rng(seed)
    W = wrenches(rng, n)
    return sensor, W, sensor.measure(W, rng=rng)


def centred_features(Z: np.ndarray) -> np.ndarray:
    Phi = np.hstack([Z, quadratic_monomials(Z)])
    return Phi - Phi.mean(axis=0)


def test_monomials_are_scikit_learns_polynomial_features() -> None:
    from sklearn.preprocessing import PolynomialFeatures

    U = np.random.default_rng(0).normal(size=(7, 5))
    ref = PolynomialFeatures(2, include_bias=False).fit_transform(U)
    np.testing.assert_array_equal(np.hstack([U, quadratic_monomials(U)]), ref)


@pytest.mark.parametrize("bias", [True, False])
def test_same_fit_as_scikit_learns_pipeline(bias: bool) -> None:
    from sklearn.linear_model import LinearRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import PolynomialFeatures

    sensor, W, Z = nonlinear_data(1, 3000)
    if not bias:
        Z = Z - sensor.true_bias
    ls = LeastSquaresCalibrator(degree=2, bias=bias).fit(Z, W)
    # LinearRegression's tol (scipy lstsq's cond, default 1e-6) drops singular values below
    # tol σ_1: on raw counts² (κ ~ 2e7 here) that truncates real directions and fits worse
    # (measured 0.13 against 0.10 N rms). The minimum-norm solution uses max(n, k) ε, as ours.
    sk = make_pipeline(PolynomialFeatures(2, include_bias=False),
                       LinearRegression(fit_intercept=bias, tol=max(Z.shape[0], 44) * EPS)
                       ).fit(Z, W)
    rng = np.random.default_rng(11)
    W_test = wrenches(rng, 500)
    Z_test = sensor.measure(W_test, rng=rng) - (0.0 if bias else sensor.true_bias)
    # scikit-learn solves on the raw (unequilibrated) features: its fitted values carry
    # ~κ ε ‖W‖ of rounding, κ the condition number of those features (ours is smaller).
    Phi = centred_features(Z) if bias else np.hstack([Z, quadratic_monomials(Z)])
    s = np.linalg.svd(Phi, compute_uv=False)
    kappa = s[0] / s[-1]
    tol = 10 * kappa * EPS * np.abs(W).max()
    assert tol < 1e-3  # the check below can tell a wrong fit (errors of ~0.05 N) from rounding
    for Zs in (Z, Z_test):
        np.testing.assert_allclose(ls.predict(Zs), sk.predict(Zs), rtol=0, atol=tol)
    assert ls.calibration_.degree == 2 and ls.diagnostics_["n_features"] == 44
    assert ls.diagnostics_["rank"] == 44


def test_ridge_is_scikit_learns_ridge_on_the_same_features() -> None:
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import PolynomialFeatures

    sensor, W, Z = nonlinear_data(2, 2000)
    for rel in (1e-3, 3e-2):
        # the penalty is on the coefficients of the monomials of the bias-free counts u = z - z0
        # (a shift of z changes what ‖Q‖ weighs): scikit-learn gets those same counts, z0 that
        # of the linear fit with the same ridge
        lin = LeastSquaresCalibrator(degree=1).fit(Z, W)
        s = np.linalg.svd(centred_features(Z - lin.calibration_.bias_), compute_uv=False)
        ridge = (rel * s[0]) ** 2
        z0 = LeastSquaresCalibrator(ridge=ridge).fit(Z, W).calibration_.bias_
        s = np.linalg.svd(centred_features(Z - z0), compute_uv=False)
        ls = LeastSquaresCalibrator(degree=2, ridge=ridge).fit(Z, W)
        np.testing.assert_array_equal(ls.calibration_.bias_, z0)
        U = Z - z0
        sk = make_pipeline(PolynomialFeatures(2, include_bias=False),
                           Ridge(alpha=ridge, solver="svd")).fit(U, W)
        # Both solve by an SVD of the same centred features Φ, i.e. least squares on
        # [Φ; √λ I] with κ = √((s₀² + λ) / (s_min² + λ)): the fitted values carry
        # ε (κ ‖W_c‖ + κ² ‖r‖) of rounding, r = [W_c - Φ B; √λ B] the augmented residual
        # (the κ² term dominates here: measured 5e-8 N against κ ε max|W| = 7e-12 N).
        kappa = np.sqrt((s[0] ** 2 + ridge) / (s[-1] ** 2 + ridge))
        pred = ls.predict(Z)
        cal = ls.calibration_
        B = np.hstack([cal.matrix_, cal.quadratic_])
        r_aug = np.sqrt(np.sum((W - pred) ** 2) + ridge * np.sum(B**2))
        tol = 10 * EPS * (kappa * np.linalg.norm(W - W.mean(axis=0)) + kappa**2 * r_aug)
        diff = np.linalg.norm(pred - sk.predict(U))
        assert diff <= tol, (diff, tol)
        assert tol < 1e-3 * np.sqrt(W.size)
        assert ls.calibration_.metadata["ridge"] == ridge
        # and the ridge does shrink: the unregularised fit differs by far more than the rounding
        assert np.abs(LeastSquaresCalibrator(degree=2).fit(Z, W).predict(Z)
                      - ls.predict(Z)).max() > 1e3 * tol / np.sqrt(W.size)


def test_exactly_quadratic_map_is_recovered() -> None:
    """Loads that are a quadratic polynomial of the counts (cross terms included) come back to
    rounding: ``C``, ``Q`` and ``c`` about the fitted reference ``z0``."""
    rng = np.random.default_rng(3)
    p, m, n = 6, 3, 400
    Z = rng.normal(scale=1000.0, size=(n, p)) + 500.0
    z0 = rng.normal(scale=100.0, size=p)
    C = rng.normal(scale=1e-2, size=(m, p))
    Q = rng.normal(scale=1e-6, size=(m, p * (p + 1) // 2))
    c = rng.normal(size=m)
    cal_true = Calibration(C, z0, quadratic_=Q, offset_=c)
    F = cal_true.apply(Z)
    ls = LeastSquaresCalibrator(degree=2).fit(Z, F)
    Phi = centred_features(Z)
    s = np.linalg.svd(Phi / np.linalg.norm(Phi, axis=0), compute_uv=False)
    tol = 10 * (s[0] / s[-1]) * EPS * np.abs(F).max()
    Z_test = rng.normal(scale=1000.0, size=(50, p))
    np.testing.assert_allclose(ls.predict(Z_test), cal_true.apply(Z_test), rtol=0, atol=tol * 10)
    np.testing.assert_allclose(ls.diagnostics_["residual_rms"], 0.0, atol=tol)


def test_quadratic_beats_linear_on_a_nonlinear_sensor() -> None:
    sensor, W, Z = nonlinear_data(4, 3000, nonlinearity=0.1)
    rng = np.random.default_rng(44)
    W_test = wrenches(rng, 1000)
    Z_test = sensor.measure(W_test, rng=rng)
    err = {}
    for degree in (1, 2):
        ls = LeastSquaresCalibrator(degree=degree).fit(Z, W)
        err[degree] = np.sqrt(np.mean((ls.predict(Z_test)[:, :3] - W_test[:, :3]) ** 2))
    # the inverse of the sensor's per-gauge square is not exactly quadratic: 9x measured
    assert err[2] < err[1] / 5, err


def test_too_few_samples_for_the_monomials() -> None:
    _, W, Z = nonlinear_data(5, 44)
    with pytest.raises(RankDeficiencyError, match=r"44 monomials and the offset need at least "
                                                  r"45 samples.*degree=1"):
        LeastSquaresCalibrator(degree=2).fit(Z, W)
    with pytest.raises(CalibrationError, match="degree=3; use 1"):
        LeastSquaresCalibrator(degree=3).fit(Z, W)


def test_degree_two_round_trips_and_version_one_files_load(tmp_path) -> None:
    sensor, W, Z = nonlinear_data(6, 1000)
    cal = LeastSquaresCalibrator(degree=2).fit(Z, W).calibration_
    back = Calibration.load(cal.save(tmp_path / "quad.json"))
    assert back.degree == 2
    np.testing.assert_array_equal(back.quadratic_, cal.quadratic_)
    np.testing.assert_array_equal(back.offset_, cal.offset_)
    np.testing.assert_array_equal(back.apply(Z), cal.apply(Z))
    data = json.loads((tmp_path / "quad.json").read_text(encoding="utf-8"))
    assert data["version"] == 2 and data["degree"] == 2
    # a version-1 file (written before the degree field) still loads, as the linear map it was
    lin = LeastSquaresCalibrator().fit(Z, W).calibration_
    v1 = {"format": FORMAT, "version": 1, "matrix": lin.matrix_.tolist(),
          "bias": lin.bias_.tolist(), "axes": list(lin.axes), "units": list(lin.units),
          "frame": "sensor", "metadata": {}}
    (tmp_path / "v1.json").write_text(json.dumps(v1), encoding="utf-8")
    old = Calibration.load(tmp_path / "v1.json")
    assert old.degree == 1 and old.quadratic_ is None
    np.testing.assert_array_equal(old.apply(Z), lin.apply(Z))
    # version 1 never had quadratic terms: a "degree" there is ignored, not trusted
    (tmp_path / "v1q.json").write_text(json.dumps({**v1, "degree": 2}), encoding="utf-8")
    assert Calibration.load(tmp_path / "v1q.json").degree == 1
    broken = {k: v for k, v in data.items() if k != "quadratic"}
    (tmp_path / "broken.json").write_text(json.dumps(broken), encoding="utf-8")
    with pytest.raises(CalibrationFileError, match=r"missing field\(s\) \['quadratic'\]"):
        Calibration.load(tmp_path / "broken.json")
    (tmp_path / "deg.json").write_text(json.dumps({**data, "degree": 3}), encoding="utf-8")
    with pytest.raises(CalibrationFileError, match="degree.*3.*is not 1 or 2"):
        Calibration.load(tmp_path / "deg.json")


def test_calibration_checks_the_quadratic_shapes() -> None:
    with pytest.raises(CalibrationError, match=r"Q \(3, 36\)"):
        Calibration(np.zeros((3, 8)), np.zeros(8), quadratic_=np.zeros((3, 35)))
    with pytest.raises(CalibrationError, match="offset_ is given without quadratic_"):
        Calibration(np.zeros((3, 8)), np.zeros(8), offset_=np.zeros(3))


# -- the sensor model's cross terms (sfm_envs.sensors.StrainGaugeSensor(cross_terms=...)) ----
def test_cross_terms_off_by_default_and_on_their_own_stream() -> None:
    rng = np.random.default_rng(7)
    W = wrenches(rng, 200)
    plain = StrainGaugeSensor(seed=3, nonlinearity=0.02)
    assert plain.cross_terms == 0.0 and not np.any(plain.cross_term_forms)
    np.testing.assert_array_equal(StrainGaugeSensor(seed=3, nonlinearity=0.02,
                                                    cross_terms=0.0).measure(W), plain.measure(W))
    crossed = StrainGaugeSensor(seed=3, nonlinearity=0.02, cross_terms=0.2)
    # every other hidden draw is that of the plain sensor: the cross terms add on top
    np.testing.assert_array_equal(crossed.true_shape, plain.true_shape)
    np.testing.assert_array_equal(crossed.true_bias, plain.true_bias)
    np.testing.assert_array_equal(crossed.quadratic_coefficients, plain.quadratic_coefficients)
    K = crossed.cross_term_forms
    added = np.einsum("ni,jik,nk->nj", W, K, W)
    base = plain.noise_free(W)
    np.testing.assert_allclose(crossed.noise_free(W) - added, base, rtol=0,
                               atol=8 * EPS * np.abs(base).max())
    np.testing.assert_array_equal(StrainGaugeSensor(seed=3, cross_terms=0.2).cross_term_forms, K)
    assert not np.allclose(StrainGaugeSensor(seed=4, cross_terms=0.2).cross_term_forms, K)


def test_cross_terms_are_bounded_by_their_share_of_full_scale() -> None:
    s = StrainGaugeSensor(seed=5, cross_terms=0.1, force_range=30.0, torque_range=3.0)
    rng = np.random.default_rng(5)
    u = rng.normal(size=(2000, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)  # |ŵ| = 1: full scale
    W = u * np.r_[[30.0] * 3, [3.0] * 3]
    added = np.abs(np.einsum("ni,jik,nk->nj", W, s.cross_term_forms, W))
    assert added.max() <= 0.1 * s.full_scale_counts * (1 + 1e-12)
    assert added.max() > 0.05 * s.full_scale_counts  # and of that size, not negligible
    with pytest.raises(ValueError, match="cross_terms=-1"):
        StrainGaugeSensor(cross_terms=-1)


def squares_only_rmse(Z: np.ndarray, W: np.ndarray, Zt: np.ndarray, Wt: np.ndarray) -> float:
    z = Z.mean(axis=0)
    X, Xt = (np.c_[np.ones(len(A)), A - z, (A - z) ** 2] for A in (Z, Zt))
    B = np.linalg.lstsq(X, W, rcond=None)[0]
    return float(np.sqrt(np.mean((Xt @ B - Wt)[:, :3] ** 2)))


def test_cross_terms_need_the_cross_monomials_as_the_real_flexure_does() -> None:
    """The per-gauge square is undone by the squares of the counts alone; the cross terms, as
    on the 3-D printed sensor, need every monomial (scikit-learn's PolynomialFeatures(2))."""
    rng = np.random.default_rng(8)
    W, Wt = wrenches(rng, 3000) / 3, wrenches(rng, 1000) / 3  # within full scale: |ŵ| <= 0.8
    out = {}
    for kw in ({"nonlinearity": 0.2}, {"cross_terms": 0.2}):
        s = StrainGaugeSensor(seed=8, noise_std=0.5, force_range=30.0, torque_range=3.0, **kw)
        Z, Zt = s.measure(W, rng=rng), s.measure(Wt, rng=rng)
        full = LeastSquaresCalibrator(degree=2).fit(Z, W).predict(Zt)
        out[next(iter(kw))] = (squares_only_rmse(Z, W, Zt, Wt),
                               float(np.sqrt(np.mean((full - Wt)[:, :3] ** 2))))
    # measured: per-gauge square 0.036 against 0.026 N (the noise floor), cross terms 0.27
    # against 0.029 N
    sq, full = out["nonlinearity"]
    assert sq < 2 * full, out  # squares alone nearly suffice for the per-gauge square
    sq, full = out["cross_terms"]
    assert sq > 5 * full, out  # not for cross terms
