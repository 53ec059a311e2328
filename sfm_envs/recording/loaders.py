"""Datasets recorded by ``sfm-record``, read for the toolkit (no PyBullet here).

:func:`load_dataset` (clear errors naming the missing or broken file),
:func:`calibration_trials` (raw gauge matrices ``Z`` per trial, with the true wrench and the
payload settings), :func:`skill_sequences` (``(sensors, actions, labels)`` per episode).
Location: Minari's own (``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``), or
``data_path``, which sets ``MINARI_DATASETS_PATH`` while the function runs.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.recording.common import (
    LABEL_KEY,
    METADATA_KEY,
    DatasetError,
    check_id,
    dataset_location,
    minari_path,
)


def load_dataset(dataset: str | Any, data_path: str | os.PathLike | None = None) -> Any:
    """Open a Minari dataset by id (or pass a ``MinariDataset`` through), with clear errors.

    Raises :class:`DatasetError` naming the directory or file that is missing or unreadable.
    """
    import minari

    if isinstance(dataset, minari.MinariDataset):
        return dataset
    check_id(dataset)
    import h5py

    with minari_path(data_path):
        root = dataset_location(dataset)
        data = root / "data"
        if not data.is_dir():
            from minari.storage.datasets_root_dir import get_dataset_path

            raise DatasetError(
                f"dataset {dataset!r} not found: no directory {data} (datasets root "
                f"{get_dataset_path()}; set MINARI_DATASETS_PATH or --data-path, or record it "
                "with sfm-record)."
            )
        meta = data / "metadata.json"
        if not meta.is_file():
            raise DatasetError(f"dataset {dataset!r} is malformed: {meta} is missing.")
        try:
            parsed = json.loads(meta.read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"dataset {dataset!r} is malformed: {meta} is not valid JSON "
                               f"({exc}).") from exc
        if parsed.get("data_format", "hdf5") == "hdf5":
            main = data / "main_data.hdf5"
            if not main.is_file():
                raise DatasetError(f"dataset {dataset!r} is malformed: {main} is missing.")
            try:
                with h5py.File(main, "r"):
                    pass
            except OSError as exc:
                raise DatasetError(f"dataset {dataset!r} is malformed: {main} is not a "
                                   f"readable HDF5 file ({exc}).") from exc
        try:
            return minari.MinariDataset(str(data))
        except Exception as exc:
            raise DatasetError(f"dataset {dataset!r} at {data} could not be opened: "
                               f"{type(exc).__name__}: {exc} (check {meta}).") from exc


def main_file(ds: Any) -> Path:
    return Path(ds.storage.data_path) / "main_data.hdf5"


def episode_data(ds: Any, k: int) -> tuple[Any, dict[str, Any]]:
    """Episode ``k`` (position in the dataset) and its metadata (seed, options)."""
    if not 0 <= k < len(ds):
        raise DatasetError(f"episode {k} is out of range: {ds.id} has {len(ds)} episode(s) "
                           f"({main_file(ds)}).")
    idx = int(ds.episode_indices[k])
    try:
        meta = next(iter(ds.storage.get_episode_metadata([idx])))
        ep = next(iter(ds.storage.get_episodes([idx])))
    except (KeyError, OSError, AssertionError, ValueError) as exc:
        raise DatasetError(f"episode {k} of {ds.id} is unreadable in {main_file(ds)}: "
                           f"{type(exc).__name__}: {exc}") from exc
    from minari.dataset.episode_data import EpisodeData

    return EpisodeData(**ep), meta


def py_value(v: Any) -> Any:
    """NumPy scalars/arrays (HDF5 attributes) back to Python values."""
    if isinstance(v, dict):
        return {k: py_value(w) for k, w in v.items()}
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode()
    return v


def _recording_meta(ds: Any) -> dict[str, Any]:
    raw = ds.storage.metadata.get(METADATA_KEY)
    if raw is None:
        return {}
    try:
        return json.loads(raw) if isinstance(raw, str) else dict(raw)
    except ValueError as exc:
        raise DatasetError(f"metadata key {METADATA_KEY!r} of {ds.id} is not JSON "
                           f"({Path(ds.storage.data_path) / 'metadata.json'}).") from exc


def _decode_labels(values: Any) -> np.ndarray:
    return np.array([v.decode() if isinstance(v, bytes) else str(v) for v in values],
                    dtype=object)


@dataclass
class CalibrationTrial:
    """One episode as a calibration trial.

    ``Z (n, p)`` raw gauge counts (float64) at every recorded step including the reset,
    ``wrench (n, 6)`` the true wrench (N, N·m, sensor frame) at the same steps, ``time (n,)`` s,
    and the payload settings (``payload_mass`` kg, ``payload_offset (3,)`` m in the sensor
    frame) plus ``sensor_seed`` and the env spec kwargs they were resolved from.
    """

    dataset_id: str
    episode: int
    seed: int | None
    Z: np.ndarray
    wrench: np.ndarray | None
    time: np.ndarray | None
    payload_mass: float | None
    payload_offset: np.ndarray | None
    sensor_seed: int | None
    env_kwargs: dict[str, Any]
    task: str | None


def calibration_trials(
    dataset: str | Any,
    data_path: str | os.PathLike | None = None,
    episodes: Sequence[int] | None = None,
    gauge_key: str = "gauges",
    wrench_key: str | None = None,
) -> list[CalibrationTrial]:
    """The raw gauge matrices ``Z`` per trial (episode) of a dataset with raw gauges.

    ``gauge_key`` names the observation (``"gauges"`` for PumaWrist-v0, ``"gauges_a"`` /
    ``"gauges_b"`` for FingerPress-v0) and ``wrench_key`` the true-wrench info (default: the
    same suffix, ``"wrench"``, ``"wrench_a"``...). Payload settings come from the env spec
    kwargs where given there, else from the resolved settings stored at recording
    (``sfm_recording.env_attrs``; e.g. the task's default payload); ``None`` where the
    environment has none.
    """
    if wrench_key is None:
        wrench_key = "wrench" + (gauge_key[len("gauges"):] if gauge_key.startswith("gauges")
                                 else "")
    with minari_path(data_path):
        ds = load_dataset(dataset)
        space = ds.observation_space
        if not isinstance(space, gym.spaces.Dict) or gauge_key not in space.spaces:
            raise DatasetError(
                f"{ds.id} has no {gauge_key!r} observations (observation space {space}); "
                f"calibration needs a sensor emitting raw gauges ({main_file(ds)})."
            )
        spec_kwargs = dict(ds.env_spec.kwargs) if ds.env_spec is not None else {}
        attrs = _recording_meta(ds).get("env_attrs", {})

        def setting(name: str) -> Any:
            return spec_kwargs[name] if spec_kwargs.get(name) is not None else attrs.get(name)

        mass, offset, sensor_seed = (setting("payload_mass"), setting("payload_offset"),
                                     setting("sensor_seed"))
        out = []
        for k in (range(len(ds)) if episodes is None else episodes):
            ep, meta = episode_data(ds, int(k))
            infos = ep.infos or {}
            wrench = infos.get(wrench_key)
            t = infos.get("time")
            out.append(CalibrationTrial(
                dataset_id=ds.id, episode=int(k), seed=py_value(meta.get("seed")),
                Z=np.asarray(ep.observations[gauge_key], dtype=np.float64),
                wrench=None if wrench is None else np.asarray(wrench, dtype=np.float64),
                time=None if t is None else np.asarray(t, dtype=np.float64),
                payload_mass=None if mass is None else float(mass),
                payload_offset=None if offset is None else np.asarray(offset, dtype=float),
                sensor_seed=None if sensor_seed is None else int(sensor_seed),
                env_kwargs=spec_kwargs, task=setting("task"),
            ))
        return out


@dataclass
class SkillSequence:
    """One episode for skill extraction, aligned per action.

    ``sensors (n, d)`` float64: the observation each action was chosen from (observation keys
    ``sensor_keys`` flattened and concatenated; ``sensor_slices[key]`` gives the columns),
    ``actions (n, m)`` float64, ``labels (n,)`` the operator's primitive label of each action.
    """

    dataset_id: str
    episode: int
    sensors: np.ndarray
    actions: np.ndarray
    labels: np.ndarray
    sensor_keys: tuple[str, ...]
    sensor_slices: dict[str, slice]


def skill_sequences(
    dataset: str | Any,
    sensor_keys: Sequence[str] | None = None,
    data_path: str | os.PathLike | None = None,
    episodes: Sequence[int] | None = None,
) -> list[SkillSequence]:
    """``(sensors, actions, labels)`` sequences per episode (default: every observation key in
    the space's order; e.g. ``("gauges",)`` for the PUMA's force primitives)."""
    with minari_path(data_path):
        ds = load_dataset(dataset)
        space = ds.observation_space
        keys: tuple[str, ...]
        if isinstance(space, gym.spaces.Dict):
            keys = tuple(space.spaces) if sensor_keys is None else tuple(sensor_keys)
            unknown = [k for k in keys if k not in space.spaces]
            if unknown:
                raise DatasetError(f"{ds.id} has no observation key(s) {unknown}; it has "
                                   f"{list(space.spaces)} ({main_file(ds)}).")
        else:
            if sensor_keys is not None:
                raise DatasetError(f"{ds.id} has a non-Dict observation space {space}; "
                                   "sensor_keys do not apply.")
            keys = ()
        out = []
        for k in (range(len(ds)) if episodes is None else episodes):
            ep, _ = episode_data(ds, int(k))
            infos = ep.infos or {}
            if LABEL_KEY not in infos:
                raise DatasetError(f"episode {k} of {ds.id} has no info[{LABEL_KEY!r}] "
                                   f"(not recorded by sfm-record?) in {main_file(ds)}.")
            n = len(ep.actions)
            if keys:
                cols = [np.asarray(ep.observations[key], dtype=np.float64)[:n].reshape(n, -1)
                        for key in keys]
            else:
                cols = [np.asarray(ep.observations, dtype=np.float64)[:n].reshape(n, -1)]
            slices, start = {}, 0
            for key, c in zip(keys, cols, strict=False):
                slices[key] = slice(start, start + c.shape[1])
                start += c.shape[1]
            out.append(SkillSequence(
                dataset_id=ds.id, episode=int(k), sensors=np.concatenate(cols, axis=1),
                actions=np.asarray(ep.actions, dtype=np.float64).reshape(n, -1),
                labels=_decode_labels(infos[LABEL_KEY])[1:], sensor_keys=keys,
                sensor_slices=slices,
            ))
        return out
