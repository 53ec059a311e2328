"""Corrections end to end: a library extracted from a demonstration drives ``sfm-record
--policy skills.json`` (the toolkit's loader, the real CLI), the scripted teacher takes over,
and ``sfm-skills extract DEMO CORRECTIONS`` learns from the steps that count.

Real PyBullet, real Minari datasets, real extraction; the rules of which steps count are
checked on hand-made actor sequences with the expected masks written out.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from primordial import PrimitiveLibrary
from sfm_envs.recording import load_dataset, record, skill_sequences
from sfm_toolkit.corrections import (
    actor_flags,
    apply_corrections,
    correction_stats,
    kept_steps,
)
from sfm_toolkit.skills import SkillsError, extract

BIN = Path(sys.executable).parent
WANDER = "sfm_envs/Wander-v0"
DEMO, CORR = "test/wander/demo-v0", "test/wander/corrections-v0"


def test_which_steps_count():
    p, o = "policy", "operator"
    actors = np.array([p, p, p, p, o, o, p, p, p, o, p])
    np.testing.assert_array_equal(kept_steps(actors, "operator"), actors == o)
    np.testing.assert_array_equal(kept_steps(actors, "all"), np.ones(11, bool))
    # approved, window 2: the 2 policy steps before each takeover (t = 4 and t = 9) are out
    np.testing.assert_array_equal(kept_steps(actors, "approved", window=2),
                                  [1, 1, 0, 0, 1, 1, 1, 0, 0, 1, 1])
    with pytest.raises(ValueError, match="correction steps"):
        kept_steps(actors, "some")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("corrections")
    record(WANDER, DEMO, device="scripted", stochastic=True, seed=500, max_episode_steps=1200,
           data_path=root, progress=False)
    skills = root / "skills.json"
    out = subprocess.run([str(BIN / "sfm-skills"), "extract", DEMO, "-o", str(skills),
                          "--data-path", str(root)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    out = subprocess.run([str(BIN / "sfm-record"), WANDER, "--policy", str(skills), "--seed",
                          "41", "--episodes", "2", "--max-episode-steps", "600", "--dataset-id",
                          CORR, "--data-path", str(root), "--no-progress"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    return root, skills, out.stdout


def test_the_library_drives_and_the_teacher_takes_over(recorded):
    root, skills, stdout = recorded
    ds = load_dataset(CORR, data_path=root)
    flags = actor_flags(CORR, root)
    stats = correction_stats(CORR, root)
    assert stats.steps == 1200 and 0 < stats.operator_steps < stats.steps
    assert stats.takeovers >= 1 and f"took over {stats.takeovers} time(s)" in stdout
    assert actor_flags(DEMO, root) is None  # a demonstration has no actor flags
    # the policy's proposals are the library's gate policy on the recorded observations
    lib = PrimitiveLibrary.load(skills)
    env = gym.make(WANDER)
    for k, ep in enumerate(ds.iterate_episodes()):
        policy = lib.policy(env)
        proposed = np.asarray(ep.infos["policy_action"])[1:]
        for t in range(len(ep.actions)):
            obs = {key: np.asarray(v[t]) for key, v in ep.observations.items()}
            a, _ = policy.predict(obs, episode_start=np.array([t == 0]), deterministic=True)
            np.testing.assert_allclose(proposed[t], np.asarray(a).reshape(-1), rtol=0,
                                       atol=1e-6)
        on_policy = flags[k] == "policy"
        np.testing.assert_array_equal(ep.actions[on_policy], proposed[on_policy])
    env.close()
    out = subprocess.run([str(BIN / "sfm-replay"), CORR, "--data-path", str(root),
                          "--no-progress", "--no-state-restore"], capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr


def test_extract_from_demo_and_corrections_counts_the_operators_steps(recorded, tmp_path):
    root, _, _ = recorded
    demo_only = extract([DEMO], data_path=root)
    out = tmp_path / "corrected.json"
    run = subprocess.run([str(BIN / "sfm-skills"), "extract", DEMO, CORR, "-o", str(out),
                          "--data-path", str(root)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    lib = PrimitiveLibrary.load(out)
    assert lib.metadata["extraction"]["corrections"] == {"datasets": [CORR],
                                                         "steps": "operator"}
    # every primitive gained exactly the operator's steps of its label, nothing else
    corr = skill_sequences(CORR, sensor_keys=["ranges"], data_path=root)
    flags = actor_flags(CORR, root)
    before = {q.name: q.n_samples_ for q in demo_only.library}
    # each observation is paired with the action taken the operator's reaction time later
    # (the Wander default): a step's label counts from the corrections' delay d on
    d = lib.metadata["reaction_delays"][CORR]
    for p in lib:  # (a label the short demonstration lacks gets its own primitive)
        gained = sum(int(np.sum(((f == "operator") & (sq.labels == p.name))[d:]))
                     for f, sq in zip(flags, corr, strict=True))
        assert gained > 0 and p.n_samples_ == before.get(p.name, 0) + gained, p.name
    every = extract([DEMO, CORR], data_path=root, correction_steps="all")
    d = every.library.metadata["reaction_delays"][CORR]
    assert sum(p.n_samples_ for p in every.library) == \
        sum(p.n_samples_ for p in demo_only.library) + 1200 - d * len(corr)


def test_corrections_need_the_supervised_fit(recorded):
    root, _, _ = recorded
    seqs = skill_sequences(CORR, sensor_keys=["ranges"], data_path=root)
    with pytest.raises(SkillsError, match="use-labels"):
        apply_corrections(seqs, root, use_labels=False)
