"""Trial groups, known loads and group fits (calibration.trials, .known_loads, .trial_fits) on
synthetic data with a known truth: a noise-free sensor, exact wrenches ``[f, r × f]``."""

from __future__ import annotations

import numpy as np
import pytest

from calibration import (
    CalibrationError,
    DegenerateKnownLoadsError,
    InsufficientExcitationError,
    KnownLoadsFileError,
    TrialSetupError,
)
from calibration.known_loads import (
    assign_known_loads,
    check_known_loads,
    known_loads_at_arm,
    load_known_loads,
    save_known_loads,
)
from calibration.trial_fits import fit_ls_groups, fit_sfm_groups, ground_truth_errors
from calibration.trials import (
    ARM_TOLERANCE,
    choose_sfm_dof,
    direction_coverage,
    drop_saturated,
    group_trials,
    load_centre_of_mass,
    perturb_reference,
    set_tool_side,
    torque_excitation,
)

ARMS = [np.array([0.0, 0.0, 0.1]), np.array([0.06, 0.0, 0.1]), np.array([0.0, 0.06, 0.1])]
TOOL_MASS, TOOL_COM = 0.1, np.array([0.0, 0.0, 0.03])


@pytest.fixture(scope="module")
def session(loads):
    """Three trials of a 1 kg proof mass (plus a 0.1 kg tool side) waved over the sphere at the
    three arms, the true wrench at the load's centre of mass, six known loads per arm."""
    sensor = loads.clean_sensor(3)
    rng = np.random.default_rng(3)
    Zs, Ws, known_Z, known_F, known_arm = [], [], [], [], []
    for r in ARMS:
        m, com = load_centre_of_mass(1.0, r, TOOL_MASS, TOOL_COM)
        F = m * loads.G * loads.sphere(rng, 500)
        W = loads.wrench(F, com)
        Zs.append(sensor.noise_free(W))
        Ws.append(W)
        Fk = m * loads.G * np.vstack([np.eye(3), -np.eye(3)])
        known_Z.append(sensor.noise_free(loads.wrench(Fk, com)))
        known_F.append(Fk)
        known_arm.append(np.tile(r, (6, 1)))
    known = (np.vstack(known_Z), np.vstack(known_F), np.vstack(known_arm))
    groups = group_trials(Zs, ARMS, [1.0] * 3, Ws, [f"arm {k}" for k in range(3)])
    set_tool_side(groups, TOOL_MASS, TOOL_COM)
    return sensor, groups, known


# -- grouping and the load -----------------------------------------------------------------------
def test_group_trials_by_arm_within_tolerance_and_mass() -> None:
    rng = np.random.default_rng(0)
    Z = [rng.normal(size=(n, 4)) for n in (5, 6, 7, 8)]
    near = ARMS[1] + 0.3 * ARM_TOLERANCE  # the same arm, re-measured
    groups = group_trials(Z, [ARMS[1], ARMS[0], near, ARMS[1]], [1.0, 1.0, 1.0, 2.0])
    assert [g.n for g in groups] == [5 + 7, 6, 8]
    assert groups[0].sources == ["trial 0", "trial 2"]
    np.testing.assert_array_equal(groups[0].Z, np.vstack([Z[0], Z[2]]))
    assert groups[2].mass == 2.0 and groups[0].wrench is None


def test_group_trials_errors_name_the_trial() -> None:
    Z = np.ones((5, 4))
    with pytest.raises(TrialSetupError, match="ep 1 has 3 gauges, earlier trials 4"):
        group_trials([Z, Z[:, :3]], [None, None], [None, None], sources=["ep 0", "ep 1"])
    bad = Z.copy()
    bad[2, 1] = np.inf
    with pytest.raises(CalibrationError, match=r"ep 0: 1 sample\(s\) contain NaN/inf .*\[2\]"):
        group_trials([bad], [None], [None], sources=["ep 0"])
    with pytest.raises(TrialSetupError, match=r"expected \(5, 6\)"):
        group_trials([Z], [None], [None], [np.ones((4, 6))])


def test_drop_saturated_keeps_broken_rows_for_the_check() -> None:
    Z = np.array([[1.0, 2.0], [5.0, 0.0], [np.inf, 0.0], [0.0, -5.0]])
    W = np.arange(8.0).reshape(4, 2)
    Zd, Wd, n = drop_saturated(Z, W, 5.0)
    assert n == 2 and np.isinf(Zd[1, 0])  # the inf row is not "saturated": group_trials says
    np.testing.assert_array_equal(Wd, W[[0, 2]])


def test_load_centre_of_mass_matches_the_puma_tool_model() -> None:
    from sfm_envs.assets.make_puma_urdf import ADAPTER_COM, ADAPTER_MASS, tool_inertial

    for r in ARMS:
        m, com = load_centre_of_mass(1.0, r, ADAPTER_MASS, np.array(ADAPTER_COM))
        m_ref, com_ref, _ = tool_inertial(1.0, r)
        assert m == pytest.approx(m_ref)
        np.testing.assert_allclose(com, com_ref, rtol=1e-12)
    m, com = load_centre_of_mass(1.0, ARMS[1], 0.1, TOOL_COM)
    np.testing.assert_allclose(com, [0.06 / 1.1, 0.0, 0.103 / 1.1], rtol=1e-12)


def test_choose_sfm_dof() -> None:
    Z = [np.ones((3, 4))] * 3
    three = group_trials(Z, ARMS, [1.0] * 3)
    assert choose_sfm_dof(three) == 6 == choose_sfm_dof(three, "6")
    with pytest.raises(InsufficientExcitationError, match="a 3-DOF fit needs one arm"):
        choose_sfm_dof(three, 3)
    one = group_trials(Z[:1], ARMS[:1], [1.0])
    assert choose_sfm_dof(one) == 3
    with pytest.raises(InsufficientExcitationError, match="too few trials"):
        choose_sfm_dof(one, 6)
    collinear = group_trials(Z, [ARMS[0], 2 * ARMS[0], 3 * ARMS[0]], [1.0] * 3)
    with pytest.raises(InsufficientExcitationError, match="are collinear"):
        choose_sfm_dof(collinear)
    with pytest.raises(InsufficientExcitationError, match="2 distinct moment arms"):
        choose_sfm_dof(group_trials(Z[:2], ARMS[:2], [1.0] * 2))


# -- measures on wrenches ------------------------------------------------------------------------
def test_torque_excitation_zero_for_one_arm(loads) -> None:
    rng = np.random.default_rng(1)
    F = loads.G * loads.sphere(rng, 400)
    assert torque_excitation(loads.wrench(F, ARMS[1])) < 1e-12  # τ = r × f is linear in f
    W = np.vstack([loads.wrench(F[k::3], r) for k, r in enumerate(ARMS)])
    assert torque_excitation(W) > 0.05  # 6 cm between arms, ~10 N


def test_direction_coverage_known_values(loads) -> None:
    rng = np.random.default_rng(2)
    assert direction_coverage(5 * loads.sphere(rng, 20000)) == pytest.approx(1 / 3, abs=0.01)
    assert direction_coverage(loads.hemisphere(rng, 20000)) == pytest.approx(1 / 12, abs=0.01)
    planar = loads.sphere(rng, 500)
    planar[:, 2] = 0.0
    assert direction_coverage(planar) < 1e-12


def test_perturb_reference_angle_scale_and_consistent_torque(loads) -> None:
    rng = np.random.default_rng(4)
    r = ARMS[2]
    W = loads.wrench(loads.G * loads.sphere(rng, 300), r)
    P = perturb_reference(W, np.tile(r, (300, 1)), 1.0, 0.02, np.random.default_rng(0))
    f, g = W[:, :3], P[:, :3] / 1.02
    cos = np.sum(f * g, axis=1) / (np.linalg.norm(f, axis=1) * np.linalg.norm(g, axis=1))
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    # a 1° turn about a uniformly random axis moves f by 1° · sin(axis, f): mean π/4 degrees
    assert angle.max() <= 1.0 + 1e-9 and angle.mean() == pytest.approx(np.pi / 4, abs=0.05)
    np.testing.assert_allclose(np.linalg.norm(P[:, :3], axis=1), 1.02 * loads.G, rtol=1e-12)
    np.testing.assert_allclose(P[:, 3:], np.cross(r, P[:, :3]), atol=1e-12)  # still r × f'


# -- known loads ---------------------------------------------------------------------------------
def test_known_loads_file_round_trip_and_errors(tmp_path, session) -> None:
    _, _, (Z, F, arm) = session
    path = save_known_loads(tmp_path / "k", Z, F, arm)
    assert path.name == "k.npz"
    got = load_known_loads(path, Z.shape[1])
    for a, b in zip(got, (Z, F, arm), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(KnownLoadsFileError, match="does not exist"):
        load_known_loads(tmp_path / "none.npz", 8)
    np.savez(tmp_path / "noF.npz", Z=Z)
    with pytest.raises(KnownLoadsFileError, match=r"lacks array\(s\) \['F'\]"):
        load_known_loads(tmp_path / "noF.npz", 8)
    with pytest.raises(KnownLoadsFileError, match=r"expected \(k, 9\)"):
        load_known_loads(path, 9)
    with pytest.raises(KnownLoadsFileError, match="F has dtype complex128"):
        check_known_loads(Z, F + 0j, None, 8)
    with pytest.raises(KnownLoadsFileError, match="arm contains NaN"):
        check_known_loads(Z, F, np.full_like(arm, np.nan), 8)


def test_assign_known_loads_to_arm_groups(session) -> None:
    _, groups, (Z, F, arm) = session
    per = assign_known_loads(groups, (Z, F, arm))
    assert [len(f) for _, f in per] == [6, 6, 6]
    np.testing.assert_array_equal(per[1][1], F[6:12])
    # the load's centre of mass matches as well as the proof mass's position
    com_arm = np.vstack([np.tile(g.load_arm, (6, 1)) for g in groups])
    assert [len(f) for _, f in assign_known_loads(groups, (Z, F, com_arm))] == [6, 6, 6]
    with pytest.raises(DegenerateKnownLoadsError, match="moment arm of every known load"):
        assign_known_loads(groups, (Z, F, None))
    stray = arm.copy()
    stray[4] = [0.2, 0.2, 0.2]
    with pytest.raises(DegenerateKnownLoadsError, match=r"known load\(s\) \[4\]"):
        assign_known_loads(groups, (Z, F, stray))
    with pytest.raises(DegenerateKnownLoadsError, match="holds only at its own arm"):
        known_loads_at_arm(groups[0], (Z, F, arm))
    assert len(known_loads_at_arm(groups[0], (Z[:6], F[:6], arm[:6]))[1]) == 6


# -- fits on groups ------------------------------------------------------------------------------
def test_fit_sfm_groups_6dof_recovers_the_sensor(session) -> None:
    sensor, groups, known = session
    fit = fit_sfm_groups(groups, 6, known=known)
    assert fit.dof == 6 and fit.diagnostics["known_loads_per_trial"] == [6, 6, 6]
    np.testing.assert_allclose(fit.calibration.matrix_ @ sensor.true_shape.T, np.eye(6),
                               atol=1e-7)
    err = ground_truth_errors(fit.calibration, groups, 100.0, 10.0)
    assert max(err["rmse"]) < 1e-8 and abs(err["force_magnitude_error_mean"]) < 1e-8
    assert err["full_scale"] == [100.0] * 3 + [10.0] * 3
    with pytest.raises(TrialSetupError, match="needs known loads"):
        fit_sfm_groups(groups, 6)


def test_fit_sfm_groups_3dof_arbitrary_frame(session) -> None:
    _, groups, known = session
    fit = fit_sfm_groups(groups[:1], 3)
    assert fit.calibration.frame == "arbitrary" and "ARBITRARY frame" in fit.notes[0]
    err = ground_truth_errors(fit.calibration, groups[:1])
    assert err["frame_free_rmse"] < 1e-8 and "full_scale" not in err
    oriented = fit_sfm_groups(groups[:1], 3, known=(known[0][:6], known[1][:6], None))
    assert max(ground_truth_errors(oriented.calibration, groups[:1])["rmse"]) < 1e-8


def test_fit_ls_groups_dof_and_reference_errors(session) -> None:
    sensor, groups, _ = session
    exact = fit_ls_groups(groups)
    assert exact.dof == 6 and exact.diagnostics["torque_excitation"] > 0.05
    assert max(ground_truth_errors(exact.calibration, groups)["rmse"]) < 1e-8
    assert fit_ls_groups(groups[:1]).dof == 3
    with pytest.raises(TrialSetupError, match="do not excite torque"):
        fit_ls_groups(groups[:1], dof=6)
    noisy = fit_ls_groups(groups, error_deg=1.0, mass_error=0.01, seed=3)
    err = ground_truth_errors(noisy.calibration, groups)
    # a +1 % mass error on a 10.8 N load: +0.108 N mean magnitude error
    assert err["force_magnitude_error_mean"] == pytest.approx(0.01 * 1.1 * 9.81, rel=0.1)
    assert "reference perturbed" in noisy.notes[0]


def test_fit_ls_groups_needs_the_wrench(session) -> None:
    _, groups, _ = session
    bare = group_trials([g.Z for g in groups], ARMS, [1.0] * 3)
    with pytest.raises(TrialSetupError, match="reference wrench of every sample"):
        fit_ls_groups(bare)
    assert ground_truth_errors(fit_ls_groups(groups).calibration, bare) is None


def test_calibration_imports_no_simulator_or_datasets() -> None:
    """calibration stays pure numpy/scipy: importing all of it loads no PyBullet, Minari or
    sfm_envs (checked in a fresh interpreter)."""
    import subprocess
    import sys

    code = ("import sys, calibration, calibration.trials, calibration.known_loads, "
            "calibration.trial_fits, calibration.collaborative\n"
            "bad = sorted({m.split('.')[0] for m in sys.modules} & "
            "{'pybullet', 'minari', 'sfm_envs', 'gymnasium', 'h5py'})\n"
            "print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout
