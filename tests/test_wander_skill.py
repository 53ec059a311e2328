"""Wander-v0 skill: a skill extracted from a real recorded demonstration acts through
``PrimitiveLibrary.policy(env)``; the PPO training path and the vectorised environments run.

PPO runs for real only in ``benchmarks/wander_ppo.py``; here a few hundred steps on two
subprocess environments check that the path works.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401
from primordial import PrimitiveLibrary
from sfm_envs.envs.wander.metrics import ESCAPE_DISTANCE
from sfm_envs.operators import make_operator
from sfm_envs.recording import record
from sfm_toolkit.skills import extract
from sfm_toolkit.wander_skills import (
    ENV_ID,
    WANDER_EXTRACTOR,
    WANDER_LAGS,
    WANDER_OBS_KEYS,
    WANDER_USE_LABELS,
    LibraryFeatures,
    demonstration_features,
    make_training_env,
    run_arena,
)

DEMO_SEED = 1027  # a 30-s teacher run with escapes (two stalls against walls)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, object]:
    root = tmp_path_factory.mktemp("wander_demo")
    record(ENV_ID, "test/wander-demo-v0", task="wander", device="scripted", episodes=1,
           seed=DEMO_SEED, data_path=root, max_episode_steps=600, stochastic=True,
           progress=False)
    return "test/wander-demo-v0", root


def test_demonstration_holds_escapes(demo: tuple[str, object]) -> None:
    from sfm_envs.recording import skill_sequences

    ds, root = demo
    sq = skill_sequences(ds, sensor_keys=list(WANDER_OBS_KEYS), data_path=root)[0]
    labels = set(np.asarray(sq.labels, dtype=str).tolist())
    assert {"cruise", "back", "turn"} <= labels
    assert sq.sensors.shape == (600, 16 + 1 + 1)


def _recipe_library(demo: tuple[str, object]) -> tuple[PrimitiveLibrary, object]:
    ds, root = demo
    res = extract(ds, obs_keys=WANDER_OBS_KEYS, lags=WANDER_LAGS, use_labels=WANDER_USE_LABELS,
                  data_path=root, **WANDER_EXTRACTOR)
    return res.library, res


def test_extracted_skill_moves_on_observations_alone(demo: tuple[str, object], tmp_path) -> None:
    lib0, _ = _recipe_library(demo)
    lib = PrimitiveLibrary.load(lib0.save(tmp_path / "skills.json"))
    assert set(lib.obs_keys) == set(WANDER_OBS_KEYS)  # in the recording's key order
    assert lib.lags == tuple(WANDER_LAGS)
    # the demonstration's two escapes turn one each way: a primitive per way (split_modes)
    assert [p.name for p in lib] == ["cruise", "back", "turn/1", "turn/2"]
    assert lib.metadata["primitive_labels"] == ["cruise", "back", "turn", "turn"]
    assert all(p.envelope is not None for p in lib)

    # an arena the demonstration never saw; the policy gets the env's observations only
    skill, extra = run_arena(lambda env: lib.policy(env), 7, 600, keep_trajectory=True)

    class Still:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(2, dtype=np.float32), None

    still, _ = run_arena(lambda env: Still(), 7, 600)
    teacher, _ = run_arena(lambda env: make_operator(env, "wander", seed=7), 7, 600,
                           deterministic=False)
    xy = extra["xy"]
    travelled = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
    assert travelled > 3.0  # 30 s at the teacher's 0.3 m/s would be 9 m
    # leaves the start by more than the metrics' escape distance (0.5 m)
    assert np.max(np.linalg.norm(xy - xy[0], axis=1)) > ESCAPE_DISTANCE
    assert skill.coverage > 3 * still.coverage
    # the benchmark's coverage target in the same arena (measured 1.3 x the teacher's), and no
    # more than 6 of the 30 s stuck (measured 0; the teacher's own run here is 0.3 by the 3-s rule)
    assert skill.coverage >= 0.8 * teacher.coverage, (skill.coverage, teacher.coverage)
    assert skill.stuck_fraction < 0.2


def test_baseline_features_are_the_librarys_own(demo: tuple[str, object]) -> None:
    """What behaviour cloning is trained on (offline) and acts on (online) is exactly the
    skill library's φ: hinges, traces restarted at the episode's start."""
    lib, res = _recipe_library(demo)
    F, A = demonstration_features(res.sequences, lib)
    sq = res.sequences[0]
    assert F[0].shape == (len(sq.actions), lib.d_f) and A[0].shape == (len(sq.actions), 2)
    online = LibraryFeatures(lib)
    obs = [{k: sq.sensors[t, sq.sensor_slices[k]] for k in lib.input_keys} for t in range(80)]
    got = np.array([online(o, episode_start=(t == 0)) for t, o in enumerate(obs)])
    np.testing.assert_allclose(got, F[0][:80], atol=1e-12)
    # a new episode restarts the traces and the history
    np.testing.assert_allclose(online(obs[0], episode_start=True), F[0][0], atol=1e-12)


def test_vectorised_envs_and_ppo_smoke(tmp_path) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_training_env(2, 200, seed=3)
    try:
        assert isinstance(venv, SubprocVecEnv) and venv.num_envs == 2
        obs = venv.reset()
        assert obs["ranges"].shape == (2, 16)
        # the two workers are different arenas / start poses
        assert not np.array_equal(obs["ranges"][0], obs["ranges"][1])
        model = PPO("MultiInputPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0,
                    device="cpu")
        model.learn(total_timesteps=256)
        assert model.num_timesteps >= 256
        model.save(tmp_path / "ppo.zip")
    finally:
        venv.close()
    loaded = PPO.load(tmp_path / "ppo.zip", device="cpu")
    env = gym.make(ENV_ID, arena_seed=2)
    o, _ = env.reset(seed=2)
    a, _ = loaded.predict(o, deterministic=True)
    assert a.shape == (2,) and np.all(np.isfinite(a))
    env.close()

