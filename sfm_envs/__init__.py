"""Gymnasium environments on PyBullet whose sensors emit raw readings.

``import sfm_envs`` registers every environment with Gymnasium; :data:`ENV_IDS` lists their ids.
This package never imports ``calibration`` or ``primordial``: demos and the CLI join them.
"""

from gymnasium.envs.registration import register, registry

import sfm_envs.sim  # noqa: F401 - imports pybullet first, without its build-time banner
from sfm_envs.sensors import StrainGaugeSensor

__all__ = ["StrainGaugeSensor", "ENV_IDS"]

# id -> (entry point, max_episode_steps, JSON-serialisable default kwargs)
_ENVS = {
    "sfm_envs/PumaWrist-v0": (
        "sfm_envs.envs.puma_wrist:PumaWristEnv",
        10000,  # 200 s at 50 Hz: one pole-to-pole sweep of the calibrate operator (180 s)
        {"task": "calibrate", "sensor_seed": 0, "control": "twist"},
    ),
    "sfm_envs/Wander-v0": (
        "sfm_envs.envs.wander.env:WanderEnv",
        6000,  # 5 simulated minutes at 20 Hz
        {"n_rays": 16, "arena_seed": None},
    ),
    "sfm_envs/FingerPress-v0": (
        "sfm_envs.envs.finger_press:FingerPressEnv",
        6000,  # 60 s at 100 Hz: 40 presses of the scripted operator
        {"coupling": "dome", "sensor_seeds": [1, 2], "friction": 0.5},
    ),
}

ENV_IDS: tuple[str, ...] = tuple(_ENVS)

for _id, (_entry, _steps, _kwargs) in _ENVS.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=_steps, kwargs=dict(_kwargs))
