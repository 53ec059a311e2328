"""Command-line tools that join the environments' recordings (``sfm_envs``) and the algorithms
(``calibration``): ``sfm-calibrate`` (:mod:`sfm_cli.calibrate`).

``calibration`` stays free of PyBullet and Minari, and ``sfm_envs`` never imports
``calibration``; this package is where the two meet.
"""

__all__: list[str] = []
