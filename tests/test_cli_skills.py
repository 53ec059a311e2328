"""``sfm-skills`` on recorded PumaWrist-v0 demonstrations (real Minari datasets, DIRECT)."""

from __future__ import annotations

import io
import json

import pytest

from primordial import PrimitiveLibrary
from sfm_cli.skills import main
from sfm_envs.recording import record
from sfm_toolkit.skills import mating_device

PUMA = "sfm_envs/PumaWrist-v0"
GUARDED = "sfm/t-guarded/train-v0"
MATING = "sfm/t-mating/train-v0"
MATING_TEST = "sfm/t-mating/test-v0"




@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Guarded moves (10 episodes) and matings (8 + 3 held out), with the operator's noise."""
    root = tmp_path_factory.mktemp("skills_data")
    common = {"data_path": root, "progress": False, "stochastic": True, "stream": io.StringIO()}
    record(PUMA, GUARDED, task="guarded_move", episodes=10, seed=0, **common)
    record(PUMA, MATING, task="accommodate", device=mating_device(seed=0), episodes=8, seed=0,
           **common)
    record(PUMA, MATING_TEST, task="accommodate", device=mating_device(seed=9), episodes=3,
           seed=500, **common)
    return root


@pytest.fixture(scope="module")
def libraries(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("skills_libs")
    guarded, mating = out / "guarded.json", out / "mating.json"
    assert main(["extract", GUARDED, "-o", str(guarded), "--use-labels",
                 "--data-path", str(data)]) == 0
    assert main(["extract", MATING, "-o", str(mating), "--use-labels",
                 "--data-path", str(data)]) == 0
    return {"guarded": guarded, "mating": mating}


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_extract_estimates_the_delay_and_writes_a_library(data, tmp_path, capsys):
    path = tmp_path / "skills.json"
    code, out, err = run(capsys, "extract", GUARDED, "-o", path, "--data-path", data)
    assert code == 0, err
    assert "reaction delay: 4 steps" in out  # the operator's 80 ms at 50 Hz
    assert "10 episodes" in out and "(unsupervised)" in out
    lib = PrimitiveLibrary.load(path)
    assert lib.lags == (4,) and lib.obs_keys == ("gauges",) and lib.d_s == 8 and lib.d_a == 6
    assert lib.metadata["env_id"] == PUMA
    assert lib.metadata["env_kwargs"]["task"] == "guarded_move"
    assert set(lib.metadata["primitive_labels"]) == {"guarded_move"}
    # refuses to overwrite unless asked
    code, _, err = run(capsys, "extract", GUARDED, "-o", path, "--data-path", data)
    assert code == 2 and "--overwrite" in err


def test_extract_with_labels_gives_one_primitive_per_operator_label(libraries, capsys):
    lib = PrimitiveLibrary.load(libraries["mating"])
    assert lib.metadata["primitive_labels"] == ["guarded_move", "accommodate"]
    assert len(lib) == 2 and lib.gate_model is not None


def test_recognize_compares_with_the_recorded_labels(data, libraries, capsys):
    code, out, err = run(capsys, "recognize", MATING_TEST, libraries["mating"],
                         "--data-path", data)
    assert code == 0, err
    assert "3 episodes" in out and "agreement with the recorded labels" in out
    agreement = float(out.split("agreement with the recorded labels: ")[1].split(" %")[0])
    assert agreement > 50.0
    assert "recorded 'accommodate'" in out and "recorded 'guarded_move'" in out


def test_replay_succeeds_with_the_recorded_task(libraries, capsys):
    code, out, err = run(capsys, "replay", PUMA, libraries["guarded"], "--episodes", 3)
    assert code == 0, err
    assert "3/3 successful" in out and "'task': 'guarded_move'" in out
    assert out.count("success after") == 3


def test_unsupervised_extraction_replays_the_guarded_move(data, tmp_path, capsys):
    # without --use-labels: the contact steps (the only ones exciting the force directions) used
    # to be dropped as outliers (rank 5, 2 of 5 replays reached the target force)
    path = tmp_path / "unsupervised.json"
    code, out, err = run(capsys, "extract", GUARDED, "-o", path, "--data-path", data)
    assert code == 0, err
    assert "1 primitive(s) (unsupervised)" in out and "rank 6" in out
    lib = PrimitiveLibrary.load(path)
    assert lib[0].n_samples_ == lib.metadata["n_steps"]  # every step kept
    code, out, err = run(capsys, "replay", PUMA, path, "--episodes", 5)
    assert code == 0, err
    assert "5/5 successful" in out and "0 over the force limit" in out


def test_replay_against_the_wall_with_env_kwargs(libraries, capsys):
    code, out, err = run(capsys, "replay", PUMA, libraries["guarded"], "--episodes", 1,
                         "--env-kwargs", '{"surface": "wall"}')
    assert code == 0, err
    assert "'surface': 'wall'" in out


@pytest.mark.parametrize(("argv", "expected"), [
    (["extract", GUARDED, "-o", "{tmp}/x.json", "--obs-keys", "gauges,forces"],
     "no observation key(s) ['forces']"),
    (["extract", "sfm/not-recorded/x-v0", "-o", "{tmp}/x.json"], "not found"),
    (["extract", GUARDED, "-o", "{tmp}/x.txt"], "name it e.g. skills.json"),
    (["recognize", GUARDED, "{tmp}/missing.json"], "no primitives file"),
    (["replay", PUMA, "{lib}", "--env-kwargs", '{"sensor_kwargs": {"n_gauges": 10}}'],
     "observation 'gauges' has 10 values in the env"),
    (["replay", PUMA, "{lib}", "--env-kwargs", "[1, 2]"], "JSON object"),
    (["replay", PUMA, "{lib}", "--episodes", "0"], "at least 1 episode"),
    (["replay", "sfm_envs/NoSuchEnv-v0", "{lib}"], "cannot make"),
])
def test_bad_input_is_refused_with_a_remedy(data, libraries, tmp_path, capsys, argv, expected):
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{lib}", str(libraries["guarded"]))
            for a in argv]
    if argv[0] != "replay":
        argv += ["--data-path", str(data)]
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert err.startswith("sfm-skills: error: ") and expected in err, err


def test_corrupt_or_foreign_library_file_is_refused(data, libraries, tmp_path, capsys):
    broken = tmp_path / "broken.json"
    broken.write_text(libraries["guarded"].read_text()[:200])  # truncated
    code, _, err = run(capsys, "recognize", MATING_TEST, broken, "--data-path", data)
    assert code == 2 and "not valid JSON" in err
    foreign = tmp_path / "calibration.json"
    foreign.write_text(json.dumps({"matrix": [[1.0]], "bias": [0.0]}))
    code, _, err = run(capsys, "replay", PUMA, foreign)
    assert code == 2 and "not a primitives file" in err


def test_recognize_refuses_a_library_of_other_observations(data, tmp_path, capsys):
    path = tmp_path / "pose.json"
    assert main(["extract", GUARDED, "-o", str(path), "--obs-keys", "gauges,joint_pos",
                 "--lags", "4", "--use-labels", "--data-path", str(data)]) == 0
    lib = PrimitiveLibrary.load(path)
    assert lib.d_s == 14
    capsys.readouterr()
    code, _, err = run(capsys, "replay", PUMA, path, "--episodes", 1,
                       "--env-kwargs", '{"sensor_kwargs": {"n_gauges": 6}}')
    assert code == 2 and "'gauges' has 6 values" in err


def test_bad_lags_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["extract", GUARDED, "-o", "x.json", "--lags", "four"])
    assert exc.value.code == 2
    assert "use 'auto', a delay in steps" in capsys.readouterr().err


def test_replay_writes_a_video(libraries, tmp_path, capsys):
    from PIL import Image

    gif = tmp_path / "replay.gif"
    code, out, err = run(capsys, "replay", PUMA, libraries["guarded"], "--episodes", 1,
                         "--video", gif)
    assert code == 0, err
    assert f"wrote {gif}" in out
    with Image.open(gif) as img:
        assert img.n_frames > 20 and img.size == (320, 240)
    code, _, err = run(capsys, "replay", PUMA, libraries["guarded"], "--render", "human",
                       "--video", tmp_path / "x.gif")
    assert code == 2 and "rgb_array" in err
