"""sfm_envs.parallel.run_tasks on real local worker processes, and a recording on two of them
(issue 20): order, errors named by their task, a SIGKILLed worker failing only its task, a
parallel recording equal to the serial one, and what a killed recording leaves to --recover."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sfm_envs.parallel import RayUnavailable, TaskError, WorkerDied, run_tasks

WANDER = "sfm_envs/Wander-v0"


def _slow_square(x: int) -> int:
    time.sleep(0.3 if x % 2 == 0 else 0.05)  # the odd ones finish first
    return x * x


def _fails_on_three(x: int) -> int:
    if x == 3:
        raise ValueError(f"three is refused ({x})")
    return x


def _dies_on_two(x: int) -> int:
    if x == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.2)
    return -x


def test_results_in_task_order_from_two_processes() -> None:
    where: list[str] = []
    got = run_tasks(_slow_square, list(range(6)), workers=2, where=where)
    assert got == [x * x for x in range(6)] == run_tasks(_slow_square, list(range(6)))
    assert len(set(where)) == 2 and str(os.getpid()) not in " ".join(where)


def test_an_error_names_its_task_and_keeps_the_others() -> None:
    with pytest.raises(TaskError, match=r"task 3 \(3\) failed: ValueError: three is refused") \
            as info:
        run_tasks(_fails_on_three, list(range(5)), workers=2)
    assert "_fails_on_three" in info.value.remote_traceback  # the worker's traceback
    got = run_tasks(_fails_on_three, list(range(5)), workers=2, return_exceptions=True)
    assert got[:3] == [0, 1, 2] and got[4] == 4 and isinstance(got[3], TaskError)
    serial = run_tasks(_fails_on_three, list(range(5)), return_exceptions=True)
    assert isinstance(serial[3], TaskError) and serial[3].index == 3


def test_a_killed_worker_fails_only_its_task() -> None:
    got = run_tasks(_dies_on_two, list(range(6)), workers=2, return_exceptions=True)
    assert isinstance(got[2], WorkerDied) and "exit code -9" in str(got[2])
    assert [got[i] for i in (0, 1, 3, 4, 5)] == [0, -1, -3, -4, -5]  # the other worker went on


def test_what_cannot_run_says_why() -> None:
    with pytest.raises(ValueError, match="module-level function"):
        run_tasks(lambda x: x, [1, 2], workers=2)
    with pytest.raises(ValueError, match="workers=0"):
        run_tasks(_slow_square, [1], workers=0)


def test_ray_missing_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # an import of ray fails as if not installed
    with pytest.raises(RayUnavailable, match=r"pip install -c constraints.txt -e '.\[ray\]'"):
        run_tasks(_slow_square, [1], ray="auto")


def test_unreachable_ray_address_fails_at_once() -> None:
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    with pytest.raises(RayUnavailable, match=f"cannot reach the Ray cluster at '127.0.0.1:{port}'"):
        run_tasks(_slow_square, [1], ray=f"127.0.0.1:{port}")
    assert time.perf_counter() - t0 < 10.0


def _episodes(root: Path, dataset_id: str) -> list[dict]:
    import minari

    from sfm_envs.recording.common import minari_path

    with minari_path(root):
        ds = minari.load_dataset(dataset_id)
        return [{"actions": ep.actions, "obs": dict(ep.observations)}
                for ep in ds.iterate_episodes()]


def _same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x["actions"], y["actions"])
        and all(np.array_equal(x["obs"][k], y["obs"][k]) for k in x["obs"])
        for x, y in zip(a, b, strict=True))


@pytest.mark.slow
def test_parallel_recording_is_the_serial_one(tmp_path: Path) -> None:
    from sfm_envs.recording.record import record

    kw = dict(episodes=3, seed=7, max_episode_steps=150, data_path=tmp_path, progress=False,
              stream=open(os.devnull, "w"))  # noqa: SIM115
    one = record(WANDER, "test/par/serial-v0", **kw)
    two = record(WANDER, "test/par/two-v0", workers=2, **kw)
    assert two.episode_steps == one.episode_steps == [150, 150, 150]
    a, b = _episodes(tmp_path, "test/par/serial-v0"), _episodes(tmp_path, "test/par/two-v0")
    assert _same(a, b)
    assert not _same(a[:1], a[1:2])  # the episodes differ: equal by seed, not by accident
    # each episode depends on its own seed only: episode 2 alone, recorded with seed 9
    alone = record(WANDER, "test/par/alone-v0", **{**kw, "episodes": 1, "seed": 9})
    assert alone.episodes == 1 and _same(_episodes(tmp_path, "test/par/alone-v0"), b[2:])
    assert not list((tmp_path / ".sfm-staging").glob("*/episode_*.npz"))  # staging removed


@pytest.mark.slow
def test_a_killed_recording_leaves_its_episodes_to_recover(tmp_path: Path) -> None:
    """SIGKILL the recording and its workers mid-run: ``--recover`` makes one dataset of the
    episodes that were complete, in seed order, equal to those of a serial recording."""
    from sfm_envs.recording.recover import recover

    cmd = [sys.executable, "-m", "sfm_envs.recording", WANDER, "--dataset-id",
           "test/par/killed-v0", "--episodes", "6", "--max-episode-steps", "300",
           "--workers", "2", "--data-path", str(tmp_path), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    staging = tmp_path / ".sfm-staging"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list(staging.glob("*/episode_*.npz"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"the recording ended before it was killed: {proc.stderr.read()}"
    os.killpg(proc.pid, signal.SIGKILL)  # the parent and its workers: one process group
    proc.wait()
    proc.stderr.close()
    done = recover(data_path=tmp_path, stream=open(os.devnull, "w"))  # noqa: SIM115
    assert len(done) == 1 and 2 <= done[0].episodes < 6
    got = _episodes(tmp_path, "test/par/killed-v0")
    from sfm_envs.recording.record import record

    record(WANDER, "test/par/ref-v0", episodes=6, max_episode_steps=300, data_path=tmp_path,
           progress=False, stream=open(os.devnull, "w"))  # noqa: SIM115
    ref = _episodes(tmp_path, "test/par/ref-v0")
    # the completed episodes are those of some seeds, in seed order: match each to its own
    matched = [next(k for k, r in enumerate(ref) if _same([g], [r])) for g in got]
    assert matched == sorted(matched)


@pytest.mark.slow
def test_sharded_calibration_statistics_merge_exactly(tmp_path: Path) -> None:
    """Each dataset's moment statistics on its own worker, merged: the statistics of one
    stream of all the readings (to round-off), and the same for 1 or 2 workers (bit for bit)."""
    from calibration.streaming import MomentStatistics
    from sfm_envs.recording.record import record
    from sfm_toolkit.calibrate import dataset_statistics, load_groups

    ids = ["test/cal/a-v0", "test/cal/b-v0"]
    for k, ds in enumerate(ids):
        record("sfm_envs/PumaWrist-v0", ds, task="calibrate", seed=k, max_episode_steps=300,
               data_path=tmp_path, progress=False, stream=open(os.devnull, "w"))  # noqa: SIM115
    two = dataset_statistics(ids, data_path=tmp_path, workers=2)
    one = dataset_statistics(ids, data_path=tmp_path)
    assert np.array_equal(one.P, two.P) and one.samples_seen == two.samples_seen
    whole = MomentStatistics(two.n_gauges)
    for ds in ids:
        for g in load_groups([ds], data_path=tmp_path)[0]:
            whole.update(g.Z)
    assert whole.samples_seen == two.samples_seen > 500
    whole = whole.shifted(two.origin)
    assert np.allclose(two.P, whole.P, rtol=1e-9, atol=1e-9 * np.abs(whole.P).max())


@pytest.mark.slow
def test_puma_replay_on_two_workers_prints_the_serial_report(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture
                                                               ) -> None:
    """``sfm-skills replay ... --workers 2``: the same outcomes, primitive shares and lines."""
    from sfm_cli.skills import main
    from sfm_envs.recording.record import record

    record("sfm_envs/PumaWrist-v0", "test/par/guarded-v0", task="guarded_move", episodes=6,
           stochastic=True, data_path=tmp_path, progress=False,
           stream=open(os.devnull, "w"))  # noqa: SIM115
    lib = tmp_path / "guarded.json"
    assert main(["extract", "test/par/guarded-v0", "-o", str(lib), "--use-labels",
                 "--data-path", str(tmp_path)]) == 0
    capsys.readouterr()
    reports = []
    for extra in ([], ["--workers", "2"]):
        assert main(["replay", "sfm_envs/PumaWrist-v0", str(lib), "--episodes", "4",
                     *extra]) == 0
        reports.append(capsys.readouterr().out)
    assert reports[0] == reports[1] and reports[0].count("seed 10") == 4
    assert main(["replay", "sfm_envs/PumaWrist-v0", str(lib), "--workers", "2", "--video",
                 str(tmp_path / "x.gif")]) == 2
    assert "runs on one worker" in capsys.readouterr().err
