"""Taking over from a skill in a real PyBullet GUI window (Xvfb), as a person would (item 4).

``sfm-record sfm_envs/Wander-v0 --device keyboard --policy skills.json`` opens the window with
a library extracted from a short demonstration driving. The harness lets the policy drive for
:data:`PRE` steps, then xdotool holds the up arrow until the recorder has stepped :data:`HELD`
times with it down, lets go, lets the policy drive :data:`RELEASED` steps more and holds Enter
until the recorder ends. Every wait is on what the keyboard device returned
(:data:`gui_session.SPY`: the takeover device reads the keys through the real
``KeyboardDevice`` at every step), never on elapsed time. The recorded ``actor`` flags must be
``"operator"`` exactly on the steps the key was seen down, the actions there the key's, the
policy's proposal (a fresh library policy on the recorded observations) everywhere else, and
``sfm-replay`` must reproduce the episode exactly.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gui_session import GuiProcess, spied_record, wait_for

from primordial import PrimitiveLibrary
from sfm_envs.recording import load_dataset, record
from sfm_toolkit.skills import extract

BIN = Path(sys.executable).parent
WANDER = "sfm_envs/Wander-v0"
WINDOW = "Bullet Physics ExampleBrowser"
START_TIMEOUT = 300  # hang guards only
KEY_TIMEOUT = 120
PRE = 30  # steps the policy drives before the key goes down
HELD = 40  # steps seen with the key down before it is let go
RELEASED = 20  # steps the policy drives after the release, before Enter
UP = [0.6, 0.6]  # the up arrow: both wheels at the key map's gain


@pytest.fixture(scope="module")
def skills(tmp_path_factory) -> Path:
    """A library from one minute of the teacher's driving (default extraction)."""
    root = tmp_path_factory.mktemp("demo")
    record(WANDER, "test/wander-gui/demo-v0", device="scripted", stochastic=True, seed=500,
           max_episode_steps=1200, data_path=root, progress=False)
    path = root / "skills.json"
    extract(["test/wander-gui/demo-v0"], data_path=root).library.save(path)
    return path


def _phase(gui: GuiProcess, done, what: str) -> None:
    wait_for(done, KEY_TIMEOUT, what, gui.proc, gui.log)


@pytest.mark.slow
def test_a_held_key_takes_over_from_the_skill_and_release_hands_back(display, tmp_path,
                                                                     skills):
    ds_id = "test/wander-gui/takeover-v0"
    gui = GuiProcess(spied_record([WANDER, "--device", "keyboard", "--policy", str(skills),
                                   "--dataset-id", ds_id, "--data-path", str(tmp_path)]),
                     display)

    def seen() -> int:
        return len(gui.actions())

    def held_steps() -> np.ndarray:
        return np.flatnonzero(np.any(gui.actions() != 0, axis=1))

    try:
        window = wait_for(lambda: gui.windows(WINDOW), START_TIMEOUT, "the PyBullet window",
                          gui.proc, gui.log)[0]
        wait_for(lambda: seen() >= PRE, START_TIMEOUT, f"{PRE} steps driven by the policy",
                 gui.proc, gui.log)
        gui.xdotool("windowfocus", "--sync", window)
        gui.xdotool("keydown", "Up")
        try:
            _phase(gui, lambda: held_steps().size, "a step with Up seen down")
            i0 = int(held_steps()[0])
            _phase(gui, lambda: seen() > i0 + HELD, f"{HELD} steps more with Up down")
        finally:
            gui.xdotool("keyup", "Up")
        n_up = seen()
        _phase(gui, lambda: seen() > n_up and np.flatnonzero(
            ~np.any(gui.actions()[n_up:] != 0, axis=1)).size, "a step with Up seen up")
        released = n_up + int(np.flatnonzero(~np.any(gui.actions()[n_up:] != 0, axis=1))[0])
        _phase(gui, lambda: seen() >= released + RELEASED, f"{RELEASED} policy steps more")
        gui.xdotool("keydown", "Return")  # held until the recorder ends
        try:
            rc = gui.wait(timeout=KEY_TIMEOUT)
        finally:
            gui.xdotool("keyup", "Return")
        assert rc == 0, gui.log()
    finally:
        gui.kill()
    assert "the operator took over 1 time(s)" in gui.stdout, gui.log()

    ep = next(load_dataset(ds_id, data_path=tmp_path).iterate_episodes())
    keys = gui.actions()  # the keyboard's action at every step
    n = len(ep.actions)
    assert keys.shape == (n, 2)
    down = np.any(keys != 0, axis=1)
    i0, i1 = int(np.flatnonzero(down)[0]), int(np.flatnonzero(down)[-1]) + 1
    assert i0 >= PRE and i1 - i0 > HELD and n - i1 >= RELEASED and down[i0:i1].all()
    np.testing.assert_array_equal(keys[down], np.broadcast_to(np.float32(UP), (i1 - i0, 2)))
    # who acted: the operator exactly while the key was down, the policy before and after
    actor = np.array([v.decode() if isinstance(v, bytes) else str(v)
                      for v in ep.infos["actor"]])
    assert actor[0] == ""
    np.testing.assert_array_equal(actor[1:], np.where(down, "operator", "policy"))
    proposed = np.asarray(ep.infos["policy_action"])[1:]
    np.testing.assert_array_equal(ep.actions[down], keys[down])
    np.testing.assert_array_equal(ep.actions[~down], proposed[~down])
    # the proposals are the library's: a fresh gate policy on the recorded observations
    env = gym.make(WANDER)
    policy = PrimitiveLibrary.load(skills).policy(env)
    for t in range(n):
        obs = {k: np.asarray(v[t]) for k, v in ep.observations.items()}
        a, _ = policy.predict(obs, episode_start=np.array([t == 0]), deterministic=True)
        np.testing.assert_allclose(proposed[t], np.asarray(a).reshape(-1), rtol=0, atol=1e-6)
    env.close()
    assert np.any(np.abs(proposed[~down]) > 0.05)  # the policy drove (it did not stand still)
    assert ep.truncations[-1] and not ep.terminations[-1]  # ended by Enter
    out = subprocess.run([str(BIN / "sfm-replay"), ds_id, "--data-path", str(tmp_path),
                          "--no-progress"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "EXACT" in out.stdout, out.stdout + out.stderr
