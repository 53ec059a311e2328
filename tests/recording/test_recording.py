"""Recording demonstrations into real Minari datasets and replaying them exactly.

Everything runs real PyBullet (DIRECT) and writes real datasets under ``tmp_path`` (set as
``MINARI_DATASETS_PATH``); episodes are kept short with ``max_episode_steps``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest

import sfm_envs
from sfm_envs import ENV_IDS
from sfm_envs.recording import (
    LABEL_KEY,
    STATE_KEY,
    DatasetError,
    DatasetExistsError,
    RecordingInterrupted,
    calibration_trials,
    load_dataset,
    record,
    record_main,
    replay,
    replay_main,
    set_world_state,
    skill_sequences,
    world_layout,
    world_state,
)
from sfm_envs.teleop import ScriptedDevice

STEPS = 30  # steps per test episode
PUMA = "sfm_envs/PumaWrist-v0"
WANDER = "sfm_envs/Wander-v0"


def _ds_id(env_id: str, name: str = "scripted") -> str:
    short = env_id.split("/")[1].split("-")[0].lower()
    return f"test/{short}/{name}-v0"


class FailingDevice(ScriptedDevice):
    """The scripted operator, raising ``exc`` at step ``at_step`` of episode ``at_episode``."""

    def __init__(self, env, at_episode, at_step, exc):
        super().__init__(env)
        self.at_episode, self.at_step, self.exc = at_episode, at_step, exc
        self.episode, self.step = -1, 0

    def reset(self):
        super().reset()
        self.episode += 1
        self.step = 0

    def action(self, obs):
        if self.episode == self.at_episode and self.step == self.at_step:
            if self.exc == "sigint":
                os.kill(os.getpid(), signal.SIGINT)  # the real Ctrl-C signal
            else:
                raise self.exc
        self.step += 1
        return super().action(obs)


# -- record, load with plain Minari, recover, replay exactly: every environment ----------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_record_load_recover_and_replay_exactly(env_id, root, capsys):
    ds_id = _ds_id(env_id)
    summary = record(env_id, ds_id, episodes=2, seed=7, max_episode_steps=STEPS, progress=False)
    out = capsys.readouterr().out
    assert summary.episodes == 2 and summary.steps == 2 * STEPS
    assert summary.path == root / ds_id
    assert f"recorded 2 episode(s), {2 * STEPS} steps" in out and str(root / ds_id) in out

    ds = minari.load_dataset(ds_id)  # the standard loader, through MINARI_DATASETS_PATH
    assert ds.total_episodes == 2 and ds.total_steps == 2 * STEPS
    meta = list(ds.storage.get_episode_metadata(ds.episode_indices))
    assert [m["seed"] for m in meta] == [7, 8]
    env = ds.recover_environment()
    try:
        assert env.spec.id == env_id and env.spec.max_episode_steps == STEPS
        assert "render_mode" not in env.spec.kwargs
        assert type(env.unwrapped) is type(gym.make(env_id).unwrapped)
        # the recovered env reproduces the first observation from the stored seed
        obs, _ = env.reset(seed=meta[1]["seed"])
        first = ds[1].observations
        for key in obs:
            np.testing.assert_array_equal(obs[key], first[key][0])
    finally:
        env.close()

    for ep in ds:
        assert len(ep.actions) == STEPS and ep.truncations[-1]
        labels = ep.infos[LABEL_KEY]
        assert len(labels) == STEPS + 1 and labels[0] in (b"", "")
        assert all(len(v) > 0 for v in labels[1:])
        states = ep.infos[STATE_KEY]
        assert states.dtype == np.float64 and states.shape[0] == STEPS + 1
        assert np.all(np.isfinite(states)) and np.ptp(states, axis=0).max() > 0  # it moved

    report = replay(ds_id)
    assert report.exact, report.describe()
    assert report.max_obs_deviation == 0.0
    for e in report.episodes:
        assert e.steps == STEPS and e.state_deviation == 0.0 and e.info_deviation == 0.0
        # restoring a stored state reads back to the last bit (quaternions: up to 1 ulp-scale
        # renormalisation by Bullet)
        assert e.restore_error <= 1e-15
        assert np.isfinite(e.restore_state_deviation)


def test_puma_ground_truth_in_infos_and_calibration_loader(root):
    ds_id = "test/puma/offset-v0"
    offset = [0.05, 0.0, 0.1]
    record(PUMA, ds_id, task="calibrate", episodes=2, max_episode_steps=STEPS,
           env_kwargs={"payload_offset": offset, "payload_mass": 0.5}, progress=False)
    ds = minari.load_dataset(ds_id)
    trials = calibration_trials(ds_id)
    assert len(trials) == 2
    for k, tr in enumerate(trials):
        ep = ds[k]
        np.testing.assert_array_equal(tr.Z, ep.observations["gauges"])
        assert tr.Z.dtype == np.float64 and tr.Z.shape == (STEPS + 1, ds.observation_space[
            "gauges"].shape[0])
        assert tr.wrench.shape == (STEPS + 1, 6)
        np.testing.assert_array_equal(tr.wrench, ep.infos["wrench"])
        assert tr.payload_mass == 0.5 and tr.payload_offset.tolist() == offset
        assert tr.sensor_seed == 0 and tr.task == "calibrate" and tr.seed == k
        # the stored wrench is the true one: a 0.5 kg mass (+ adapter) hangs from the sensor
        f = np.linalg.norm(tr.wrench[:, :3], axis=1)
        assert np.all(f > 0.5 * 9.81)

    # defaults resolved from the environment when the spec kwargs do not say
    record(PUMA, "test/puma/default-v0", episodes=1, max_episode_steps=5, progress=False)
    (tr,) = calibration_trials("test/puma/default-v0")
    assert tr.payload_mass == 1.0 and tr.payload_offset.tolist() == [0.0, 0.0, 0.1]


def test_contact_task_terminations_and_labels_replay(root):
    ds_id = "test/puma/guarded-v0"
    record(PUMA, ds_id, task="guarded_move", episodes=1, max_episode_steps=60, progress=False)
    ds = minari.load_dataset(ds_id)
    ep = ds[0]
    assert set(ep.infos) >= {"wrench", "contact_force", "is_success", LABEL_KEY, STATE_KEY}
    (seq,) = skill_sequences(ds_id, sensor_keys=["gauges"])
    assert seq.sensors.shape == (len(ep.actions), ds.observation_space["gauges"].shape[0])
    assert set(seq.labels) == {"guarded_move"}
    assert replay(ds_id).exact


def test_wander_labels_are_the_teachers_modes_aligned_with_actions(root):
    modes: list[str] = []

    class Logging(ScriptedDevice):
        def action(self, obs):
            a = super().action(obs)
            modes.append(self.operator.mode)
            return a

    ds_id = "test/wander/modes-v0"
    record(WANDER, ds_id, device=lambda env: Logging(env), episodes=1, seed=2,
           max_episode_steps=400, progress=False)
    (seq,) = skill_sequences(ds_id)
    assert seq.labels.tolist() == modes
    assert seq.actions.shape == (400, 2) and seq.sensors.shape[0] == 400
    ds = minari.load_dataset(ds_id)
    ranges = ds[0].observations["ranges"][:-1]
    np.testing.assert_array_equal(seq.sensors[:, seq.sensor_slices["ranges"]], ranges)


def test_episode_options_are_stored_and_replayed(root):
    ds_id = "test/wander/options-v0"
    record(WANDER, ds_id, episodes=2, max_episode_steps=STEPS, options={"arena_seed": 11},
           progress=False)
    ds = minari.load_dataset(ds_id)
    meta = list(ds.storage.get_episode_metadata(ds.episode_indices))
    assert [int(m["options"]["arena_seed"]) for m in meta] == [11, 11]
    assert np.all(ds[0].infos["arena_seed"] == 11)
    assert replay(ds_id).exact


def test_single_episode_replay_in_a_fixed_arena_is_exact_without_warm_up(root):
    # Wander-v0 with a fixed arena used to restore a saved state at reset, and restoreState did
    # not restore the boxes' sleeping state, so episode k depended on the episodes before it.
    # The world is now rebuilt at every reset: episode 2 replays exactly on its own, and the
    # optional warm-up (episodes 0 and 1 first, unreported) gives the same.
    ds_id = "test/wander/fixed-v0"
    record(WANDER, ds_id, episodes=3, seed=3, max_episode_steps=200,
           env_kwargs={"arena_seed": 7}, progress=False)
    report = replay(ds_id, episodes=[2], state_restore=False)
    assert [e.episode for e in report.episodes] == [2] and report.warm_up_episodes == 0
    assert report.exact, report.describe()
    warmed = replay(ds_id, episodes=[2], state_restore=False, warm_up=True)
    assert warmed.warm_up_episodes == 2 and warmed.exact, warmed.describe()


# -- interruption ---------------------------------------------------------------------------------
@pytest.mark.parametrize("exc", [RuntimeError("device unplugged"), KeyboardInterrupt(),
                                 "sigint"], ids=["exception", "keyboard-interrupt", "sigint"])
def test_interrupted_recording_keeps_completed_episodes(exc, root, capsys):
    ds_id = "test/puma/interrupted-v0"
    with pytest.raises(RecordingInterrupted) as info:
        record(PUMA, ds_id, device=lambda env: FailingDevice(env, 2, 10, exc), episodes=4,
               max_episode_steps=STEPS, progress=False)
    summary = info.value.summary
    expected_cause = RuntimeError if isinstance(exc, RuntimeError) else KeyboardInterrupt
    assert isinstance(info.value.__cause__, expected_cause)
    assert summary.episodes == 2 and summary.steps == 2 * STEPS
    # a signal is handled at the next step boundary: one more step is taken
    assert summary.discarded_steps == (11 if exc == "sigint" else 10)
    out = capsys.readouterr().out
    assert "INTERRUPTED" in out and "every completed episode was kept" in out
    ds = minari.load_dataset(ds_id)
    assert ds.total_episodes == 2 and ds.total_steps == 2 * STEPS
    assert replay(ds_id).exact


def test_interrupted_recording_can_keep_the_partial_episode(root, capsys):
    ds_id = "test/wander/partial-v0"
    with pytest.raises(RecordingInterrupted) as info:
        record(WANDER, ds_id, device=lambda env: FailingDevice(env, 1, 12, KeyboardInterrupt()),
               episodes=3, max_episode_steps=STEPS, progress=False, keep_partial=True)
    assert info.value.summary.episode_steps == [STEPS, 12]
    assert "the partial one (12 steps) too" in capsys.readouterr().out
    ds = minari.load_dataset(ds_id)
    assert ds.total_episodes == 2 and len(ds[1].actions) == 12
    assert ds[1].truncations[-1] and not ds[1].terminations.any()
    assert replay(ds_id).exact


def test_interrupt_in_first_episode_writes_nothing_and_says_so(root, capsys):
    ds_id = "test/puma/nothing-v0"
    with pytest.raises(RecordingInterrupted):
        record(PUMA, ds_id, device=lambda env: FailingDevice(env, 0, 3, ValueError("x")),
               episodes=2, max_episode_steps=STEPS, progress=False)
    assert "no episode completed" in capsys.readouterr().out
    assert not (root / ds_id).exists()


# -- the overwrite guard --------------------------------------------------------------------------
def test_existing_dataset_is_never_overwritten_without_overwrite(root):
    ds_id = "test/puma/guard-v0"
    record(PUMA, ds_id, episodes=2, max_episode_steps=5, progress=False)
    main = root / ds_id / "data" / "main_data.hdf5"
    before = main.read_bytes()
    with pytest.raises(DatasetExistsError, match="--overwrite"):
        record(PUMA, ds_id, episodes=1, max_episode_steps=5, progress=False)
    assert main.read_bytes() == before
    assert minari.load_dataset(ds_id).total_episodes == 2
    record(PUMA, ds_id, episodes=1, seed=5, max_episode_steps=5, overwrite=True, progress=False)
    ds = minari.load_dataset(ds_id)
    assert ds.total_episodes == 1
    assert next(iter(ds.storage.get_episode_metadata([0])))["seed"] == 5


# -- errors ---------------------------------------------------------------------------------------
def test_missing_and_malformed_datasets_are_clear_errors_naming_the_file(root):
    with pytest.raises(DatasetError, match=str(root / "test/none/x-v0" / "data")):
        load_dataset("test/none/x-v0")
    with pytest.raises(ValueError, match="malformed"):
        load_dataset("no version")
    ds_id = "test/puma/broken-v0"
    record(PUMA, ds_id, episodes=1, max_episode_steps=5, progress=False)
    data = root / ds_id / "data"
    main = data / "main_data.hdf5"
    good = main.read_bytes()
    main.write_bytes(b"not an hdf5 file")
    with pytest.raises(DatasetError, match=str(main)):
        load_dataset(ds_id)
    main.unlink()
    with pytest.raises(DatasetError, match=str(main)):
        replay(ds_id)
    main.write_bytes(good)
    meta = data / "metadata.json"
    text = meta.read_text()
    meta.write_text("{broken")
    with pytest.raises(DatasetError, match=str(meta)):
        calibration_trials(ds_id)
    meta.write_text(text)
    # an episode group gone from the HDF5 file
    with h5py.File(main, "a") as f:
        del f["episode_0"]["infos"]
    with pytest.raises(DatasetError, match="label"):
        skill_sequences(ds_id)
    # a dataset without raw gauges cannot feed calibration
    record(WANDER, "test/wander/nogauges-v0", episodes=1, max_episode_steps=5, progress=False)
    with pytest.raises(DatasetError, match="'gauges'"):
        calibration_trials("test/wander/nogauges-v0")
    with pytest.raises(DatasetError, match="out of range"):
        replay("test/wander/nogauges-v0", episodes=[3])


def test_bad_arguments_fail_before_anything_is_written(root, tmp_path):
    with pytest.raises(ValueError, match="malformed"):
        record(PUMA, "no-version", episodes=1, progress=False)
    with pytest.raises(ValueError, match="not registered"):
        record("sfm_envs/Nope-v0", "test/x/y-v0", episodes=1, progress=False)
    with pytest.raises(ValueError, match="None"):
        record(WANDER, "test/x/y-v0", episodes=1, options={"arena_seed": None}, progress=False)
    with pytest.raises(ValueError, match="does not apply"):
        record(WANDER, "test/x/y-v0", task="calibrate", episodes=1, progress=False)
    with pytest.raises(ValueError, match="JSON"):
        record(PUMA, "test/x/y-v0", episodes=1, env_kwargs={"payload_mass": object()},
               progress=False)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        record(PUMA, "test/x/y-v0", episodes=1, data_path=a_file, progress=False)
    assert not (root / "test").exists()


def test_recorded_env_spec_is_headless():
    # a human device records with the GUI open; the dataset must recover a headless env
    from sfm_envs.recording import _clean_spec

    env = gym.make(PUMA, render_mode="rgb_array", max_episode_steps=7)
    try:
        assert env.spec.kwargs.get("render_mode") == "rgb_array"
        spec = _clean_spec(env)
        assert "render_mode" not in spec.kwargs and spec.max_episode_steps == 7
        assert env.spec.kwargs.get("render_mode") == "rgb_array"  # the env's own spec intact
        again = gym.make(spec)
        assert again.unwrapped.render_mode is None
        again.close()
    finally:
        env.close()


def test_info_structure_is_fixed(root):
    from sfm_envs.recording import _make_step_callback, _RecordingContext

    env = gym.make(PUMA, max_episode_steps=5)
    try:
        ctx = _RecordingContext()
        cb = _make_step_callback(ctx)()
        obs, info = env.reset(seed=0)
        cb(env=env, obs=obs, info=info)
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        data = cb(env=env, obs=obs, info=info, action=np.zeros(6), rew=r, terminated=term,
                  truncated=trunc)
        assert data["info"]["saturated"].dtype == np.bool_
        assert data["info"]["time"].dtype == np.float64
        with pytest.raises(ValueError, match=r"new \['extra'\]"):
            cb(env=env, obs=obs, info={**info, "extra": 1.0}, action=np.zeros(6), rew=r,
               terminated=term, truncated=trunc)
        with pytest.raises(ValueError, match="changed"):
            cb(env=env, obs=obs, info={**info, "time": np.zeros(2)}, action=np.zeros(6),
               rew=r, terminated=term, truncated=trunc)
        with pytest.raises(ValueError, match="no None"):
            cb(env=env, obs=obs, info={**info, "time": None}, action=np.zeros(6), rew=r,
               terminated=term, truncated=trunc)
    finally:
        env.close()


# -- the simulator state ---------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_world_state_round_trip_into_a_fresh_environment(env_id):
    a, b = gym.make(env_id), gym.make(env_id)
    try:
        a.reset(seed=1)
        for _ in range(20):
            a.step(a.action_space.sample())
        ca, cb = a.unwrapped.sim.client, b.unwrapped.sim.client
        s = world_state(ca)
        b.reset(seed=1)  # the same static world (arena, table), the robot elsewhere in time
        assert np.max(np.abs(world_state(cb) - s)) > 0
        set_world_state(cb, s)
        assert np.max(np.abs(world_state(cb) - s)) <= 1e-15
        with pytest.raises(ValueError, match="shape"):
            set_world_state(cb, s[:-1])
        assert sum(x.size for x in world_layout(ca)) == s.size
    finally:
        a.close()
        b.close()


# -- command line ---------------------------------------------------------------------------------
def test_cli_record_and_replay(root, tmp_path, capsys):
    ds_id = "test/puma/cli-v0"
    argv = [PUMA, "--task", "calibrate", "--device", "scripted", "--episodes", "2",
            "--dataset-id", ds_id, "--seed", "3", "--max-episode-steps", str(STEPS)]
    assert record_main(argv) == 0
    out = capsys.readouterr().out
    assert f"dataset {ds_id} at {root / ds_id}" in out
    assert record_main(argv) == 2  # the overwrite guard
    assert "already exists" in capsys.readouterr().err
    assert record_main(argv + ["--overwrite", "--episodes", "1"]) == 0
    capsys.readouterr()

    gif = tmp_path / "replay.gif"
    assert replay_main([ds_id, "--episode", "0", "--video", str(gif)]) == 0
    out = capsys.readouterr().out
    assert "largest deviation from the recorded observations: 0 (EXACT)" in out
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == STEPS + 1 and im.size == (320, 240)
    frames = tmp_path / "frames"
    assert replay_main([ds_id, "--video", str(frames), "--no-state-restore"]) == 0
    assert len(list(frames.glob("frame_*.png"))) == STEPS + 1
    thin = tmp_path / "thin"
    assert replay_main([ds_id, "--video", str(thin), "--video-stride", "4"]) == 0
    assert len(list(thin.glob("frame_*.png"))) == -(-(STEPS + 1) // 4)
    assert "(EXACT)" in capsys.readouterr().out  # rendering only some frames changes nothing
    capsys.readouterr()
    mp4 = tmp_path / "out.mp4"  # imageio-ffmpeg is a dependency: MP4 works out of the box
    assert replay_main([ds_id, "--video", str(mp4)]) == 0 and mp4.stat().st_size > 0
    assert replay_main([ds_id, "--video", str(tmp_path / "out.txt")]) == 2
    assert "use .gif, .mp4 or a directory" in capsys.readouterr().err
    assert replay_main(["test/puma/missing-v0"]) == 2
    assert "not found" in capsys.readouterr().err


def test_console_scripts_with_data_path(tmp_path):
    bindir = Path(sys.executable).parent
    data = tmp_path / "elsewhere"
    env = {k: v for k, v in os.environ.items() if k != "MINARI_DATASETS_PATH"}
    env["HOME"] = str(tmp_path)  # Minari's default root would be under here: must stay unused
    rec = subprocess.run(
        [str(bindir / "sfm-record"), WANDER, "--task", "wander", "--device", "scripted",
         "--episodes", "2", "--dataset-id", "test/wander/cli-v0", "--data-path", str(data),
         "--max-episode-steps", "20"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert rec.returncode == 0, rec.stderr
    assert f"at {data / 'test/wander/cli-v0'}" in rec.stdout
    assert "episode 2/2 done" in rec.stderr and "\r" not in rec.stderr  # a log: one line each
    assert (data / "test/wander/cli-v0/data/main_data.hdf5").is_file()
    assert not (tmp_path / ".minari").exists()
    rep = subprocess.run(
        [str(bindir / "sfm-replay"), "test/wander/cli-v0", "--data-path", str(data)],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert rep.returncode == 0, rep.stderr
    assert "(EXACT)" in rep.stdout
    meta = json.loads((data / "test/wander/cli-v0/data/metadata.json").read_text())
    rec_meta = json.loads(meta["sfm_recording"])
    assert rec_meta["env_id"] == WANDER and rec_meta["device"] == "scripted"
    assert sfm_envs.ENV_IDS  # the package the scripts import
