"""Demonstrations as Minari datasets: record, replay exactly, and load for the toolkit.

One module per job:

:mod:`.state`
    The simulator state stored per step (``world_state`` / ``set_world_state``).
:mod:`.envs`, :mod:`.infos`
    The environment to record (``make_env``, a headless spec) and infos with a fixed structure
    (the env's keys plus ``label`` and ``sim_state``).
:mod:`.record`, :mod:`.journal`, :mod:`.recover`
    ``record`` (``sfm-record``); every completed episode staged durably at once; staged
    episodes into a dataset at the end of a run or, with ``recover``
    (``sfm-record --recover``), after the run was killed.
:mod:`.replay`, :mod:`.video`
    ``replay`` (``sfm-replay``): action and state-restore replay, frames to GIF/PNG/MP4.
:mod:`.loaders`
    ``load_dataset``, ``calibration_trials``, ``skill_sequences`` (no PyBullet).
:mod:`.cli`, :mod:`.progress`
    The two command lines; a progress bar on a terminal, one line per episode in a log.

Everything public is importable from ``sfm_envs.recording`` as before the split.
"""

from sfm_envs.recording.cli import record_main, replay_main
from sfm_envs.recording.common import (
    LABEL_KEY,
    METADATA_KEY,
    STATE_KEY,
    DatasetError,
    DatasetExistsError,
    dataset_location,
)
from sfm_envs.recording.common import check_id as _check_id
from sfm_envs.recording.common import minari_path as _minari_path
from sfm_envs.recording.envs import SpecOverride as _SpecOverride
from sfm_envs.recording.envs import clean_spec as _clean_spec
from sfm_envs.recording.envs import env_attrs as _env_attrs
from sfm_envs.recording.envs import make_env
from sfm_envs.recording.infos import RecordingContext as _RecordingContext
from sfm_envs.recording.infos import make_step_callback as _make_step_callback
from sfm_envs.recording.infos import normalise as _normalise
from sfm_envs.recording.loaders import (
    CalibrationTrial,
    SkillSequence,
    _decode_labels,
    _recording_meta,
    calibration_trials,
    load_dataset,
    skill_sequences,
)
from sfm_envs.recording.loaders import episode_data as _episode
from sfm_envs.recording.loaders import main_file as _main_file
from sfm_envs.recording.loaders import py_value as _py
from sfm_envs.recording.record import RecordingInterrupted, RecordSummary, record
from sfm_envs.recording.recover import RecoveredRun, recover
from sfm_envs.recording.replay import EpisodeReplay, ReplayReport, replay
from sfm_envs.recording.state import BodyLayout, set_world_state, world_layout, world_state
from sfm_envs.recording.state import env_client as _client
from sfm_envs.recording.video import VideoWriter as _VideoWriter

__all__ = [
    "record", "replay", "recover", "load_dataset", "calibration_trials", "skill_sequences",
    "world_state", "set_world_state", "world_layout", "dataset_location", "make_env",
    "BodyLayout", "RecordSummary", "ReplayReport", "EpisodeReplay", "CalibrationTrial",
    "SkillSequence", "RecoveredRun", "RecordingInterrupted", "DatasetError",
    "DatasetExistsError", "record_main", "replay_main", "LABEL_KEY", "STATE_KEY",
    "METADATA_KEY",
]
# private names of the one-module recording.py that tests and helpers reached for
_COMPAT = (_check_id, _minari_path, _SpecOverride, _clean_spec, _env_attrs, _RecordingContext,
           _make_step_callback, _normalise, _decode_labels, _recording_meta, _episode,
           _main_file, _py, _client, _VideoWriter)
