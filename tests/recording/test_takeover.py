"""Recording with a policy that an operator takes over (``sfm-record --policy``), for real.

Real PyBullet, real Minari datasets. The policy is the naive avoider (a real controller with
SB3's ``predict``; it never backs up, so it jams and the teacher must take over); the library
policy of ``sfm-skills extract`` is tested in ``tests/test_corrections.py``. What is checked:

* every step records ``actor`` and the policy's proposed action; the policy's steps carry
  exactly its proposal, the operator's steps exactly what a fresh teacher does on the
  recorded observations (so the teacher shadowed the whole episode);
* the actor flags follow the teacher's mode (the recorded label): every escape step is the
  operator's, a takeover starts only at an escape, a bump or an imminent collision, and a
  handback only after the teacher has been clear for ``clear_steps`` steps;
* ``sfm-replay`` reproduces the episodes exactly;
* the keyboard takes over exactly on the steps a drive key is held (events injected through
  the device's ``events`` hook, the PyBullet format), the policy drives the others; the
  gamepad likewise while its button is held (its pygame polling scripted: no joystick here);
* a SIGKILL mid-episode keeps the completed episodes (with their actor flags) recoverable.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from killed_recording import record_until_killed

from sfm_envs.operators import make_naive_controller, make_operator
from sfm_envs.recording import load_dataset, record, recover
from sfm_envs.recording.journal import staging_root
from sfm_envs.teleop import ScriptedDevice
from sfm_envs.teleop.gamepad import GamepadMapper, layout_for
from sfm_envs.teleop.keyboard import B3G_UP_ARROW, KEY_IS_DOWN, KEY_WAS_TRIGGERED
from sfm_envs.teleop.takeover import (
    ACTOR_KEY,
    OPERATOR,
    POLICY,
    POLICY_ACTION_KEY,
    GamepadTakeover,
    KeyboardTakeover,
    ScriptedTakeover,
)

WANDER = "sfm_envs/Wander-v0"
BIN = Path(sys.executable).parent
SEED = 3
STEPS = 1200


def _text(values) -> np.ndarray:
    return np.array([v.decode() if isinstance(v, bytes) else str(v) for v in values])


def _episode(root: Path, dataset_id: str, k: int = 0):
    ds = load_dataset(dataset_id, data_path=root)
    return ds, list(ds.iterate_episodes())[k]


def _obs(ep, t: int) -> dict[str, np.ndarray]:
    return {key: np.asarray(v[t]) for key, v in ep.observations.items()}


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    root = tmp_path_factory.mktemp("takeover")
    summary = record(WANDER, "test/wander/takeover-v0", device="scripted",
                     policy=make_naive_controller, seed=SEED, max_episode_steps=STEPS,
                     data_path=root, progress=False)
    ds, ep = _episode(root, "test/wander/takeover-v0")
    return root, summary, ds, ep


def test_every_step_records_the_actor_and_the_policys_proposal(scripted):
    root, summary, ds, ep = scripted
    actor = _text(ep.infos[ACTOR_KEY])
    proposed = np.asarray(ep.infos[POLICY_ACTION_KEY])
    n = len(ep.actions)
    assert n == STEPS and actor.shape == (n + 1,) and proposed.shape == (n + 1, 2)
    assert actor[0] == "" and np.all(proposed[0] == 0)  # the reset's info
    steps = actor[1:]
    assert set(steps) == {POLICY, OPERATOR}  # the naive avoider jams: the teacher took over
    starts = int(np.sum((steps[1:] == OPERATOR) & (steps[:-1] == POLICY))
                 + (steps[0] == OPERATOR))
    assert summary.takeovers == starts >= 1
    assert summary.operator_steps == int(np.sum(steps == OPERATOR))
    meta = json.loads((root / "test/wander/takeover-v0/data/metadata.json").read_text())
    assert json.loads(meta["sfm_recording"])["device"] == ScriptedTakeover.name
    # the policy's proposal is what a fresh naive avoider (stateless) says on each observation
    env = gym.make(WANDER)
    naive, teacher = make_naive_controller(env), make_operator(env, "wander", seed=SEED)
    labels = _text(ep.infos["label"])[1:]
    for t in range(n):
        obs = _obs(ep, t)
        np.testing.assert_array_equal(proposed[t + 1], naive.predict(obs)[0])
        by_teacher = teacher.predict(obs, deterministic=True)[0]
        assert labels[t] == teacher.mode  # the label is the teacher's mode on every step
        np.testing.assert_array_equal(ep.actions[t], by_teacher if steps[t] == OPERATOR
                                      else proposed[t + 1])
    env.close()


def test_actor_flags_follow_the_teachers_mode(scripted):
    _, _, _, ep = scripted
    env = gym.make(WANDER)
    rule = ScriptedTakeover(env, make_naive_controller(env), ScriptedDevice(env, "wander"))
    env.close()
    steps = _text(ep.infos[ACTOR_KEY])[1:]
    labels = _text(ep.infos["label"])[1:]
    n = len(steps)
    escape = np.isin(labels, ScriptedTakeover.ESCAPE_MODES)
    bump = np.asarray(ep.observations["bump"])[:n, 0] > 0.5
    front = np.array([rule.front_distance(_obs(ep, t)) for t in range(n)])
    assert escape.any() and np.all(steps[escape] == OPERATOR)
    assert {"back", "turn"} <= set(labels[steps == OPERATOR])
    clear = ~escape & ~bump & (front > rule.clear_distance)
    for t in range(n):
        before = steps[t - 1] if t else POLICY
        if steps[t] == OPERATOR and before == POLICY:  # a takeover: why
            assert escape[t] or bump[t] or front[t] < rule.take_distance, t
        if steps[t] == POLICY and before == OPERATOR:  # a handback: clear for long enough
            assert t >= rule.clear_steps and clear[t - rule.clear_steps + 1:t + 1].all(), t
        if steps[t] == OPERATOR and before == OPERATOR and t >= rule.clear_steps:
            assert not clear[t - rule.clear_steps + 1:t + 1].all(), t  # not handed back late


def test_sfm_replay_reproduces_a_takeover_recording_exactly(scripted):
    root, _, _, _ = scripted
    out = subprocess.run([str(BIN / "sfm-replay"), "test/wander/takeover-v0", "--data-path",
                          str(root), "--no-progress"], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr


def test_keyboard_takes_over_while_a_drive_key_is_held(tmp_path):
    held = range(30, 70)  # steps with the up arrow down
    polls: list[int] = []

    def events() -> dict[int, int]:
        t = len(polls)
        polls.append(t)
        if t in held:
            return {B3G_UP_ARROW: KEY_IS_DOWN | (KEY_WAS_TRIGGERED if t == held[0] else 0)}
        return {}

    devices: list[KeyboardTakeover] = []

    def make(env):
        devices.append(KeyboardTakeover(env, make_naive_controller(env), events=events,
                                        print_keymap=False))
        return devices[-1]

    record(WANDER, "test/wander/keys-v0", device=make, policy=make_naive_controller, seed=1,
           max_episode_steps=100, data_path=tmp_path, progress=False)
    _, ep = _episode(tmp_path, "test/wander/keys-v0")
    steps = _text(ep.infos[ACTOR_KEY])[1:]
    expected = np.where(np.isin(np.arange(100), list(held)), OPERATOR, POLICY)
    np.testing.assert_array_equal(steps, expected)
    assert devices[0].takeovers == 1 and devices[0].operator_steps == len(held)
    gain = devices[0].operator.keymap.gain  # forward: both wheels at the key map's gain
    np.testing.assert_allclose(ep.actions[steps == OPERATOR], gain, rtol=1e-6)
    proposed = np.asarray(ep.infos[POLICY_ACTION_KEY])[1:]
    np.testing.assert_array_equal(ep.actions[steps == POLICY], proposed[steps == POLICY])
    assert not np.allclose(proposed[steps == OPERATOR], gain)  # the policy proposed otherwise


LOADER = '''
from sfm_envs.operators import make_naive_controller


def load(path, env):
    assert open(path).read() == "naive"
    return make_naive_controller(env)
'''


def test_sigkill_mid_episode_keeps_completed_takeover_episodes(tmp_path):
    root = tmp_path / "datasets"
    (tmp_path / "naive_loader.py").write_text(LOADER)
    (tmp_path / "naive.policy").write_text("naive")
    ds_id = "test/wander/killed-takeover-v0"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), *sys.path]))
    record_until_killed(
        [str(BIN / "sfm-record"), WANDER, "--policy", str(tmp_path / "naive.policy"),
         "--policy-loader", "naive_loader:load", "--episodes", "50", "--seed", "3",
         "--max-episode-steps", "150", "--dataset-id", ds_id, "--data-path", str(root)],
        root, 2, tmp_path / "record.log", timeout=300, env=env)
    staged = len(list(staging_root(root).glob("*/episode_*.npz")))
    recover(data_path=root, dataset_id=ds_id)
    ds, _ = _episode(root, ds_id)
    assert len(ds) == staged >= 2
    for ep in ds.iterate_episodes():
        steps = _text(ep.infos[ACTOR_KEY])
        assert len(ep.actions) == 150 and steps[0] == "" and set(steps[1:]) <= {POLICY,
                                                                                 OPERATOR}
        on_policy = steps[1:] == POLICY
        np.testing.assert_array_equal(ep.actions[on_policy],
                                      np.asarray(ep.infos[POLICY_ACTION_KEY])[1:][on_policy])
    out = subprocess.run([str(BIN / "sfm-replay"), ds_id, "--data-path", str(root),
                          "--no-progress", "--no-state-restore"], capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr


class _PadScript:
    """The gamepad's pygame polling replaced by a script of stick and button states (no
    joystick here); the layout and the stick-to-action mapping are the real ones."""

    def __init__(self, env, script) -> None:
        self.layout = layout_for(env)
        self.mapper = GamepadMapper(self.layout, env.action_space.low, env.action_space.high)
        self.script, self.t = script, 0

    def action(self, obs):
        axes, buttons = self.script(self.t)
        self.t += 1
        return self.mapper.update(axes, buttons)


def test_gamepad_takes_over_while_its_button_is_held(tmp_path):
    held = range(20, 45)

    def script(t):  # left stick pushed up all along; button 1 held on the held steps
        return [0.0, -1.0, 0.0, 0.0], [0, int(t in held)]

    devices: list[GamepadTakeover] = []

    def make(env):
        devices.append(GamepadTakeover(env, make_naive_controller(env),
                                       device=_PadScript(env, script)))
        return devices[-1]

    record(WANDER, "test/wander/pad-v0", device=make, policy=make_naive_controller, seed=1,
           max_episode_steps=60, data_path=tmp_path, progress=False)
    _, ep = _episode(tmp_path, "test/wander/pad-v0")
    steps = _text(ep.infos[ACTOR_KEY])[1:]
    np.testing.assert_array_equal(steps, np.where(np.isin(np.arange(60), list(held)),
                                                  OPERATOR, POLICY))
    assert devices[0].takeovers == 1
    # the stick up: forward at 0.6 on both wheels (gain 0.6, full deflection past the dead zone)
    np.testing.assert_allclose(ep.actions[steps == OPERATOR], 0.6, rtol=1e-6)
    with pytest.raises(ValueError, match="ends the episode"):
        GamepadTakeover(gym.make(WANDER), make_naive_controller, device=_PadScript(
            gym.make(WANDER), script), button=0)
