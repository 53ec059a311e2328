"""``sfm-skills`` on recorded PumaWrist-v0 demonstrations (real Minari datasets, DIRECT)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from primordial import PrimitiveLibrary
from sfm_cli.skills import main
from sfm_envs.recording import record, skill_sequences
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


def majority_share(dataset_id: str, data_path) -> float:
    """Percentage of the recorded steps that carry the most frequent operator label."""
    labels = np.concatenate([sq.labels for sq in skill_sequences(
        dataset_id, sensor_keys=None, data_path=data_path)])
    return 100.0 * np.unique(labels, return_counts=True)[1].max() / labels.size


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
    # 'accommodate' alone is 69 % of the steps: a recogniser must beat the majority label by
    # half the way to 100 % (measured 100 %)
    majority = majority_share(MATING_TEST, data)
    assert agreement > (majority + 100.0) / 2, (agreement, majority)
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


@pytest.mark.parametrize(("argv", "expected"), [
    (["--hinges", "gauges"], "--hinges 'gauges': use KEY:V1,V2"),
    (["--traces", "gauges:ten"], "--traces 'gauges:ten': use KEY:V1,V2"),
    (["--traces", "gauges:5;gauges:9"], "'gauges' given twice"),
    (["--rank", "two"], "--rank 'two': use an int"),
    (["--fit", "svd"], "invalid choice: 'svd'"),
    (["--minima", "gauges"], "--minima 'gauges': use KEY:I1,I2"),
    (["--minima", "gauges:0,1.5"], "--minima 'gauges:0,1.5': use KEY:I1,I2"),
])
def test_bad_feature_and_fit_options_are_argparse_errors(capsys, argv, expected):
    with pytest.raises(SystemExit) as exc:
        main(["extract", GUARDED, "-o", "x.json", *argv])
    assert exc.value.code == 2
    assert expected in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "expected"), [
    (["--ridge", "0.1"], "--ridge 0.1 applies to --fit ls only"),
    (["--fit", "ls", "--rank", "3"], "does not apply to --fit ls"),
    (["--hinges", "gauges:5", "--hinges", "gauges:9"], "gives ['gauges'] more than once"),
    (["--gate-keys", ","], "--gate-keys is empty"),
    (["--traces", "speed:5"], "traces of ['speed']: no such observation key"),
    (["--hinges", "gauges:500,100"], "strictly ascending"),
    (["--hinges", "joint_pos:0.1"], "not among the primitives' observation keys"),
    (["--minima", "gauges:0,8"], "names component 8, but 'gauges' has 8"),
    (["--minima", "gauges:1,1"], "an index repeats within a group"),
    (["--gate-keys", "trace:gauges"], "the extractor has no traces"),
    (["--fit", "ls", "--ridge", "-1"], "ridge=-1.0: use a finite"),
])
def test_bad_feature_and_fit_values_are_refused_with_a_remedy(data, tmp_path, capsys, argv,
                                                               expected):
    code, _, err = run(capsys, "extract", GUARDED, "-o", tmp_path / "x.json", "--lags", "4",
                       "--use-labels", "--data-path", data, *argv)
    assert code == 2 and err.startswith("sfm-skills: error: ") and expected in err, err
    assert not (tmp_path / "x.json").exists()


def test_extract_passes_fit_rank_and_gate_keys_through(data, tmp_path, capsys):
    path = tmp_path / "ls.json"
    code, out, err = run(capsys, "extract", MATING, "-o", path, "--lags", "4", "--use-labels",
                         "--fit", "ls", "--ridge", "0", "--data-path", data)
    assert code == 0, err
    assert "fit: ridge least squares, ridge 0" in out
    assert "features: the observations at each delay (d_f=8)" in out
    lib = PrimitiveLibrary.load(path)
    assert lib.metadata["fit"] == "ls" and lib.metadata["ridge"] == 0.0
    assert lib.feature_map is None
    path = tmp_path / "tls.json"
    code, out, err = run(capsys, "extract", MATING, "-o", path, "--lags", "4", "--use-labels",
                         "--rank", "full", "--gate-keys", "gauges", "--data-path", data)
    assert code == 0, err
    lib = PrimitiveLibrary.load(path)
    assert lib.metadata["rank"] == "full" and lib.metadata["gate_keys"] == ["gauges"]
    assert lib.gate_model.features.tolist() == list(range(8))
    assert "gate on ['gauges']" in out


WANDER = "sfm_envs/Wander-v0"
WANDER_DEMO = "test/wander-cli-v0"


def _record_teacher(tmp_path_factory, dataset_id: str, seed: int, steps: int):
    """A directory holding one stochastic episode of ``steps`` steps of the Wander teacher."""
    root = tmp_path_factory.mktemp(dataset_id.replace("/", "_"))
    record(WANDER, dataset_id, task="wander", device="scripted", episodes=1, seed=seed,
           data_path=root, max_episode_steps=steps, stochastic=True, progress=False,
           stream=io.StringIO())
    return root


@pytest.fixture(scope="module")
def wander_data(tmp_path_factory):
    """60 s of the Wander teacher with escapes (cruise, back, turn labels): enough steps of
    each for primitives on 56 step features (30 s held 35 back steps)."""
    return _record_teacher(tmp_path_factory, WANDER_DEMO, seed=1027, steps=1200)


def test_wander_hinges_traces_and_ls_from_the_command_line(wander_data, tmp_path, capsys):
    path = tmp_path / "wander.json"
    code, out, err = run(
        capsys, "extract", WANDER_DEMO, "-o", path, "--obs-keys", "ranges,bump,stalled",
        "--lags", "0", "--use-labels", "--fit", "ls", "--hinges", "ranges:0.15,0.3,0.6",
        "--minima", "ranges:0,1,15;ranges:7,8,9",
        "--traces", "bump:10,40;stalled:10,40", "--traces", "wheel_speed:5",
        "--gate-keys", "trace:bump,trace:stalled,trace:wheel_speed", "--data-path", wander_data)
    assert code == 0, err
    assert ("features: ranges + min of [0, 1, 15] + min of [7, 8, 9] hinges at 0.15, 0.3, 0.6; "
            "bump raw; stalled raw; trace:bump tau 10, 40 steps; trace:stalled tau 10, 40 steps; "
            "trace:wheel_speed tau 5 steps (gate only) (d_x=56, d_y=6, d_f=62)") in out
    assert "fit: ridge least squares, ridge 0.001" in out
    lib = PrimitiveLibrary.load(path)
    assert lib.input_keys == ("ranges", "bump", "stalled", "wheel_speed")
    assert len(lib.metadata["first_observation"]) == lib.d_s == 18  # the obs keys only
    # one escape turns each way: a primitive per way (the Wander default split_modes)
    assert [p.name for p in lib] == ["cruise", "back", "turn/1", "turn/2"]
    assert all(np.all(p.K_[:, -2:] == 0.0) for p in lib)  # wheel_speed's trace: gate only
    assert lib.gate_model.features.tolist() == list(range(56, 62))
    assert lib.feature_map.minima == {"ranges": ((0, 1, 15), (7, 8, 9))}
    # recognising loads wheel_speed too; replaying reads it from the env
    code, out, err = run(capsys, "recognize", WANDER_DEMO, path, "--data-path", wander_data)
    assert code == 0, err
    agreement = float(out.split("agreement with the recorded labels: ")[1].split(" %")[0])
    majority = majority_share(WANDER_DEMO, wander_data)  # cruise: 84 % (measured 95.8 %)
    assert agreement > (majority + 100.0) / 2, (agreement, majority)
    code, out, err = run(capsys, "replay", WANDER, path, "--episodes", 1, "--seed", 7,
                         "--env-kwargs", '{"max_episode_steps": 200}')
    assert code == 0, err
    assert "arena 7:" in out and "steps acted by each primitive: cruise" in out


WAYS = "test/wander-ways-v0"


@pytest.fixture(scope="module")
def ways_data(tmp_path_factory):
    """2 minutes of the default teacher with six escapes, three turning each way."""
    return _record_teacher(tmp_path_factory, WAYS, seed=1037, steps=2400)


def test_split_modes_is_a_default_and_an_option(ways_data, tmp_path, capsys):
    """Wander's default fits a turn primitive per way; --split-modes overrides the separation."""
    path = tmp_path / "ways.json"
    code, out, err = run(capsys, "extract", WAYS, "-o", path, "--data-path", ways_data)
    assert code == 0, err
    assert "more than 8 within-run sigmas apart in action: one per way" in out
    assert "[2] turn/1" in out and "[3] turn/2" in out
    assert PrimitiveLibrary.load(path).metadata["primitive_labels"] == [
        "cruise", "back", "turn", "turn"]
    code, out, err = run(capsys, "extract", WAYS, "-o", tmp_path / "whole.json",
                         "--split-modes", "1e9", "--data-path", ways_data)
    assert code == 0, err
    assert "overridden: split_modes" in out
    lib = PrimitiveLibrary.load(tmp_path / "whole.json")
    assert [p.name for p in lib] == ["cruise", "back", "turn"]
    assert lib.metadata["split_modes"] == 1e9


def test_reaction_delay_is_a_default_and_an_option(ways_data, tmp_path, capsys):
    """Wander's default pairs each observation with the action its teacher took its reaction
    time later (the default teacher: 4 steps, found from the data); --reaction-delay D sets it,
    and a bad value says what to give."""
    path = tmp_path / "auto.json"
    code, out, err = run(capsys, "extract", WAYS, "-o", path, "--data-path", ways_data)
    assert code == 0, err
    assert "--reaction-delay auto" in out
    assert "each observation paired with the action taken 4 steps later" in out
    assert PrimitiveLibrary.load(path).metadata["reaction_delays"] == {WAYS: 4}
    code, out, err = run(capsys, "extract", WAYS, "-o", tmp_path / "d0.json",
                         "--reaction-delay", "0", "--data-path", ways_data)
    assert code == 0, err
    assert "overridden: reaction_delay" in out
    assert PrimitiveLibrary.load(tmp_path / "d0.json").metadata["reaction_delays"] == {WAYS: 0}
    with pytest.raises(SystemExit) as stop:
        run(capsys, "extract", WAYS, "-o", tmp_path / "x.json",
            "--reaction-delay", "soon", "--data-path", ways_data)
    assert stop.value.code == 2
    assert "give a delay in steps (an int >= 0) or auto" in capsys.readouterr().err
