"""Gymnasium environments on PyBullet whose sensors emit raw readings.

This package never imports ``calibration`` or ``primordial``: demos and the CLI join them.
"""

from sfm_envs.sensors import StrainGaugeSensor

__all__ = ["StrainGaugeSensor"]
