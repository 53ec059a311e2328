"""The joining layer of sfm-toolkit: recorded datasets (``sfm_envs``) meet the algorithms.

``calibration`` and ``primordial`` are pure numpy/scipy and never read datasets; ``sfm_envs``
records and loads them and never imports the algorithms. The modules here join the two, one
call from recorded Minari datasets to a result, for Python users; ``sfm_cli`` parses command-line
arguments over them and formats their reports.

* :mod:`sfm_toolkit.calibrate`: wrist calibration from recorded datasets (``sfm-calibrate``);
* :mod:`sfm_toolkit.stream_calibration`: the same, streamed through ``partial_fit``
  (``sfm-calibrate --stream``);
* :mod:`sfm_toolkit.wrist_protocol`: the wrist calibration protocol (waves at several moment
  arms, static holds, the references a robot gives them) the demos record;
* :mod:`sfm_toolkit.skills`: primitives from recorded demonstrations of any environment, their
  recognition, replay and transformation (``sfm-skills``), with each environment's defaults;
* one module per environment's skills, found from the dataset's environment id
  (``sfm_toolkit/<name>_skills.py``: defaults, ground truth, scoring):
  :mod:`sfm_toolkit.puma_skills`, :mod:`sfm_toolkit.wander_skills` (scored in seeded arenas),
  :mod:`sfm_toolkit.finger_skills`;
* :mod:`sfm_toolkit.provenance`: what a saved result records of the code and machine that made it.

Only the calibration entry points are imported here; import the skills modules by name (they
load the environments).

::

    from sfm_toolkit import calibrate_datasets
    result = calibrate_datasets(["sfm/puma-calibrate/scripted-v0"], method="sfm",
                                known_loads="K.npz")
    result.calibration          # calibration.Calibration
    result.errors               # against the recorded true wrench (None without one)
    print(result.report())
"""

from importlib import import_module
from typing import Any

__all__ = ["CalibrationResult", "SensorInfo", "calibrate_datasets", "format_report",
           "load_groups"]

# Imported on first use (PEP 562), not with the package: ``calibration`` brings scipy.optimize,
# about 1.6 s of start-up that a process importing only a skills module (every worker of
# ``sfm_envs.parallel.run_tasks`` scoring a Wander skill) does not need.
_WHERE = {"CalibrationResult": "sfm_toolkit.calibrate", "SensorInfo": "sfm_toolkit.calibrate",
          "calibrate_datasets": "sfm_toolkit.calibrate", "load_groups": "sfm_toolkit.calibrate",
          "format_report": "sfm_toolkit.calibrate_report"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sfm_toolkit' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
