"""FingerPress-v0: the contact-force regression, friction, ujoint pulls, sensors, operator.

Real PyBullet (DIRECT). The generic Gymnasium/SB3 conformance checks run over every id in
``tests/envs/test_env_api.py``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401  (registers the environments)
from sfm_envs.envs.finger_press import FingerPressEnv
from sfm_envs.operators import PressOperator, make_operator
from sfm_envs.robots.finger import DOME_LINK

ENV_ID = "sfm_envs/FingerPress-v0"
NOISE_FREE = {"noise_std": 0.0, "quantize": False}
G = np.array([0.0, 0.0, -9.81])
# (force N, world direction, wrist angles yaw_a, pitch_a, yaw_b, pitch_b rad)
PRESSES = [
    (1.0, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),
    (10.0, (1.0, 0.3, 0.2), (0.3, -0.2, 0.1, 0.4)),
    (30.0, (1.0, -0.4, 0.3), (-0.6, 0.5, 0.6, -0.3)),
    (5.0, (1.0, 0.5, -0.5), (0.2, 0.6, -0.6, 0.2)),
]
#: Static press: sensor force vs the contact force + dome weight, relative to |F| (measured
#: ~1e-7), and torque vs the contact moment + dome weight moment, relative to R |F| (~1e-6).
FORCE_TOL = 1e-5
TORQUE_TOL = 1e-5


def static_press(env: FingerPressEnv, force: float, direction, wrists, lift: int = 40,
                 ramp: int = 30, hold: int = 30) -> dict:
    """Lift off, then ramp to ``force`` and hold; returns the last ``info``."""
    env.reset(seed=0)
    for _ in range(lift):
        env.step(env.action_for(-0.5 if env.coupling == "dome" else 0.0, direction, wrists))
    for k in range(ramp + hold):
        *_, info = env.step(env.action_for(force * min(1.0, (k + 1) / ramp), direction, wrists))
    return info


def expected_wrenches(env: FingerPressEnv, info: dict
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each sensor's wrench from PyBullet's contact report plus its own dome's weight, and the
    contact force on dome a (world)."""
    c = env.sim.client
    cps = c.getContactPoints(env.finger_a.body, env.finger_b.body, DOME_LINK, DOME_LINK)
    assert len(cps) >= 1, "the domes are not in contact"
    out = []
    total = np.zeros(3)
    sides = (("a", env.finger_a, 1.0, 5), ("b", env.finger_b, -1.0, 6))
    for side, finger, sign, pos_field in sides:  # cp[5], cp[6]: the points on A and on B
        R, o = info[f"rotation_{side}"], info[f"origin_{side}"]
        weight = finger.dome_mass * G
        com = R[:, 2] * 3.0 * env.dome_radius / 8.0
        f = np.zeros(3)
        t = np.cross(com, weight)
        for cp in cps:
            # normal on B (from B to A) times the normal force, plus both friction forces: on A
            fc = sign * (cp[9] * np.asarray(cp[7]) + cp[10] * np.asarray(cp[11])
                         + cp[12] * np.asarray(cp[13]))
            f += fc
            t += np.cross(np.asarray(cp[pos_field]) - o, fc)
        if side == "a":
            total = f.copy()
        out.append(np.r_[R.T @ (f + weight), R.T @ t])
    return out[0], out[1], total


@pytest.fixture(scope="module")
def env_mu05():
    env = FingerPressEnv(friction=0.5, sensor_kwargs=NOISE_FREE)
    yield env
    env.close()


@pytest.mark.parametrize("press", range(len(PRESSES)))
def test_each_sensor_reads_the_contact_force_pybullet_reports(env_mu05, press):
    env = env_mu05
    force, direction, wrists = PRESSES[press]
    info = static_press(env, force, direction, wrists)
    exp_a, exp_b, contact = expected_wrenches(env, info)
    mag = float(np.linalg.norm(contact))
    assert mag == pytest.approx(force, rel=0.02)  # the hybrid controller delivers the force
    # info's contact force is defined as this sum of PyBullet's contact report (the same floats,
    # maybe in another order: round-off only)
    np.testing.assert_allclose(info["contact_force"], contact, rtol=1e-12, atol=1e-12 * mag)
    for w, exp in ((info["wrench_a"], exp_a), (info["wrench_b"], exp_b)):
        assert np.linalg.norm(w[:3] - exp[:3]) < FORCE_TOL * mag, (w, exp)
        assert np.linalg.norm(w[3:] - exp[3:]) < TORQUE_TOL * env.dome_radius * mag, (w, exp)
    # equal and opposite: with each dome's own weight removed the magnitudes agree to ~1e-7
    fa = info["wrench_a"][:3] - info["rotation_a"].T @ (env.finger_a.dome_mass * G)
    fb = info["wrench_b"][:3] - info["rotation_b"].T @ (env.finger_b.dome_mass * G)
    assert abs(np.linalg.norm(fa) - np.linalg.norm(fb)) < 1e-5 * mag
    np.testing.assert_allclose(info["rotation_a"] @ fa, -info["rotation_b"] @ fb,
                               atol=1e-5 * mag)
    # the raw readings differ by at most the two dome weights
    raw = abs(np.linalg.norm(info["wrench_a"][:3]) - np.linalg.norm(info["wrench_b"][:3]))
    assert raw <= 2 * env.finger_a.dome_mass * 9.81 + 1e-6


def test_sliding_friction_tilts_the_force_and_adds_torque_but_keeps_it_equal_and_opposite():
    """Turning finger a's wrist under a 10 N press makes the domes slide: with friction the
    contact force leaves the line of centres (torque ~ R mu N about each sensor origin) and
    stays there when the wrist stops (static friction holds it); the sensors read the contact
    force PyBullet reports, equal and opposite. While sliding (2 rad/s) the force differs from
    the reported contact force by up to 0.23 % of |F| along the slip (measured), at rest by
    ~1e-7."""
    ratios = {}
    for mu in (0.0, 0.5):
        env = FingerPressEnv(friction=mu, sensor_kwargs=NOISE_FREE)
        try:
            static_press(env, 10.0, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
            sliding = 0.0
            for k in range(40):  # yaw a by 0.5 rad under load, then hold still
                *_, info = env.step(env.action_for(10.0, (1.0, 0.0, 0.0),
                                                   (min(0.02 * (k + 1), 0.5), 0.0, 0.0, 0.0)))
                if k < 25:
                    exp_a, _, contact = expected_wrenches(env, info)
                    err = np.linalg.norm(info["wrench_a"][:3] - exp_a[:3])
                    sliding = max(sliding, err / np.linalg.norm(contact))
            assert sliding < 0.005
            exp_a, exp_b, contact = expected_wrenches(env, info)
            mag = float(np.linalg.norm(contact))
            for w, exp in ((info["wrench_a"], exp_a), (info["wrench_b"], exp_b)):
                assert np.linalg.norm(w[:3] - exp[:3]) < FORCE_TOL * mag
                assert np.linalg.norm(w[3:] - exp[3:]) < TORQUE_TOL * env.dome_radius * mag
            fr = np.linalg.norm(info["contact_friction_force"]) / info["contact_normal_force"]
            ratios[mu] = (fr, np.linalg.norm(info["wrench_a"][3:]) / (env.dome_radius * mag))
        finally:
            env.close()
    assert ratios[0.0][0] == 0.0 and ratios[0.0][1] < 0.005  # dome weight only: ~2e-4 N m
    assert ratios[0.5][0] == pytest.approx(0.5, abs=0.02)  # slid: |f_t| = mu N, then held
    assert ratios[0.5][1] > 0.4  # the friction moment R |f_t| about each sensor origin


@pytest.mark.parametrize("force", [12.0, -12.0])
def test_ujoint_pushes_and_pulls_through_the_sensor_origins(force):
    env = FingerPressEnv(coupling="ujoint", sensor_kwargs=NOISE_FREE)
    try:
        direction = np.array([1.0, 0.3, -0.2]) / np.linalg.norm([1.0, 0.3, -0.2])
        info = static_press(env, force, direction, (0.4, -0.3, -0.5, 0.2))
        u = info["press_direction"]
        fa = info["rotation_a"] @ info["wrench_a"][:3] - env.finger_a.dome_mass * G
        fb = info["rotation_b"] @ info["wrench_b"][:3] - env.finger_b.dome_mass * G
        # pushing (f > 0) drives a along -u, pulling along +u
        np.testing.assert_allclose(fa, -force * u, atol=0.01 * abs(force))
        np.testing.assert_allclose(fb, force * u, atol=0.01 * abs(force))
        np.testing.assert_allclose(info["constraint_force"], fb, atol=0.01 * abs(force))
        # the ball joint sits at both sensor origins: constant (zero) moment arms
        np.testing.assert_allclose(info["origin_a"], info["origin_b"], atol=1e-5)
        for side in "ab":
            assert np.linalg.norm(info[f"wrench_{side}"][3:]) < 5e-4  # the dome weight's moment
        assert not info["in_contact"]
    finally:
        env.close()


def test_sensor_parameters_are_seeded_distinct_and_stable_across_resets():
    env = gym.make(ENV_ID, sensor_seeds=[3, 4])
    other = gym.make(ENV_ID, sensor_seeds=[3, 5])
    try:
        base = env.unwrapped
        sa, sb = base.sensor_a, base.sensor_b
        before = [s.true_shape for s in (sa, sb)] + [s.true_bias for s in (sa, sb)]
        for seed in (0, 1, 2):
            env.reset(seed=seed)
            for _ in range(5):
                env.step(env.action_space.sample())
        after = [s.true_shape for s in (sa, sb)] + [s.true_bias for s in (sa, sb)]
        for x, y in zip(before, after, strict=True):
            np.testing.assert_array_equal(x, y)
        assert base.sensor_a is sa and base.sensor_b is sb
        assert not np.allclose(sa.true_shape, sb.true_shape)
        assert not np.allclose(sa.true_bias, sb.true_bias)
        np.testing.assert_array_equal(other.unwrapped.sensor_a.true_shape, sa.true_shape)
        assert not np.allclose(other.unwrapped.sensor_b.true_shape, sb.true_shape)
        # a slight quadratic nonlinearity by default, different for the two sensors
        qa, qb = sa.quadratic_coefficients, sb.quadratic_coefficients
        assert 0 < np.abs(qa).max() <= 0.005 and not np.allclose(qa, qb)
    finally:
        env.close()
        other.close()


def test_observation_has_raw_gauges_only_and_info_the_true_wrenches():
    env = gym.make(ENV_ID)
    try:
        obs, info = env.reset(seed=0)
        assert set(obs) == {"gauges_a", "gauges_b", "joint_pos", "joint_vel"}
        assert obs["gauges_a"].shape == (8,) and obs["joint_pos"].shape == (10,)
        for key in ("wrench_a", "wrench_b", "rotation_a", "rotation_b", "contact_force"):
            assert key in info
        base = env.unwrapped
        op = make_operator(env, "press", seed=1)
        for _ in range(120):
            obs, *_, info = env.step(op.predict(obs)[0])
        # the gauges are the hidden sensors' counts of the true wrenches (2 counts noise)
        za = base.sensor_a.noise_free(info["wrench_a"])
        assert np.abs(obs["gauges_a"] - za).max() < 12
        assert np.abs(obs["gauges_a"] - base.sensor_b.noise_free(info["wrench_a"])).max() > 50
    finally:
        env.close()


@pytest.mark.parametrize("coupling", ["dome", "ujoint"])
def test_operator_sessions_are_deterministic(coupling):
    runs = []
    for _ in range(2):
        env = gym.make(ENV_ID, coupling=coupling)
        try:
            op = make_operator(env, "press", seed=7)
            obs, _ = env.reset(seed=11)
            trace = []
            for _ in range(200):
                obs, *_ = env.step(op.predict(obs)[0])
                trace.append(np.r_[obs["gauges_a"], obs["gauges_b"], obs["joint_pos"]])
            runs.append(np.array(trace))
        finally:
            env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def record(coupling: str = "dome", steps: int = 1800, **op_kwargs) -> dict[str, np.ndarray]:
    env = gym.make(ENV_ID, coupling=coupling)
    try:
        op = make_operator(env, seed=0, **op_kwargs)
        assert isinstance(op, PressOperator)
        obs, _ = env.reset(seed=0)
        out: dict[str, list] = {"fa": [], "fb": [], "Ra": [], "Rb": [], "cmd": []}
        for _ in range(steps):
            obs, *_, info = env.step(op.predict(obs)[0])
            out["fa"].append(info["wrench_a"][:3])
            out["fb"].append(info["wrench_b"][:3])
            out["Ra"].append(info["rotation_a"])
            out["Rb"].append(info["rotation_b"])
            out["cmd"].append(info["force_command"])
        return {k: np.array(v) for k, v in out.items()}
    finally:
        env.close()


@pytest.fixture(scope="module")
def dome_session():
    return record("dome")


def test_operator_covers_the_magnitude_range_and_both_sensing_spaces(dome_session):
    s = dome_session
    mag_a = np.linalg.norm(s["fa"], axis=1)
    peaks = np.abs(s["cmd"])
    # stratified: 12 presses hold one block of 8 log-spaced bins, the top one 18.6-30 N
    assert peaks.max() > 18.0 and np.sum((mag_a > 0.5) & (mag_a < 2.0)) > 50
    loaded = mag_a > 0.5
    for f in (s["fa"], s["fb"]):
        d = f[loaded] / np.linalg.norm(f[loaded], axis=1, keepdims=True)
        eig = np.linalg.eigvalsh(np.cov(d.T))
        # directions span 3-D in each sensor frame; the smallest variance is along the dome
        # axis (measured 0.057 for a and 0.019 for b here; 0.021 for a uniform 60-degree cap)
        assert eig.min() > 0.008, eig
    # equal magnitudes up to the dome weights and inertia during the whole session
    diff = np.abs(mag_a - np.linalg.norm(s["fb"], axis=1))
    assert np.percentile(diff[loaded], 95) < 2 * 0.005 * 9.81 + 0.02


def relative_rotation_spread(s: dict[str, np.ndarray]) -> float:
    """Largest angle (deg) between the relative orientation R_a^T R_b and its value after the
    first press's move (the reset draws small random wrist angles)."""
    rel = np.einsum("nji,njk->nik", s["Ra"][100:], s["Rb"][100:])
    cos = (np.einsum("ij,nij->n", rel[0], rel) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max())


def test_operator_varies_the_relative_orientation_unless_told_not_to(dome_session):
    assert relative_rotation_spread(dome_session) > 30.0
    fixed = record("dome", steps=400, vary_wrists=False)
    assert relative_rotation_spread(fixed) < 1.0


def test_ujoint_operator_pulls_too():
    s = record("ujoint", steps=600)
    assert (s["cmd"] < -2.0).any() and (s["cmd"] > 2.0).any()
    # pulls: sensor a's force points towards b (+x side) for some samples, pushes for others
    fa_world = np.einsum("nij,nj->ni", s["Ra"], s["fa"])
    assert (fa_world[:, 0] > 2.0).any() and (fa_world[:, 0] < -2.0).any()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"coupling": "glue"}, "coupling="), ({"sensor_seeds": [1, 1]}, "sensor_seeds"),
     ({"sensor_seeds": [1]}, "sensor_seeds"), ({"friction": -0.1}, "friction="),
     ({"max_force": 0.0}, "max_force"), ({"wrist_range": 2.0}, "wrist_range")],
)
def test_bad_kwargs_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FingerPressEnv(**kwargs)


def test_operator_rejects_other_environments_and_bad_ranges():
    env = gym.make(ENV_ID)
    try:
        with pytest.raises(ValueError, match="force_range"):
            PressOperator(env, force_range=(5.0, 1.0))
        with pytest.raises(ValueError, match="outside"):
            env.unwrapped.action_for(100.0, (1.0, 0.0, 0.0))
    finally:
        env.close()
    puma = gym.make("sfm_envs/PumaWrist-v0")
    try:
        with pytest.raises(ValueError, match="FingerPress"):
            PressOperator(puma)
    finally:
        puma.close()


@pytest.fixture(scope="module")
def calibration_sessions():
    """Gauges of a moving-wrist and a still-wrist session, and tare + known loads (exact)."""
    env = gym.make(ENV_ID, coupling="dome")
    try:
        base = env.unwrapped

        def gauges(steps: int, **kw) -> tuple[np.ndarray, np.ndarray]:
            op = make_operator(env, "press", seed=3, **kw)
            obs, _ = env.reset(seed=3)
            za, zb = [], []
            for _ in range(steps):
                obs, *_ = env.step(op.predict(obs)[0])
                za.append(obs["gauges_a"])
                zb.append(obs["gauges_b"])
            return np.array(za, float), np.array(zb, float)

        moving, still = gauges(3000), gauges(3000, vary_wrists=False)
        sa, sb = base.sensor_a, base.sensor_b
        F = 10.0 * np.array([[0.4, -0.8, -0.45], [-0.35, -0.25, -0.9], [0.65, 0.4, -0.65]])
        refs = {"known_loads": (sa.noise_free(np.c_[F, 0 * F]), F),
                "tare": sa.noise_free(np.zeros(6)),
                "known_loads_b": (sb.noise_free(np.c_[F, 0 * F]), F),
                "tare_b": sb.noise_free(np.zeros(6))}
        return moving, still, refs
    finally:
        env.close()


def test_recorded_sessions_have_the_null_space_the_identifiability_analysis_predicts(
        calibration_sessions):
    """Equal magnitudes leave a 9-dim family (with bias) when the relative orientation is
    constant, 1-dim when it varies; measured on PyBullet recordings with ``null_tol`` in the
    singular-value gap (the calibrator's default, 50x the gauge noise, also counts weakly excited
    directions: 7 and 9 here, 4 and 10 on the demo's longer sessions). Measured relative
    singular values here: moving 4.6e-4 | 7.7e-3, still 2.8e-4 ... 2.7e-3 | 7.2e-2."""
    from calibration import CollaborativeCalibrator

    moving, still, refs = calibration_sessions
    dims = {}
    for name, (za, zb) in (("moving", moving), ("still", still)):
        cc = CollaborativeCalibrator(null_tol=0.005).fit(za, zb, **refs)
        dims[name] = cc.diagnostics_["null_space_dim"]
        sv = np.sort(cc.diagnostics_["constraint_singular_values"])
        k = dims[name]
        assert sv[k] > 10 * sv[k - 1], sv[:12]  # a clear gap after the null directions
        assert sv[k - 1] < 20 * sv[0]  # and the null directions are one cluster
    assert dims == {"moving": 1, "still": 9}
