"""Keyboard teleoperation in a real PyBullet GUI window (Xvfb), driven like a person would.

``sfm-record --device keyboard`` opens the window; xdotool focuses it, and after the recorder
has taken :data:`IDLE` steps holds a motion key until :data:`HELD` steps after the first one
with the key down, lets go, and holds Enter until the recorder ends. Every wait is on the
actions the keyboard device returned (:data:`gui_session.SPY`), never on elapsed time: the
timeouts only guard against a hang. The saved dataset must hold exactly those actions (zero,
the key's action, zero), show the motion, and ``sfm-replay`` must reproduce it exactly.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import minari
import numpy as np
import pytest
from gui_session import GuiProcess, spied_record, wait_for

BIN = Path(sys.executable).parent
WINDOW = "Bullet Physics ExampleBrowser"
START_TIMEOUT = 300  # hang guards only (a loaded shared machine): the window and world
KEY_TIMEOUT = 120  # ... a key seen down or up, some steps, the end
IDLE = 20  # steps seen before the key goes down
# steps seen after the first one with the key down before the harness lets go: the run of
# held actions is longer (by however many steps the key-up takes to land), and the motion is
# checked on exactly its first HELD + 1 steps, so the check is the same however late it lands
HELD = 40
RELEASED = 20  # steps with no key seen after the key-up, before Enter


def first_step(actions: np.ndarray, held: bool, start: int = 0) -> list[int]:
    """``[k]``, the first step from ``start`` on whose action is nonzero (``held``) or zero;
    ``[]`` while there is none."""
    nonzero = np.any(actions[start:] != 0, axis=1)
    return (start + np.flatnonzero(nonzero if held else ~nonzero))[:1].tolist()


def drive(display: str, data: Path, env_id: str, dataset_id: str, key: str) -> np.ndarray:
    """Record one episode: IDLE steps, ``key`` held for more than HELD steps, released, Enter.

    Returns the actions the keyboard device returned, ``(steps, action_dim)``.
    """
    gui = GuiProcess(spied_record([env_id, "--device", "keyboard", "--dataset-id",
                                   dataset_id, "--data-path", str(data)]), display)

    def seen() -> int:
        return len(gui.actions())

    try:
        window = wait_for(lambda: gui.windows(WINDOW), START_TIMEOUT, "the PyBullet window",
                          gui.proc, gui.log)[0]
        wait_for(lambda: seen() >= IDLE, START_TIMEOUT, f"the recorder's first {IDLE} steps",
                 gui.proc, gui.log)
        # as a person clicks into the window before typing
        gui.xdotool("windowfocus", "--sync", window)
        assert gui.xdotool("getwindowfocus").strip() == window
        gui.xdotool("keydown", key)
        try:
            i0 = wait_for(lambda: first_step(gui.actions(), True), KEY_TIMEOUT,
                          f"a step with {key!r} seen down", gui.proc, gui.log)[0]
            wait_for(lambda: seen() > i0 + HELD, KEY_TIMEOUT, f"{HELD} steps more with {key!r}",
                     gui.proc, gui.log)
        finally:
            gui.xdotool("keyup", key)
        n_up = seen()
        i1 = wait_for(lambda: first_step(gui.actions(), False, n_up), KEY_TIMEOUT,
                      f"a step with {key!r} seen up", gui.proc, gui.log)[0]
        wait_for(lambda: seen() >= i1 + RELEASED, KEY_TIMEOUT,
                 f"{RELEASED} steps after the release", gui.proc, gui.log)
        # held until the recorder ends: a tap can fall between two polls of the GUI's keys
        gui.xdotool("keydown", "Return")
        try:
            rc = gui.wait(timeout=KEY_TIMEOUT)
        finally:
            gui.xdotool("keyup", "Return")
        assert rc == 0, gui.log()
    finally:
        gui.kill()
    assert "recorded 1 episode(s)" in gui.stdout, gui.log()
    return gui.actions()


def replay_exact(data: Path, dataset_id: str) -> None:
    out = subprocess.run([str(BIN / "sfm-replay"), dataset_id, "--data-path", str(data),
                          "--no-progress"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "EXACT" in out.stdout and "NOT exact" not in out.stdout, out.stdout


def held_span(seen: np.ndarray, ep: minari.EpisodeData, value: list[float]) -> slice:
    """The steps with the key held, checked: zero before, exactly ``value``, zero after.

    Exact by construction: the dataset stores the device's actions (``seen``) unchanged, and
    the key map gives ``value``, float32 of ``gain * mix @ u``, while the key is down, else 0.
    """
    np.testing.assert_array_equal(ep.actions, seen)
    hit = np.flatnonzero(np.any(ep.actions != 0, axis=1))
    assert hit.size, ep.actions
    i0, i1 = int(hit[0]), int(hit[-1]) + 1
    # the harness saw IDLE steps before the key-down and HELD more after i0 before the key-up
    assert i0 >= IDLE and i1 - i0 > HELD, (i0, i1)
    np.testing.assert_array_equal(ep.actions[:i0], 0.0)
    np.testing.assert_array_equal(ep.actions[i0:i1], np.broadcast_to(
        np.asarray(value, dtype=np.float32), (i1 - i0, len(value))))
    np.testing.assert_array_equal(ep.actions[i1:], 0.0)  # released: standing still
    # ended by Enter: kept, marked truncated, not terminated, after the key was let go
    assert ep.truncations[-1] and not ep.terminations[-1]
    assert len(ep.actions) >= i1 + RELEASED
    return slice(i0, i1)


@pytest.mark.slow
def test_keyboard_drives_wander_forward_in_the_gui(display, tmp_path, monkeypatch):
    ds_id = "test/wander-gui/keyboard-v0"
    seen = drive(display, tmp_path, "sfm_envs/Wander-v0", ds_id, "Up")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ds = minari.load_dataset(ds_id)
    assert ds.total_episodes == 1
    ep = ds[0]
    span = held_span(seen, ep, [0.6, 0.6])  # Up: both wheels at the 0.6 gain
    i0, i1 = span.start, span.start + HELD + 1  # the first HELD + 1 held steps
    pose = ep.infos["pose"]  # x, y, yaw; row k + 1 after step k (row 0: at the reset)
    d = pose[i1, :2] - pose[i0, :2]
    yaw = pose[i0, 2]
    forward = d @ [np.cos(yaw), np.sin(yaw)]
    lateral = d @ [-np.sin(yaw), np.cos(yaw)]
    # these HELD + 1 = 41 steps at 0.6 drive 0.58 m in free space (DIRECT); a wall may stop
    # it sooner
    assert forward > 0.15 and abs(lateral) < 0.3 * forward, (forward, lateral)
    # the encoders after every one of these steps: both wheels forward (0.27 after the first)
    wheel = ep.observations["wheel_speed"][i0 + 1:i1 + 1]
    assert np.all(wheel > 0.1), wheel
    replay_exact(tmp_path, ds_id)


@pytest.mark.slow
def test_keyboard_moves_the_puma_tool_along_x_in_the_gui(display, tmp_path, monkeypatch):
    ds_id = "test/puma-gui/keyboard-v0"
    seen = drive(display, tmp_path, "sfm_envs/PumaWrist-v0", ds_id, "w")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ep = minari.load_dataset(ds_id)[0]
    span = held_span(seen, ep, [0.5, 0, 0, 0, 0, 0])  # w: tool +x at 0.5
    i0, i1 = span.start, span.start + HELD + 1
    tool = ep.observations["tool_pose"]  # row k + 1 after step k: position, quaternion xyzw
    x, y, z, w = tool[i0, 3:]
    # the tool frame's x axis in the world, from the quaternion at the key press
    x_axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)])
    d = tool[i1, :3] - tool[i0, :3]
    along = d @ x_axis
    # these 41 steps move it 0.10 m (DIRECT)
    assert along > 0.05 and np.linalg.norm(d - along * x_axis) < 0.05 * along, (d, x_axis)
    step = np.diff(tool[i0:i1 + 1, :3], axis=0) @ x_axis
    assert np.all(step > 0), step  # every held step moves it along +x (2.5 mm at 0.5)
    replay_exact(tmp_path, ds_id)
