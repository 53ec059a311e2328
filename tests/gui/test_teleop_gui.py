"""Keyboard teleoperation in a real PyBullet GUI window (Xvfb), driven like a person would.

``sfm-record --device keyboard`` opens the window; xdotool focuses it, holds a motion key
for a number of recorder steps (counted on the progress bar of the terminal), releases it and
presses Enter; the saved dataset must show the motion, be kept, and ``sfm-replay`` must
reproduce it exactly.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import minari
import numpy as np
import pytest
from gui_session import GuiProcess, wait_for

BIN = Path(sys.executable).parent
WINDOW = "Bullet Physics ExampleBrowser"
START_TIMEOUT = 180  # a loaded shared machine: window, world, the first 50 steps
STEP_TIMEOUT = 120  # 50 steps: 2.5 s at 20 Hz, far slower when the machine is loaded
MIN_HELD = 40  # steps with the key seen down: 50 minus the few between a bar and the key


def drive(display: str, data: Path, env_id: str, dataset_id: str, key: str) -> GuiProcess:
    """Record one episode: ``key`` held from step ~50 to step 100, released, Enter at 150.

    The recorder's progress bar shows ``steps=N`` every 50 steps; each action follows the bar
    it waits for, so what is held when does not depend on how fast this machine steps.
    """
    gui = GuiProcess([str(BIN / "sfm-record"), env_id, "--device", "keyboard",
                      "--dataset-id", dataset_id, "--data-path", str(data)], display)
    try:
        found = wait_for(lambda: gui.windows(WINDOW), START_TIMEOUT, "the PyBullet window",
                         gui.proc, gui.log)
        window = found[0]
        wait_for(lambda: gui.steps() >= 50, START_TIMEOUT, "the first 50 steps", gui.proc,
                 gui.log)
        # as a person clicks into the window before typing
        gui.xdotool("windowfocus", "--sync", window)
        assert gui.xdotool("getwindowfocus").strip() == window
        gui.xdotool("keydown", key)
        try:
            wait_for(lambda: gui.steps() >= 100, STEP_TIMEOUT, f"50 steps with {key!r} held",
                     gui.proc, gui.log)
        finally:
            gui.xdotool("keyup", key)
        wait_for(lambda: gui.steps() >= 150, STEP_TIMEOUT, "50 steps after the release",
                 gui.proc, gui.log)
        gui.xdotool("key", "Return")
        rc = gui.wait(timeout=120)
        assert rc == 0, gui.log()
    finally:
        gui.kill()
    assert "recorded 1 episode(s)" in gui.stdout, gui.log()
    return gui


def replay_exact(data: Path, dataset_id: str) -> None:
    out = subprocess.run([str(BIN / "sfm-replay"), dataset_id, "--data-path", str(data),
                          "--no-progress"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "EXACT" in out.stdout and "NOT exact" not in out.stdout, out.stdout


def held_run(actions: np.ndarray, value: np.ndarray) -> slice:
    """The longest run of consecutive steps whose action equals ``value``."""
    hit = np.all(np.isclose(actions, value), axis=1)
    best, start = (0, 0), None
    for i, h in enumerate([*hit, False]):
        if h and start is None:
            start = i
        elif not h and start is not None:
            best = max(best, (i - start, start))
            start = None
    return slice(best[1], best[1] + best[0])


@pytest.mark.slow
def test_keyboard_drives_wander_forward_in_the_gui(display, tmp_path, monkeypatch):
    ds_id = "test/wander-gui/keyboard-v0"
    drive(display, tmp_path, "sfm_envs/Wander-v0", ds_id, "Up")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ds = minari.load_dataset(ds_id)
    assert ds.total_episodes == 1
    ep = ds[0]
    # ended by Enter: kept, marked truncated, not terminated, after the key was let go
    assert ep.truncations[-1] and not ep.terminations[-1]
    assert len(ep.actions) >= 150
    run = held_run(ep.actions, np.array([0.6, 0.6]))  # Up: both wheels at the 0.6 gain
    assert run.stop - run.start >= MIN_HELD, ep.actions
    np.testing.assert_array_equal(ep.actions[run.stop:], 0.0)  # released: standing still
    pose = ep.infos["pose"]  # (n, 3) x, y, yaw after each step
    i0, i1 = run.start, run.stop - 1
    d = pose[i1, :2] - pose[max(i0 - 1, 0), :2]
    yaw = pose[max(i0 - 1, 0), 2]
    forward = d @ [np.cos(yaw), np.sin(yaw)]
    lateral = d @ [-np.sin(yaw), np.cos(yaw)]
    # 40 steps at 0.6 drive 0.57 m in free space (DIRECT); a wall may stop it sooner
    assert forward > 0.15 and abs(lateral) < 0.3 * forward, (forward, lateral)
    wheel = ep.observations["wheel_speed"][i0 + 5:i0 + 20]  # encoders: both wheels forward
    assert np.all(wheel > 0.1), wheel
    replay_exact(tmp_path, ds_id)


@pytest.mark.slow
def test_keyboard_moves_the_puma_tool_along_x_in_the_gui(display, tmp_path, monkeypatch):
    ds_id = "test/puma-gui/keyboard-v0"
    drive(display, tmp_path, "sfm_envs/PumaWrist-v0", ds_id, "w")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ep = minari.load_dataset(ds_id)[0]
    assert ep.truncations[-1] and not ep.terminations[-1]
    run = held_run(ep.actions, np.array([0.5, 0, 0, 0, 0, 0]))  # w: tool +x at 0.5
    assert run.stop - run.start >= MIN_HELD, ep.actions
    np.testing.assert_array_equal(ep.actions[run.stop:], 0.0)
    tool = ep.observations["tool_pose"]  # (n + 1, 7): position (world), quaternion x y z w
    p0, p1 = tool[run.start, :3], tool[run.stop, :3]
    x, y, z, w = tool[run.start, 3:]
    # the tool frame's x axis in the world, from the quaternion at the key press
    x_axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)])
    d = p1 - p0
    along = d @ x_axis
    assert along > 0.05 and np.linalg.norm(d - along * x_axis) < 0.05 * along, (d, x_axis)
    replay_exact(tmp_path, ds_id)
