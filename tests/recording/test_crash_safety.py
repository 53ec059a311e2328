"""A recording killed outright loses only the episode in progress, and ``--recover`` says so.

Real ``sfm-record`` processes are killed with SIGKILL (no handler runs, nothing is flushed by
Python); the staged episodes are turned into real Minari datasets and replayed exactly.
"""

from __future__ import annotations

import io
import re
import sys
from pathlib import Path

import minari
import numpy as np
import pytest
from killed_recording import record_until_killed

from sfm_envs.recording import (
    RecordingInterrupted,
    load_dataset,
    record,
    record_main,
    recover,
    replay,
)
from sfm_envs.recording.journal import Journal, staging_root
from sfm_envs.teleop import ScriptedDevice

WANDER = "sfm_envs/Wander-v0"
STEPS = 100  # steps per episode of the killed runs
DS = "test/wander/killed-v0"


def _record_until_killed(root: Path, seed: int, k: int, tmp_path: Path) -> tuple[str, int]:
    """Start ``sfm-record``; SIGKILL it once ``k`` episodes are staged. (run id, staged)."""
    (run,) = record_until_killed(
        [str(Path(sys.executable).parent / "sfm-record"), WANDER, "--episodes", "50",
         "--seed", str(seed), "--max-episode-steps", str(STEPS), "--dataset-id", DS,
         "--data-path", str(root)], root, k, tmp_path / f"record-{seed}.log")
    return run.name, len(list(run.glob("episode_*.npz")))


def test_sigkill_keeps_completed_episodes_and_recover_turns_them_into_datasets(
        tmp_path, monkeypatch, capsys):
    root = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    run_a, k_a = _record_until_killed(root, seed=0, k=2, tmp_path=tmp_path)
    assert k_a >= 2
    assert not (root / DS).exists()  # no dataset yet: the episodes wait in the staging dir
    # a second run of the same dataset id, killed too: its episodes must stay apart
    run_b, k_b = _record_until_killed(root, seed=100, k=1, tmp_path=tmp_path)
    assert run_b != run_a and k_b >= 1

    # the next recording notices the interrupted runs and says how to recover them; it takes
    # the free id, so the recovery below must not overwrite it
    out = io.StringIO()
    record(WANDER, DS, episodes=1, seed=500, max_episode_steps=5, progress=False, stream=out)
    text = out.getvalue()
    assert "2 interrupted recording(s)" in text and run_a in text and run_b in text
    assert f"{k_a} complete episode(s), {k_a * STEPS} steps" in text
    assert "sfm-record --recover" in text
    taken = (root / DS / "data" / "main_data.hdf5").read_bytes()

    assert record_main(["--recover", "--data-path", str(root)]) == 0
    out = capsys.readouterr().out
    made = dict(re.findall(r"run (\S+) \(dataset [^)]*\): recovered \d+ episode\(s\).*? as "
                           r"dataset (\S+) ", out))
    assert set(made) == {run_a, run_b}, out
    assert sorted(made.values()) == ["test/wander/killed-v1", "test/wander/killed-v2"]
    assert f"recovered {k_a} episode(s), {k_a * STEPS} steps" in out
    # the episode that was cut (its steps so far, from the last heartbeat), and the rest
    assert (f"lost: episode {k_a} was in progress (at least" in out
            and f"{k_a + 1}..49 were not started" in out) or f"{k_a}..49 were not completed" in out
    assert (root / DS / "data" / "main_data.hdf5").read_bytes() == taken  # never overwritten
    assert not any(staging_root(root).iterdir())  # both runs consumed

    for run, k, seed in ((run_a, k_a, 0), (run_b, k_b, 100)):
        ds = minari.load_dataset(made[run])
        assert ds.total_episodes == k and ds.total_steps == k * STEPS
        meta = list(ds.storage.get_episode_metadata(ds.episode_indices))
        assert [m["seed"] for m in meta] == list(range(seed, seed + k))
        assert all(len(ep.actions) == STEPS and ep.truncations[-1] for ep in ds)
        report = replay(made[run])
        assert report.exact, report.describe()
    assert minari.load_dataset(DS).total_episodes == 1


def test_a_run_killed_before_its_first_episode_is_reported_and_removed(tmp_path):
    root = tmp_path / "datasets"
    journal = Journal.create(root, {"dataset_id": DS, "env_id": WANDER, "episodes_requested": 3})
    journal.heartbeat(0, 37, force=True)
    out = io.StringIO()
    assert recover(data_path=root, stream=out) == []  # its process (this one) still holds it
    assert "no interrupted recording" in out.getvalue() and journal.path.is_dir()
    journal.release()  # as the kernel does when the process dies
    out = io.StringIO()
    (res,) = recover(data_path=root, stream=out)
    assert res.recovered_id is None and res.episodes == 0
    assert ("no episode was complete, nothing to recover; lost: episode 0 was in progress "
            "(at least 37 steps, not saved); episode(s) 1..2 were not started") in out.getvalue()
    assert not journal.path.exists()


def test_recover_filters_by_dataset_id_and_keeps_other_runs(tmp_path):
    root = tmp_path / "datasets"
    mine = Journal.create(root, {"dataset_id": "test/a/x-v0", "episodes_requested": 1})
    other = Journal.create(root, {"dataset_id": "test/b/y-v0", "episodes_requested": 1})
    mine.release()
    other.release()
    (res,) = recover(data_path=root, dataset_id="test/a/x-v0", stream=io.StringIO())
    assert res.run_id == mine.run_id
    assert not mine.path.exists() and other.path.is_dir()


def test_staged_episode_round_trip_is_bitwise(tmp_path):
    from minari.data_collector import EpisodeBuffer

    from sfm_envs.recording.journal import load_episode, save_episode

    rng = np.random.default_rng(0)
    obs = {"ranges": [rng.random(4, dtype=np.float32) for _ in range(4)],
           "pose": [rng.random(3) for _ in range(4)]}
    buf = EpisodeBuffer(id=3, seed=9, options={"arena_seed": 2}, observations=obs,
                        actions=[rng.random(2) for _ in range(3)], rewards=[0.5, 1.0, -2.0],
                        terminations=[False, False, True], truncations=[False] * 3,
                        infos={"label": ["", "cruise", "turn", "back"],
                               "nested": {"k": [np.int64(i) for i in range(4)]}})
    path = tmp_path / "episode_000000.npz"
    save_episode(path, buf, {"episode": 0})
    back, head = load_episode(path, 0)
    assert back.id == 0 and back.seed == 9 and back.options == {"arena_seed": 2}
    assert head["steps"] == 3 and list(back.observations) == ["ranges", "pose"]
    assert back.observations["ranges"].dtype == np.float32
    np.testing.assert_array_equal(back.observations["ranges"], np.stack(obs["ranges"]))
    np.testing.assert_array_equal(back.actions, np.stack(buf.actions))
    assert back.infos["label"] == ["", "cruise", "turn", "back"]
    assert back.infos["nested"]["k"].dtype == np.int64
    assert back.terminations == [False, False, True] and back.rewards == [0.5, 1.0, -2.0]
    assert not list(tmp_path.glob(".*.tmp"))  # written via a temporary name, renamed


def test_finished_and_interrupted_runs_leave_no_staging(tmp_path):
    root = tmp_path / "datasets"
    record(WANDER, "test/wander/done-v0", episodes=2, max_episode_steps=10, progress=False,
           data_path=root, stream=io.StringIO())
    assert not any(staging_root(root).iterdir())

    class CtrlC(ScriptedDevice):
        def __init__(self, env):
            super().__init__(env)
            self.calls = 0

        def action(self, obs):
            self.calls += 1
            if self.calls == 15:  # in the second episode
                raise KeyboardInterrupt
            return super().action(obs)

    with pytest.raises(RecordingInterrupted):
        record(WANDER, "test/wander/cut-v0", device=CtrlC, episodes=3, max_episode_steps=10,
               progress=False, data_path=root, stream=io.StringIO())
    assert not any(staging_root(root).iterdir())
    assert load_dataset("test/wander/cut-v0", data_path=root).total_episodes == 1


def test_a_save_that_fails_keeps_the_episodes_for_recover(tmp_path):
    root = tmp_path / "datasets"
    ds_id = "test/wander/race-v0"

    class TakesTheId(ScriptedDevice):
        """Another process takes the dataset id while this one records."""

        def action(self, obs):
            (root / ds_id / "data").mkdir(parents=True, exist_ok=True)
            return super().action(obs)

    with pytest.raises(RuntimeError, match=r"2 completed episode\(s\) are kept in") as info:
        record(WANDER, ds_id, device=TakesTheId, episodes=2, max_episode_steps=10,
               progress=False, data_path=root, stream=io.StringIO())
    assert "sfm-record --recover" in str(info.value)
    (res,) = recover(data_path=root, stream=io.StringIO())
    assert res.recovered_id == "test/wander/race-v1" and res.episode_steps == [10, 10]
    assert load_dataset(res.recovered_id, data_path=root).total_steps == 20
