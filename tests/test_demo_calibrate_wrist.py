"""The pieces of the wrist calibration protocol (:mod:`sfm_toolkit.wrist_protocol`) that the
figures of ``demos/calibrate_wrist.py`` rest on (the whole job is ``make demo``): the kinematic
reference loads, the hold device and the inertial magnitudes."""

from __future__ import annotations

import numpy as np

from sfm_toolkit.wrist_protocol import (
    ReferenceErrors,
    Session,
    gravity_in_sensor,
    inertial_magnitudes,
    known_load_poses,
    pose_grid,
    reference_forces,
    tool_side,
)


def test_kinematic_references_match_the_simulated_static_load(tmp_path) -> None:
    arm = (0.07, 0.0, 0.1)
    holds = Session(tmp_path).record_holds("sfm/test/holds-v0", arm, known_load_poses(), 1.0)
    mass, com = tool_side(1.0, arm)
    exact = ReferenceErrors(joint_offset_deg=0.0, joint_noise_deg=0.0, mass_error=0.0)
    F = reference_forces(holds.q, mass, np.zeros(6), exact, np.random.default_rng(0))
    # measured: 2e-4 N of 10.8 N (the arm is still settling by a few 1e-5 rad)
    np.testing.assert_allclose(F, holds.W[:, :3], atol=2e-3)
    np.testing.assert_allclose(np.cross(com, F), holds.W[:, 3:], atol=2e-4)
    # three non-coplanar known loads, as orientation needs
    assert np.linalg.svd(F, compute_uv=False)[-1] > 0.3 * np.linalg.norm(F[0])


def test_pose_grid_spreads_gravity_over_the_sphere() -> None:
    g = np.array([gravity_in_sensor(q) for q in pose_grid(48)])
    u = g / np.linalg.norm(g, axis=1, keepdims=True)
    assert np.linalg.eigvalsh(np.cov(u.T))[0] > 0.2  # a uniform sphere gives 1/3


def test_inertial_magnitudes_follow_the_true_load(tmp_path) -> None:
    arm = (0.07, 0.0, 0.1)
    wave = Session(tmp_path).record_wave("sfm/test/wave-v0", arm, 1.0, 20.0, 2.0, progress=False)
    mass, com = tool_side(1.0, arm)
    true = np.linalg.norm(wave.W[:, :3], axis=1) / (mass * 9.81)
    est = inertial_magnitudes(wave.tool_pose, com)
    inner = slice(5, -5)  # skip the start-up jerk and the filter's edge samples
    # measured: residual 0.0017 of the weight against a swing of 0.0061 (std), i.e. the model
    # explains ~92 % of the variance; 50 Hz poses cannot resolve the controller's within-step
    # jerks, which the sensor does see
    assert np.std(true[inner]) > 3e-3
    assert np.sqrt(np.mean((est[inner] - true[inner]) ** 2)) < 0.4 * np.std(true[inner])
