"""PrimitiveLibrary: save/load, file errors, recognition input errors, the policy on an env."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from primordial import (
    ObservationSpaceError,
    PrimitiveFileError,
    PrimitiveLibrary,
    PrimordialError,
    SkillExtractor,
)


def test_save_load_round_trip_gives_identical_predictions(switching, tmp_path):
    lib = switching.lib
    path = lib.save(tmp_path / "skills.json")
    data = json.loads(path.read_text())
    assert data["format"] == "sfm-toolkit/primitives" and data["version"] == 3
    back = PrimitiveLibrary.load(path)
    assert len(back) == len(lib) and back.lags == lib.lags
    S, A, _ = switching.novel
    for p, q in zip(lib, back, strict=True):
        assert np.array_equal(p.predict(S)[0], q.predict(S)[0])
        assert np.array_equal(p.K_, q.K_) and np.array_equal(p.residual_cov_, q.residual_cov_)
    s1, s2 = lib.recognize(S, A), back.recognize(S, A)
    assert np.array_equal(s1.labels, s2.labels) and np.array_equal(s1.scores, s2.scores)
    assert np.array_equal(lib.gate(S), back.gate(S))
    assert back.to_dict() == lib.to_dict()


def test_version_1_files_load_with_the_documented_defaults(switching, tmp_path):
    lib = switching.lib
    old = {**lib.to_dict(), "version": 1}
    old["primitives"] = [{k: v for k, v in p.items() if k != "name"} for p in old["primitives"]]
    # written before novelty_penalty was stored: the novelty DP's penalty was lambda / d_a
    back = PrimitiveLibrary.load(_write(tmp_path, {k: v for k, v in old.items()
                                                   if k != "novelty_penalty"}, "v1.json"))
    assert back.novelty_penalty == lib.switch_penalty / lib.d_a
    assert all(p.name is None for p in back)
    assert np.array_equal(back.thresholds, lib.thresholds) and len(back) == len(lib)
    # version 1 files that already carried it keep their value
    back = PrimitiveLibrary.load(_write(tmp_path, old, "v1b.json"))
    assert back.novelty_penalty == lib.novelty_penalty
    # re-saving writes the current version (3)
    assert json.loads(back.save(tmp_path / "v3.json").read_text())["version"] == 3


def test_primitive_names_round_trip(switching, tmp_path):
    text = [np.array(["reach", "press", "lift"])[z] for z in switching.z]
    lib = SkillExtractor().fit(switching.S, switching.A, labels=text).library_
    back = PrimitiveLibrary.load(lib.save(tmp_path / "named.json"))
    assert [p.name for p in back] == [p.name for p in lib] and lib[0].name is not None
    assert back.to_dict() == lib.to_dict()
    assert repr(back[0]).startswith(f"Primitive({lib[0].name!r}")


def _write(tmp_path, data, name="bad.json"):
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


def test_bad_files_are_rejected_with_a_remedy(switching, tmp_path):
    good = switching.lib.to_dict()
    with pytest.raises(PrimitiveFileError, match="no primitives file"):
        PrimitiveLibrary.load(tmp_path / "missing.json")
    with pytest.raises(PrimitiveFileError, match="not valid JSON.*re-save"):
        PrimitiveLibrary.load(_write(tmp_path, json.dumps(good)[:-40]))
    with pytest.raises(PrimitiveFileError, match="version 4; .*reads versions 1, 2, 3.*newer "
                       "sfm-toolkit: update this one.*re-extract"):
        PrimitiveLibrary.load(_write(tmp_path, {**good, "version": 4}))
    for bad_version in ("2", None, 0, True):
        with pytest.raises(PrimitiveFileError, match=f"version {bad_version!r}; .*re-extract"):
            PrimitiveLibrary.load(_write(tmp_path, {**good, "version": bad_version}))
    with pytest.raises(PrimitiveFileError, match="lacks.*novelty_penalty"):
        PrimitiveLibrary.load(_write(tmp_path, {k: v for k, v in good.items()
                                                if k != "novelty_penalty"}))
    with pytest.raises(PrimitiveFileError, match="not a primitives file"):
        PrimitiveLibrary.load(_write(tmp_path, {**good, "format": "sfm-toolkit/calibration"}))
    with pytest.raises(PrimitiveFileError, match="lacks.*thresholds"):
        PrimitiveLibrary.load(_write(tmp_path, {k: v for k, v in good.items()
                                                if k != "thresholds"}))
    bad = json.loads(json.dumps(good))
    bad["primitives"][1]["K"] = [row[:-1] for row in bad["primitives"][1]["K"]]
    with pytest.raises(PrimitiveFileError, match="inconsistent"):
        PrimitiveLibrary.load(_write(tmp_path, bad))
    with pytest.raises(PrimitiveFileError, match="d_s=9"):
        PrimitiveLibrary.load(_write(tmp_path, {**good, "d_s": 9}))
    with pytest.raises(PrimitiveFileError, match="obs_keys must be a list of strings"):
        PrimitiveLibrary.load(_write(tmp_path, {**good, "obs_keys": [1, 2]}))


def test_recognize_rejects_bad_input(switching):
    S, A, _ = switching.held_out
    with pytest.raises(PrimordialError, match="8 channels|d_s=8"):
        switching.lib.recognize(S[:, :5], A)
    with pytest.raises(PrimordialError, match="actions have shape"):
        switching.lib.recognize(S, A[:-1])
    A2 = A.copy()
    A2[3, 1] = np.nan
    with pytest.raises(PrimordialError, match="NaN"):
        switching.lib.recognize(S, A2)
    segs = switching.lib.recognize([S[:100], S[100:300]], [A[:100], A[100:300]])
    assert [s.labels.shape for s in segs] == [(100,), (200,)]


class TinyContactEnv(gym.Env):
    """A point pushed against a spring wall: obs {"force": (2,), "pos": (1,)}, action (2,).

    The demonstrator acts as one of two damping controllers depending on contact."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = gym.spaces.Dict({
            "force": gym.spaces.Box(-50, 50, shape=(2,), dtype=np.float64),
            "pos": gym.spaces.Box(-10, 10, shape=(1,), dtype=np.float64),
        })
        self.action_space = gym.spaces.Box(-5, 5, shape=(2,), dtype=np.float64)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-5, -3, size=2)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        pen = max(self.x[0] - 1.0, 0.0)
        f = np.array([-30.0 * pen, 0.3 * np.sin(self.x[1])]) + self.np_random.normal(0, 0.05, 2)
        return {"force": f, "pos": np.array([self.x[0]]) + self.np_random.normal(0, 0.005, 1)}

    def step(self, action):
        self.x = self.x + 0.05 * np.clip(action, -5, 5) + self.np_random.normal(0, 0.02, 2)
        self.t += 1
        return self._obs(), 0.0, False, self.t >= 150, {}


K_FREE = np.array([[0.0, 0.0, -0.5], [0.0, 1.0, 0.0]])  # guarded move: v = -0.5 (x - 2)
B_FREE = np.array([1.0, 0.0])
K_CONTACT = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])  # accommodate: v = 0.1 (f - f_ref)
B_CONTACT = np.array([1.5, 0.5])


def demonstrator(obs):
    s = np.r_[obs["force"], obs["pos"]]  # the library's sorted key order
    if obs["pos"][0] < 1.0:
        return K_FREE @ s + B_FREE
    return K_CONTACT @ s + B_CONTACT


def record(env, n_episodes, seed):
    S, A = [], []
    rng = np.random.default_rng(seed)
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=seed + ep)
        ss, aa = [], []
        done = False
        while not done:
            a = demonstrator(obs) + rng.normal(0, 0.02, 2)
            ss.append({k: v.copy() for k, v in obs.items()})
            aa.append(a)
            obs, _, term, trunc, _ = env.step(a)
            done = term or trunc
        S.append({k: np.array([o[k] for o in ss]) for k in ss[0]})
        A.append(np.array(aa))
    return S, A


@pytest.fixture(scope="module")
def contact():
    env = TinyContactEnv()
    S, A = record(env, 12, seed=0)
    return env, SkillExtractor().fit(S, A)


def test_policy_acts_on_the_envs_dict_observations(contact):
    from stable_baselines3.common.vec_env import DummyVecEnv

    env, ext = contact
    lib = ext.library_
    assert len(lib) == 2 and lib.obs_keys == ("force", "pos")
    policy = lib.policy(env)
    obs, _ = env.reset(seed=100)
    errs, chosen = [], []
    for t in range(150):
        a, state = policy.predict(obs, episode_start=(t == 0))
        assert a.shape == (2,) and state is None
        errs.append(np.abs(a - np.clip(demonstrator(obs), -5, 5)).max())
        chosen.append(policy.last_primitive[0])
        obs, *_ = env.step(a)
    # acts like the demonstrator (noise 0.02) after the gate has settled, and switches mode
    assert np.median(errs) < 0.1
    assert len(set(chosen)) == 2
    # the same policy through SB3's vectorised API (batched dict observations)
    venv = DummyVecEnv([TinyContactEnv, TinyContactEnv])
    vobs = venv.reset()
    acts, _ = lib.policy(venv).predict(vobs, episode_start=np.ones(2, bool))
    assert acts.shape == (2, 2)


def test_policy_checks_the_env_spaces(contact):
    env, ext = contact
    lib = ext.library_

    class Wrong(TinyContactEnv):
        def __init__(self, space):
            super().__init__()
            self.observation_space = space

    Box = gym.spaces.Box
    with pytest.raises(ObservationSpaceError, match=r"lacks key\(s\) \['pos'\]"):
        lib.policy(Wrong(gym.spaces.Dict({"force": Box(-1, 1, (2,))})))
    with pytest.raises(ObservationSpaceError, match="'force' has 3 values"):
        lib.policy(Wrong(gym.spaces.Dict({"force": Box(-1, 1, (3,)), "pos": Box(-1, 1, (1,))})))
    with pytest.raises(ObservationSpaceError, match="Dict observation space"):
        lib.policy(Wrong(Box(-1, 1, (3,))))
    env2 = TinyContactEnv()
    env2.action_space = Box(-1, 1, (3,))
    with pytest.raises(ObservationSpaceError, match="d_a=2"):
        lib.policy(env2)


def test_primordial_imports_no_simulator_learning_or_dataset_package():
    import subprocess
    import sys

    code = ("import sys, primordial, primordial.transform, primordial.synthetic; "
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('pybullet', 'gymnasium', 'torch', 'stable_baselines3', 'minari', 'sfm_envs', "
            "'jax')]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
