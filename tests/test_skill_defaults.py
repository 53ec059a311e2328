"""Extraction defaults per environment: ``sfm-skills extract DATASET -o skills.json`` with no
options on PumaWrist-v0 and Wander-v0 datasets (real PyBullet DIRECT, real Minari datasets),
options overriding the defaults, and the generic module free of environment modules."""

from __future__ import annotations

import io
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401 - registers the environments
from primordial import PrimitiveLibrary
from sfm_cli.skills import main
from sfm_envs.recording import record

PUMA = "sfm_envs/PumaWrist-v0"
WANDER = "sfm_envs/Wander-v0"


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("defaults_data")
    common = {"data_path": root, "progress": False, "stochastic": True, "stream": io.StringIO()}
    # 10 episodes, as tests/test_cli_skills.py: since each episode's scripted operator is seeded
    # by its own seed (parallel recording), 6 no longer single out the 4-step delay (3: 0.0108,
    # 4: 0.0109 held-out RMS)
    record(PUMA, "test/puma-guarded-v0", task="guarded_move", episodes=10, seed=0, **common)
    record(PUMA, "test/puma-calibrate-v0", task="calibrate", episodes=1, seed=0,
           max_episode_steps=50, **common)
    # a 30-s teacher run with escapes (tests/test_wander_skill.py)
    record(WANDER, "test/wander-v0", task="wander", episodes=1, seed=1027, max_episode_steps=600,
           **common)
    return root


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_generic_module_imports_no_environment_module() -> None:
    code = ("import sys, sfm_toolkit.skills as s; "
            "bad = [m for m in sys.modules if m.startswith(('sfm_envs', 'pybullet')) or "
            "(m.startswith('sfm_toolkit.') and m.endswith('_skills'))]; "
            "assert not bad, bad; "
            "s.true_controller; assert 'sfm_toolkit.puma_skills' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_each_environment_has_its_module() -> None:
    from sfm_toolkit.skills import skills_modules

    assert skills_modules() == {PUMA: "sfm_toolkit.puma_skills",
                                WANDER: "sfm_toolkit.wander_skills",
                                "sfm_envs/FingerPress-v0": "sfm_toolkit.finger_skills"}


def test_puma_no_options_gives_a_guarded_move_that_reaches_contact(data, tmp_path, capsys):
    from sfm_toolkit.puma_skills import run_policy

    path = tmp_path / "guarded.json"
    code, out, err = run(capsys, "extract", "test/puma-guarded-v0", "-o", path, "--data-path", data)
    assert code == 0, err
    assert out.startswith("defaults for sfm_envs/PumaWrist-v0 (task guarded_move, from "
                          "sfm_toolkit.puma_skills): --obs-keys gauges --lags auto")
    assert "reaction delay: 4 steps" in out and "(unsupervised)" in out
    lib = PrimitiveLibrary.load(path)
    assert lib.metadata["extraction"]["defaults"]["source"] == "sfm_toolkit.puma_skills"
    env = gym.make(PUMA, task="guarded_move")
    try:
        s = run_policy(env, lib.policy(env), range(1000, 1003))
    finally:
        env.close()
    assert all(e.success for e in s.episodes), s.describe()  # contact, held at 10 N
    assert all(5.0 < e.final_force < 15.0 and not e.exceeded for e in s.episodes)


def test_puma_calibrate_task_has_no_defaults(data, tmp_path, capsys):
    code, _, err = run(capsys, "extract", "test/puma-calibrate-v0", "-o", tmp_path / "c.json",
                       "--data-path", data)
    assert code == 2 and "no skill defaults" in err and "--obs-keys" in err


def test_wander_no_options_gives_a_skill_that_moves(data, tmp_path, capsys):
    from sfm_envs.envs.wander.metrics import ESCAPE_DISTANCE
    from sfm_toolkit.wander_skills import WANDER_EXTRACT_ARGS, run_arena

    path = tmp_path / "wander.json"
    code, out, err = run(capsys, "extract", "test/wander-v0", "-o", path, "--data-path", data)
    assert code == 0, err  # before: "has no observation key(s) ['gauges']"
    first = out.splitlines()[0]
    assert first.startswith("defaults for sfm_envs/Wander-v0 (from sfm_toolkit.wander_skills)")
    assert " ".join(WANDER_EXTRACT_ARGS) in first and "overridden" not in first
    # the lag of the features is not the operator's reaction delay, which pairs the steps
    assert "observation lag: 0 steps (given)" in out and "reaction delay: 0" not in out
    assert "each observation paired with the action taken" in out
    lib = PrimitiveLibrary.load(path)
    assert lib.metadata["primitive_labels"] == ["cruise", "back", "turn", "turn"]  # both ways
    assert lib.metadata["fit"] == "ls" and all(p.envelope is not None for p in lib)
    m, extra = run_arena(lambda env: lib.policy(env), 7, 400, keep_trajectory=True)
    xy = extra["xy"]
    assert np.max(np.linalg.norm(xy - xy[0], axis=1)) > ESCAPE_DISTANCE  # it moves away
    assert m.stalled_fraction < 0.1 and m.stuck_fraction < 0.3


def test_options_override_the_defaults(data, tmp_path, capsys):
    path = tmp_path / "w.json"
    code, out, err = run(capsys, "extract", "test/wander-v0", "-o", path, "--data-path", data,
                         "--no-use-labels", "--fit", "tls", "--lags", "0,2")
    assert code == 0, err
    assert "overridden: lags, use_labels, fit" in out.splitlines()[0]
    assert "(unsupervised)" in out and "TLS" in out
    lib = PrimitiveLibrary.load(path)
    assert lib.lags == (0, 2) and lib.metadata.get("fit", "tls") == "tls"
    assert lib.feature_map is not None  # the hinges and traces still come from the defaults
    # --no-defaults: nothing from the environment
    code, out, err = run(capsys, "extract", "test/wander-v0", "-o", tmp_path / "n.json",
                         "--data-path", data, "--no-defaults", "--obs-keys", "ranges",
                         "--lags", "0")
    assert code == 0, err
    assert not out.startswith("defaults for") and "d_f=16" in out
    code, _, err = run(capsys, "extract", "test/wander-v0", "-o", tmp_path / "m.json",
                       "--data-path", data, "--no-defaults")
    assert code == 2 and "--obs-keys" in err


def test_python_one_call_uses_and_overrides_the_defaults(data):
    from sfm_toolkit.skills import extract
    from sfm_toolkit.wander_skills import WANDER_DEFAULTS

    res = extract("test/wander-v0", data_path=data)
    assert res.defaults == WANDER_DEFAULTS and res.overridden == ()
    assert res.library.metadata["action_envelope"] == 0.03
    res = extract("test/wander-v0", data_path=data, action_envelope=None, ridge=0.01)
    assert res.overridden == ("action_envelope", "ridge")
    assert res.library.metadata.get("action_envelope") is None
    assert all(p.envelope is None for p in res.library)
    with pytest.raises(ValueError, match="different defaults"):
        extract(["test/wander-v0", "test/puma-guarded-v0"], data_path=data)


def test_a_demonstration_without_escapes_is_named_in_the_summary(data):
    """The first 150 steps of a teacher run: cruise only, no bump, no stall. The summary says
    the library cannot back up or turn and why, and that the gate's flags never rose."""
    from sfm_toolkit.skills import extract

    record(WANDER, "test/wander-calm-v0", task="wander", episodes=1, seed=1027,
           max_episode_steps=150, data_path=data, progress=False, stochastic=True,
           stream=io.StringIO())
    res = extract("test/wander-calm-v0", data_path=data)
    assert res.library.metadata["primitive_labels"] == ["cruise"]
    warnings = res.warnings()
    assert any("no 'back', 'turn' step" in w and "--policy skills.json" in w for w in warnings)
    assert any("'bump' is 0 on every demonstrated step" in w for w in warnings)
    assert any("too few labelled steps to estimate the operator's reaction delay" in w
               for w in warnings)  # 150 steps: the pairs as recorded, said
    assert all(f"warning: {w}" in res.summary() for w in warnings)
    full = extract("test/wander-v0", data_path=data)  # escapes: the labels are all there
    assert not any("step in the demonstration" in w for w in full.warnings())


def test_every_environment_default_reads_back_from_its_command_line() -> None:
    """``SkillDefaults.cli_args()`` (what the summary prints) parses back into the same
    ``SkillExtractor`` options, the Wander minima included; the front sector follows the ring."""
    from sfm_cli.skills import _extract_options, build_parser
    from sfm_toolkit.finger_skills import FINGER_DEFAULTS
    from sfm_toolkit.wander_skills import WANDER_DEFAULTS, front_rays, skill_defaults

    for d in (WANDER_DEFAULTS, FINGER_DEFAULTS):
        args = build_parser().parse_args(["extract", "X", "-o", "y.json", *d.cli_args()])
        assert _extract_options(args, args.fit) == dict(d.extractor)
        assert args.obs_keys == ",".join(d.obs_keys)
    assert front_rays(16) == [0, 1, 2, 14, 15] and front_rays(8) == [0, 1, 7]
    assert skill_defaults({"n_rays": 8}).extractor["minima"] == {"ranges": [[0, 1, 7]]}
    assert skill_defaults({"n_rays": 16}) is WANDER_DEFAULTS
