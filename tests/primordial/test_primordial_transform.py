"""Frame and sensor changes of a primitive, checked against data generated in the new set-up."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration import Calibration
from primordial import Primitive, PrimordialError
from primordial.data import robust_scale
from primordial.primitive import fit_primitive
from primordial.transform import change_frame, change_sensor, twist_transform, wrench_transform


def _damping(rng, d_other=2):
    """``[v; ω] = K_d (w - w_ref) + K_o o``: obs = [other (2), wrench (6)], action = twist."""
    K_w = rng.normal(size=(6, 6)) * 0.1
    K_o = rng.normal(size=(6, d_other))
    b = rng.normal(size=6)
    return K_w, K_o, b


def _wrench_in_g(w: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``[f; τ] (n, 6)`` about F's origin -> about ``p``, in G: ``f_G = R f``,
    ``τ_G = R (τ - p × f)``."""
    f, tau = w[:, :3], w[:, 3:]
    return np.c_[f @ R.T, (tau - np.cross(p, f)) @ R.T]


def _twist_in_g(t: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``[v; ω] (n, 6)`` of F's origin -> of the point ``p``, in G: ``v_G = R (v + ω × p)``,
    ``ω_G = R ω``."""
    v, w = t[:, :3], t[:, 3:]
    return np.c_[(v + np.cross(w, p)) @ R.T, w @ R.T]


def test_wrench_and_twist_transforms_are_the_rigid_body_maps():
    R = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
    arm = np.array([0.05, -0.02, 0.1])
    # entries are at most 1 and a few roundings apart: 1e-14 is ~50 ε
    np.testing.assert_allclose(wrench_transform(R, arm), _wrench_in_g(np.eye(6), R, arm).T,
                               atol=1e-14)
    np.testing.assert_allclose(twist_transform(R, arm), _twist_in_g(np.eye(6), R, arm).T,
                               atol=1e-14)
    # power is frame-free: fᵀv + τᵀω is the same in F and in G
    rng = np.random.default_rng(3)
    w, t = rng.normal(size=(20, 6)), rng.normal(size=(20, 6))
    wg, tg = _wrench_in_g(w, R, arm), _twist_in_g(t, R, arm)
    np.testing.assert_allclose((wg * tg).sum(1), (w * t).sum(1), atol=1e-12)


def test_frame_change_matches_the_rotated_controller():
    rng = np.random.default_rng(0)
    K_w, K_o, b = _damping(rng)
    K = np.concatenate([K_o, K_w], axis=1)
    prim = Primitive(K, b, np.eye(6) * 1e-4)
    R = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
    arm = np.array([0.05, -0.02, 0.1])
    g = change_frame(prim, R, obs=slice(2, 8), act=slice(0, 6), moment_arm=arm)
    # the same physical situation seen from G (the physics written out, not the module's
    # matrices): wrench and twist transformed, other channels not
    s_F = rng.normal(size=(50, 8))
    s_G = np.c_[s_F[:, :2], _wrench_in_g(s_F[:, 2:], R, arm)]
    a_F = prim.predict(s_F)[0]
    assert np.allclose(g.predict(s_G)[0], _twist_in_g(a_F, R, arm), atol=1e-12)
    V = _twist_in_g(np.eye(6), R, arm).T  # the linear map, column by column
    assert np.allclose(g.residual_cov_, V @ prim.residual_cov_ @ V.T)
    # without an arm it is blkdiag(R, R) K blkdiag(R, R)^T
    g0 = change_frame(prim, R, obs=slice(2, 8), act=slice(0, 6))
    B = np.kron(np.eye(2), R)
    assert np.allclose(g0.K_[:, 2:], B @ K_w @ B.T) and np.allclose(g0.b_, B @ b)
    # going back with R^T (and the arm seen from G) restores the primitive
    back = change_frame(g, R.T, obs=slice(2, 8), act=slice(0, 6), moment_arm=-R @ arm)
    assert np.allclose(back.K_, prim.K_, atol=1e-12) and np.allclose(back.b_, prim.b_)


def test_frame_change_of_a_fitted_primitive_equals_fitting_in_the_new_frame():
    rng = np.random.default_rng(1)
    K_w, K_o, b = _damping(rng)
    n = 800
    S = np.c_[rng.normal(size=(n, 2)), rng.normal(size=(n, 6)) * 5.0]
    A = S @ np.concatenate([K_o, K_w], 1).T + b
    R = Rotation.from_euler("zyx", [1.0, 0.2, -0.4]).as_matrix()
    B = np.kron(np.eye(2), R)
    S_G, A_G = np.c_[S[:, :2], S[:, 2:] @ B.T], A @ B.T

    def fit(S, A):
        return fit_primitive(S, A, robust_scale(S)[0], robust_scale(A)[0])

    moved = change_frame(fit(S, A), R, obs=slice(2, 8), act=slice(0, 6))
    direct = fit(S_G, A_G)
    assert np.allclose(moved.K_, direct.K_, atol=1e-9) and np.allclose(moved.b_, direct.b_)


def test_sensor_change_through_two_exact_calibrations():
    rng = np.random.default_rng(2)
    m, p_a, p_b = 3, 8, 5
    C_a = rng.normal(size=(m, p_a)) * 1e-3  # N per count
    C_b = rng.normal(size=(m, p_b)) * 2e-3
    z0_a, z0_b = rng.normal(size=p_a) * 2000, rng.normal(size=p_b) * 500
    cal_a, cal_b = Calibration(C_a, z0_a), Calibration(C_b, z0_b)
    K_F = rng.normal(size=(2, m)) * 0.05
    K_o = rng.normal(size=(2, 1))
    b = rng.normal(size=2)
    n = 600
    w = rng.normal(size=(n, m)) * 10.0
    other = rng.normal(size=(n, 1))
    z_a = w @ np.linalg.pinv(C_a).T + z0_a  # exactly calibrated: C_a (z_a - z0_a) = w
    z_b = w @ np.linalg.pinv(C_b).T + z0_b
    A = w @ K_F.T + other @ K_o.T + b
    S_a = np.c_[other, z_a]
    prim = fit_primitive(S_a, A, robust_scale(S_a)[0], robust_scale(A)[0])
    assert prim.rank_ == m + 1  # the loads and the other channel
    moved = change_sensor(prim, cal_a, cal_b, obs=slice(1, 1 + p_a))
    assert moved.d_s == 1 + p_b and moved.K_.shape == (2, 1 + p_b)
    assert np.allclose(moved.predict(np.c_[other, z_b])[0], A, atol=1e-8)
    assert np.allclose(moved.K_[:, :1], prim.K_[:, :1])  # other channels untouched
    assert np.allclose(moved.K_[:, 1:] @ np.linalg.pinv(C_b), K_F, atol=1e-9)


def test_sensor_change_by_observation_key_and_with_lags():
    rng = np.random.default_rng(3)
    C_a, C_b = rng.normal(size=(3, 6)), rng.normal(size=(3, 4))
    z0_a, z0_b = rng.normal(size=6), rng.normal(size=4)
    K_F = rng.normal(size=(2, 3))
    K_A = K_F @ C_a
    # lags (0, 1): the same gauge block in both delay blocks; keys sorted: gauges, pos
    K = np.concatenate([K_A, np.ones((2, 1)), 0.5 * K_A, np.zeros((2, 1))], axis=1)
    prim = Primitive(K, np.zeros(2), np.eye(2), lags=(0, 1), obs_keys=("gauges", "pos"),
                     obs_dims=(6, 1))
    moved = change_sensor(prim, Calibration(C_a, z0_a), Calibration(C_b, z0_b), obs="gauges")
    assert moved.obs_dims == (4, 1) and moved.K_.shape == (2, 10)
    w = rng.normal(size=(20, 3))
    pos = rng.normal(size=(20, 1))
    zA = w @ np.linalg.pinv(C_a).T + z0_a
    zB = w @ np.linalg.pinv(C_b).T + z0_b
    a_A = prim.predict({"gauges": zA, "pos": pos})[0]
    a_B = moved.predict({"gauges": zB, "pos": pos})[0]
    assert np.allclose(a_A, a_B, atol=1e-9)


def test_transform_errors():
    prim = Primitive(np.zeros((6, 8)), np.zeros(6), np.eye(6))
    with pytest.raises(PrimordialError, match="rotation"):
        change_frame(prim, np.diag([1.0, 1.0, -1.0]), obs=slice(2, 8))
    with pytest.raises(PrimordialError, match="3 or 6 channels"):
        change_frame(prim, np.eye(3), obs=slice(0, 4))
    with pytest.raises(PrimordialError, match="obs= .*act="):
        change_frame(prim, np.eye(3))
    with pytest.raises(PrimordialError, match="not an observation key"):
        change_frame(prim, np.eye(3), obs="wrench")
    cal = Calibration(np.ones((3, 5)), np.zeros(5))
    with pytest.raises(PrimordialError, match="5 gauges but the observation block"):
        change_sensor(prim, cal, cal, obs=slice(0, 6))
    with pytest.raises(PrimordialError, match="same loads"):
        change_sensor(prim, Calibration(np.ones((3, 6)), np.zeros(6)),
                      Calibration(np.ones((6, 6)), np.zeros(6)), obs=slice(0, 6))
    with pytest.raises(PrimordialError, match="must be a calibration"):
        change_sensor(prim, object(), cal, obs=slice(0, 6))
