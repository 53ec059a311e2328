"""Teleoperation devices: key mapping with injected key events, gamepad mapping, pacing."""

from __future__ import annotations

import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
from minari import MinariDataset

import sfm_envs  # noqa: F401 - registers the environments
from sfm_envs import ENV_IDS
from sfm_envs.recording import record, replay
from sfm_envs.teleop import Device, KeyboardDevice, RealtimePacer, ScriptedDevice, make_device
from sfm_envs.teleop.gamepad import GamepadLayout, GamepadMapper, layout_for
from sfm_envs.teleop.keyboard import (
    B3G_LEFT_ARROW,
    B3G_RETURN,
    B3G_UP_ARROW,
    KEY_IS_DOWN,
    KEY_WAS_RELEASED,
    KEY_WAS_TRIGGERED,
    SPACE,
    TARGET_RATE,
    KeyMapper,
    keymap_for,
)

PUMA = "sfm_envs/PumaWrist-v0"
WANDER = "sfm_envs/Wander-v0"
FINGER = "sfm_envs/FingerPress-v0"
HELD = KEY_IS_DOWN
PRESSED = KEY_IS_DOWN | KEY_WAS_TRIGGERED


def held(*keys: str | int) -> dict[int, int]:
    return {ord(k) if isinstance(k, str) else k: HELD for k in keys}


@pytest.fixture(scope="module")
def envs():
    made = {env_id: gym.make(env_id) for env_id in ENV_IDS}
    made["joint"] = gym.make(PUMA, control="joint_velocity")
    yield made
    for env in made.values():
        env.close()


def test_puma_twist_keys(envs):
    m = KeyMapper(keymap_for(envs[PUMA]))
    np.testing.assert_array_equal(m.update({}), np.zeros(6))
    np.testing.assert_allclose(m.update(held("w")), [0.5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(m.update(held("d", "f")), [0, -0.5, -0.5, 0, 0, 0])
    np.testing.assert_allclose(m.update(held("i", "l", "u")), [0, 0, 0, 0.5, -0.5, 0.5])
    np.testing.assert_array_equal(m.update(held("w", "s")), np.zeros(6))  # opposite keys cancel
    # a key just released is no longer down
    np.testing.assert_array_equal(m.update({ord("w"): KEY_WAS_RELEASED}), np.zeros(6))
    # '+' once: gain x1.25; held (not re-triggered) it does not keep growing
    out = m.update({ord("+"): PRESSED, ord("w"): HELD})
    np.testing.assert_allclose(out, [0.625, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(m.update({ord("+"): HELD, ord("w"): HELD})[0], 0.625)
    for _ in range(20):
        m.update({ord("+"): PRESSED})
    assert m.gain == 1.0
    np.testing.assert_allclose(m.update(held("r"))[2], 1.0)  # full scale, never beyond
    for _ in range(40):
        m.update({ord("-"): PRESSED})
    assert m.gain == pytest.approx(0.05)
    assert m.update(held("w", SPACE))[0] == 0.0  # space: stop
    assert not m.end_episode
    m.update({B3G_RETURN: PRESSED})
    assert m.end_episode
    m.reset()
    assert not m.end_episode and m.gain == pytest.approx(0.05)  # the gain survives a reset
    text = keymap_for(envs[PUMA]).describe()
    assert "TCP twist" in text and "w/s" not in text and "w " in text and "Enter" in text


def test_wander_drive_keys(envs):
    m = KeyMapper(keymap_for(envs[WANDER]))
    np.testing.assert_allclose(m.update(held(B3G_UP_ARROW)), [0.6, 0.6])
    np.testing.assert_allclose(m.update(held("w")), [0.6, 0.6])  # w is forward too
    np.testing.assert_allclose(m.update(held(B3G_LEFT_ARROW)), [-0.6, 0.6])  # turn left
    np.testing.assert_allclose(m.update(held(B3G_UP_ARROW, "d")), [1.0, 0.0])  # 1.2 clipped
    np.testing.assert_allclose(m.update(held("s")), [-0.6, -0.6])
    # both forward keys held still mean one unit
    np.testing.assert_allclose(m.update(held(B3G_UP_ARROW, "w")), [0.6, 0.6])
    assert "Up/w" in keymap_for(envs[WANDER]).describe()


def test_presses_whose_trigger_flag_pybullet_lost_still_count(envs):
    # PyBullet's GUI keeps only the newest state of a key per rendered frame: under Xvfb an
    # Enter tap reached a 20 Hz poll as KEY_WAS_RELEASED alone (tests/gui shows it for real)
    m = KeyMapper(keymap_for(envs[WANDER]))
    m.update({B3G_RETURN: KEY_WAS_RELEASED})
    assert m.end_episode  # a release of a key not seen down is a whole tap
    m.reset()
    m.update({})
    m.update({B3G_RETURN: HELD})  # a press seen only as "down" (trigger overwritten)
    assert m.end_episode
    m.reset()
    m.update({B3G_RETURN: HELD})  # still the same press, held across the reset
    m.update({B3G_RETURN: KEY_WAS_RELEASED})  # and its release: the new episode goes on
    assert not m.end_episode
    m.update({B3G_RETURN: PRESSED})
    m.reset()
    m.update({B3G_RETURN: KEY_WAS_RELEASED})  # release of the press that ended the last one
    assert not m.end_episode
    m.update({B3G_RETURN: KEY_WAS_TRIGGERED | KEY_WAS_RELEASED})  # a tap within one frame
    assert m.end_episode
    # gain keys: one press, however its flags arrive, is one step of x1.25
    m = KeyMapper(keymap_for(envs[WANDER]))
    for states in ([PRESSED, HELD, HELD, KEY_WAS_RELEASED], [HELD, HELD, KEY_WAS_RELEASED],
                   [KEY_WAS_RELEASED], [KEY_WAS_TRIGGERED | KEY_WAS_RELEASED]):
        g = m.gain
        for st in states:
            m.update({ord("+"): st})
        assert m.gain == pytest.approx(min(1.0, g * 1.25))
        m.update({})


def test_finger_keys_rate_force_and_target_angles(envs):
    m = KeyMapper(keymap_for(envs[FINGER]))
    out = m.update(held("w", "a"))
    np.testing.assert_allclose(out, [0.5, TARGET_RATE * 0.5, 0, 0, 0, 0, 0], rtol=1e-6)
    for _ in range(9):
        out = m.update(held("a"))
    # the force is a rate (0 once released); the azimuth target stays where it was moved
    np.testing.assert_allclose(out[:2], [0.0, 10 * TARGET_RATE * 0.5], rtol=1e-6)
    np.testing.assert_allclose(m.update({})[1], 10 * TARGET_RATE * 0.5, rtol=1e-6)
    for _ in range(200):
        out = m.update(held("d"))
    assert out[1] == -1.0  # set-points stay within full scale
    m.reset()
    np.testing.assert_array_equal(m.update({}), np.zeros(7))


def test_generic_keys_for_joint_velocity_control(envs):
    km = keymap_for(envs["joint"])
    assert "action entries" in km.name
    m = KeyMapper(km)
    np.testing.assert_allclose(m.update(held("1")), [0.5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(m.update(held("q", "6")), [-0.5, 0, 0, 0, 0, 0.5])


def test_keyboard_device_records_a_dataset_from_injected_key_events(tmp_path, capsys):
    script = [held("w")] * 10 + [held("a", "r")] * 10 + [{}] * 5 + [{B3G_RETURN: PRESSED}]
    events = iter(script)
    ds_id = "test/puma/keyboard-v0"
    record(PUMA, ds_id, device=lambda env: KeyboardDevice(env, events=lambda: next(events)),
           episodes=1, data_path=tmp_path, progress=False)
    assert "Keyboard key map: PumaWrist-v0" in capsys.readouterr().out  # printed on start
    ds = MinariDataset(str(tmp_path / ds_id / "data"))  # plain Minari, by path
    ep = ds[0]
    assert len(ep.actions) == len(script)  # Enter ended the episode at that step...
    assert ep.truncations[-1] and not ep.terminations[-1]  # ...kept, marked truncated
    np.testing.assert_allclose(ep.actions[0], [0.5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(ep.actions[15], [0, 0.5, 0.5, 0, 0, 0])
    assert set(ep.infos["label"][1:]) == {b"keyboard"}
    # the commanded +x tool motion really moved the tool
    pose = ep.observations["tool_pose"]
    assert np.linalg.norm(pose[10, :3] - pose[0, :3]) > 0.01
    assert replay(ds_id, data_path=tmp_path).exact


def test_keyboard_device_needs_the_gui(envs):
    with pytest.raises(ValueError, match="render_mode='human'"):
        KeyboardDevice(envs[PUMA], print_keymap=False)


def test_gamepad_mapping_without_a_gamepad(envs):
    lay = GamepadLayout("t", ((0, 1.0), (1, -0.5)), np.eye(2), deadzone=0.2)
    m = GamepadMapper(lay)
    np.testing.assert_array_equal(m.update([0.1, -0.15]), [0.0, 0.0])  # inside the dead zone
    np.testing.assert_allclose(m.update([0.6, -1.0]), [0.5, 0.5])  # rescaled past the edge
    np.testing.assert_allclose(m.update([1.0, 1.0]), [1.0, -0.5])
    assert not m.end_episode
    m.update([0, 0], buttons=[1])
    assert m.end_episode
    wander = GamepadMapper(layout_for(envs[WANDER]))
    np.testing.assert_allclose(wander.update([0.0, -1.0]), [0.6, 0.6])  # stick up: forward
    np.testing.assert_allclose(wander.update([-1.0, 0.0]), [-0.6, 0.6])  # stick left: turn left
    puma = GamepadMapper(layout_for(envs[PUMA]))
    np.testing.assert_allclose(puma.update([0, -1.0, 0, 0, 0]), [0.5, 0, 0, 0, 0, 0])


def test_pygame_is_imported_only_by_the_gamepad_device():
    code = ("import sys, sfm_envs.teleop, sfm_envs.teleop.gamepad, sfm_envs.recording; "
            "print('pygame' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_scripted_device_is_a_device_and_follows_the_operator(envs):
    env = envs[WANDER]
    dev = make_device("scripted", env, seed=4)
    assert isinstance(dev, Device) and isinstance(dev, ScriptedDevice)
    from sfm_envs.operators import make_operator

    op = make_operator(env, "wander", seed=4)
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        a = dev.action(obs)
        np.testing.assert_array_equal(a, op.predict(obs)[0])
        assert dev.label == op.mode
        obs, *_ = env.step(a)
    with pytest.raises(ValueError, match="device"):
        make_device("joystick", env)


def test_realtime_pacer_and_realtime_recording(tmp_path):
    pacer = RealtimePacer(0.02)
    t0 = time.perf_counter()
    for _ in range(11):  # the first call only starts the clock
        pacer.wait()
    assert time.perf_counter() - t0 >= 10 * 0.02 - 1e-3
    with pytest.raises(ValueError):
        RealtimePacer(0.0)
    # PumaWrist runs at 50 Hz: 25 paced steps take at least 0.48 s of wall time
    t0 = time.perf_counter()
    record(PUMA, "test/puma/paced-v0", episodes=1, max_episode_steps=25, realtime=True,
           data_path=tmp_path, progress=False)
    paced = time.perf_counter() - t0
    assert paced >= 24 * 0.02
