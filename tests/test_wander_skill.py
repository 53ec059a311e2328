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
from primordial.data import delay_embed
from sfm_envs.envs.wander.metrics import ESCAPE_DISTANCE
from sfm_envs.recording import record
from sfm_toolkit.skills import extract
from sfm_toolkit.wander_skills import (
    ENV_ID,
    WANDER_LAGS,
    WANDER_OBS_KEYS,
    DelayedFeatures,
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


def test_extracted_skill_moves_on_observations_alone(demo: tuple[str, object], tmp_path) -> None:
    ds, root = demo
    res = extract(ds, obs_keys=WANDER_OBS_KEYS, lags=WANDER_LAGS, data_path=root)
    path = res.library.save(tmp_path / "skills.json")
    lib = PrimitiveLibrary.load(path)
    assert set(lib.obs_keys) == set(WANDER_OBS_KEYS)  # in the recording's key order
    assert lib.lags == tuple(WANDER_LAGS)

    # an arena the demonstration never saw; the policy gets the env's observations only
    skill, extra = run_arena(lambda env: lib.policy(env), 7, 600, keep_trajectory=True)

    class Still:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(2, dtype=np.float32), None

    still, _ = run_arena(lambda env: Still(), 7, 600)
    xy = extra["xy"]
    travelled = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
    assert travelled > 3.0  # 30 s at the teacher's 0.3 m/s would be 9 m
    # leaves the start by more than the metrics' escape distance (0.5 m)
    assert np.max(np.linalg.norm(xy - xy[0], axis=1)) > ESCAPE_DISTANCE
    assert skill.coverage > 3 * still.coverage
    assert skill.stuck_fraction < 0.9


def test_online_features_equal_offline_embedding() -> None:
    rng = np.random.default_rng(0)
    feats = DelayedFeatures(("a", "b"), (0, 2, 5))
    obs = [{"a": rng.normal(size=3), "b": rng.normal(size=1)} for _ in range(12)]
    online = np.array([feats(o, episode_start=(t == 0)) for t, o in enumerate(obs)])
    S = np.array([np.r_[o["a"], o["b"]] for o in obs])
    np.testing.assert_array_equal(online, delay_embed(S, (0, 2, 5)))
    # a new episode forgets the past
    again = feats(obs[5], episode_start=True)
    np.testing.assert_array_equal(again, np.tile(S[5], 3))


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


def test_least_squares_library_round_trips_and_acts(demo: tuple[str, object], tmp_path) -> None:
    from sfm_toolkit.skills import load_demonstrations
    from sfm_toolkit.wander_skills import least_squares_library

    ds, root = demo
    seqs = load_demonstrations(ds, WANDER_OBS_KEYS, data_path=root)
    lib = least_squares_library(seqs, WANDER_LAGS)
    assert lib.metadata["primitive_labels"] == ["cruise", "back", "turn"]
    # each primitive is the least-squares fit on its own steps: residuals orthogonal to φ
    F = delay_embed(seqs[0].sensors, WANDER_LAGS)
    lab = np.asarray(seqs[0].labels, dtype=str)
    p = lib[0]
    m = lab == "cruise"
    R = seqs[0].actions[m] - F[m] @ p.K_.T - p.b_
    assert np.abs(R.mean(0)).max() < 1e-8
    assert np.abs(F[m].T @ R).max() / m.sum() < 1e-8
    back = lib[1]
    np.testing.assert_allclose(back.predict_features(F[lab == "back"]).mean(0),
                               seqs[0].actions[lab == "back"].mean(0), atol=1e-8)
    again = PrimitiveLibrary.load(lib.save(tmp_path / "ls.json"))
    np.testing.assert_array_equal(again[0].K_, lib[0].K_)
    env = gym.make(ENV_ID, arena_seed=7)
    obs, _ = env.reset(seed=7)
    pol = again.policy(env)
    a, _ = pol.predict(obs)
    assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    env.close()


def test_sfm_skills_extract_and_replay_on_wander(demo: tuple[str, object], tmp_path,
                                                 capsys: pytest.CaptureFixture) -> None:
    from sfm_cli.skills import main

    ds, root = demo
    out = tmp_path / "skills.json"
    assert main(["extract", ds, "-o", str(out), "--obs-keys", ",".join(WANDER_OBS_KEYS),
                 "--lags", ",".join(map(str, WANDER_LAGS)), "--data-path", str(root)]) == 0
    lib = PrimitiveLibrary.load(out)
    assert lib.lags == tuple(WANDER_LAGS) and lib.d_a == 2
    capsys.readouterr()
    assert main(["replay", ENV_ID, str(out), "--episodes", "2", "--seed", "7",
                 "--env-kwargs", '{"max_episode_steps": 300}']) == 0
    text = capsys.readouterr().out
    assert text.startswith("2 arena(s) x 0.25 min: coverage ")
    assert "arena 7:" in text and "arena 8:" in text and "steps acted by each primitive" in text
    # bad input: a key the recording does not have
    assert main(["extract", ds, "-o", str(tmp_path / "x.json"), "--obs-keys", "gauges",
                 "--data-path", str(root)]) == 2
