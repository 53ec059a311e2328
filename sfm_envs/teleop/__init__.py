"""Teleoperation devices: one small protocol, ``device.action(obs) -> action``.

``scripted``
    The environment's scripted operator (``sfm_envs.operators.make_operator``), for headless
    recording (:class:`ScriptedDevice`).
``keyboard``
    Keys in the PyBullet GUI, with a key map per environment printed on start
    (:class:`KeyboardDevice`).
``gamepad``
    A joystick through pygame, an optional extra imported only when used
    (:class:`~sfm_envs.teleop.gamepad.GamepadDevice`).

With a policy driving (``sfm-record --policy``), each device takes over to correct it
(:mod:`sfm_envs.teleop.takeover`: the scripted teacher by its rules, the keyboard while a drive
key is held, the gamepad while a button is held).

Human devices need real-time pacing (:class:`RealtimePacer`, ``sfm-record --realtime``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sfm_envs.teleop.base import Device, RealtimePacer, ScriptedDevice, control_period
from sfm_envs.teleop.keyboard import KeyboardDevice, KeyMap, KeyMapper, keymap_for
from sfm_envs.teleop.takeover import (
    KeyboardTakeover,
    ScriptedTakeover,
    Takeover,
    make_takeover,
)

__all__ = [
    "Device", "ScriptedDevice", "KeyboardDevice", "KeyMap", "KeyMapper", "keymap_for",
    "RealtimePacer", "control_period", "make_device", "DEVICES", "HUMAN_DEVICES",
    "Takeover", "ScriptedTakeover", "KeyboardTakeover", "make_takeover",
]

DEVICES = ("scripted", "keyboard", "gamepad")
#: devices driven by a person: they need the GUI and real-time pacing
HUMAN_DEVICES = ("keyboard", "gamepad")


def make_device(name: str, env: gym.Env, task: str | None = None, seed: int | None = 0,
                **kwargs: Any) -> Device:
    """The device called ``name`` (one of :data:`DEVICES`) for ``env``.

    ``task`` and ``seed`` go to the scripted operator; other ``kwargs`` to the device class.
    """
    if name == "scripted":
        return ScriptedDevice(env, task=task, seed=seed, **kwargs)
    if name == "keyboard":
        return KeyboardDevice(env, **kwargs)
    if name == "gamepad":
        from sfm_envs.teleop.gamepad import GamepadDevice

        return GamepadDevice(env, **kwargs)
    raise ValueError(f"device={name!r} is not one of {DEVICES}.")
