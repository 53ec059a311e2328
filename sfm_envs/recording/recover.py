"""Staged episodes into a Minari dataset: at the end of a run, or after it was killed.

:func:`build_dataset` is the one way a recording becomes a dataset (the normal end of
``record`` uses it too): it reads the run's staged episodes back, writes the dataset with
Minari's public ``create_dataset_from_buffers`` into the run's own directory, then moves it
into place with one rename, so a dataset directory is never half written.
:func:`recover` does this for every run whose process ended without doing it.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym

from sfm_envs.recording.common import (
    METADATA_KEY,
    DatasetExistsError,
    check_id,
    datasets_root,
    minari_path,
)
from sfm_envs.recording.journal import Journal, interrupted_runs, load_episode, staged_steps


def description(meta: dict[str, Any], seeds: list[Any]) -> str:
    """The default dataset description."""
    span = f"{seeds[0]}..{seeds[-1]}" if seeds else "none"
    return (f"{len(seeds)} {meta.get('device')} demonstration(s) of {meta.get('env_id')} "
            f"task {meta.get('task')!r}, seeds {span}")


def _dataset_run(target: Path) -> str | None:
    """The run id stored in a dataset's ``sfm_recording`` metadata (``None`` if none)."""
    try:
        meta = json.loads((target / "data" / "metadata.json").read_text())
        return json.loads(meta.get(METADATA_KEY, "{}")).get("run_id")
    except (OSError, ValueError, AttributeError):
        return None


def build_dataset(journal: Journal, dataset_id: str, env: gym.Env, root: Path,
                  overwrite: bool = False) -> tuple[Path, list[int]]:
    """Write ``journal``'s staged episodes as dataset ``dataset_id`` under ``root``.

    ``env`` provides the spec and spaces (the recording env, or one rebuilt from the run's
    spec). Returns the dataset directory and the steps of each episode. An existing dataset is
    replaced only with ``overwrite`` (else :class:`DatasetExistsError`).
    """
    import minari
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import create_namespace, list_local_namespaces

    files = journal.episode_files()
    if not files:
        raise ValueError(f"run {journal.run_id} has no completed episode to save.")
    target = root / dataset_id
    if target.exists() and not overwrite:
        raise DatasetExistsError(f"dataset {dataset_id!r} already exists at {target}.")
    meta = dict(journal.info.get("meta", {}))
    build = journal.path / "build"
    shutil.rmtree(build, ignore_errors=True)
    steps: list[int] = []
    seeds: list[Any] = []
    with minari_path(build):
        ds = None
        for i, path in enumerate(files):
            buf, _ = load_episode(path, i)
            steps.append(len(buf.rewards))
            seeds.append(buf.seed)
            if ds is None:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)  # eval_env is the recording env
                    ds = minari.create_dataset_from_buffers(
                        dataset_id, [buf], env=env,
                        algorithm_name=journal.info.get("algorithm_name"),
                        author=journal.info.get("author"), author_email="n/a",
                        code_permalink="sfm_envs/recording",
                        description=journal.info.get("description") or "")
            else:
                ds.storage.update_episodes([buf])
        assert ds is not None
        ds.storage.update_episode_metadata(ds.storage.apply(minari.EpisodeMetadataCallback()))
        ds.storage.update_metadata({
            METADATA_KEY: json.dumps(meta),
            **({} if journal.info.get("description") else
               {"description": description(meta, seeds)}),
        })
    with minari_path(root):  # Minari's namespace record, as its own collector writes it
        namespace = parse_dataset_id(dataset_id)[0]
        if namespace is not None and namespace not in list_local_namespaces():
            create_namespace(namespace)
    target.parent.mkdir(parents=True, exist_ok=True)
    old = journal.path / "replaced"
    if target.exists():  # overwrite: the old dataset leaves only once the new one is whole
        os.replace(target, old)
    os.replace(build / dataset_id, target)
    shutil.rmtree(old, ignore_errors=True)
    shutil.rmtree(build, ignore_errors=True)
    return target, steps


@dataclass
class RecoveredRun:
    """What :func:`recover` found in one interrupted run and what it made of it."""

    run_id: str
    dataset_id: str | None
    recovered_id: str | None
    path: Path | None
    episode_steps: list[int] = field(default_factory=list)
    requested: int | None = None
    in_progress: dict[str, int] | None = None
    already_saved: bool = False

    @property
    def episodes(self) -> int:
        """Episodes recovered."""
        return len(self.episode_steps)

    @property
    def steps(self) -> int:
        """Steps recovered."""
        return sum(self.episode_steps)

    def lost(self) -> str:
        """What the run did not complete: the episode in progress and the ones not started."""
        k = self.episodes
        beat = self.in_progress or {}
        if int(beat.get("episode", -1)) == k:
            text = (f"episode {k} was in progress (at least {beat.get('steps', 0)} steps, "
                    "not saved)")
            if self.requested is not None and self.requested > k + 1:
                text += f"; episode(s) {k + 1}..{self.requested - 1} were not started"
            return text
        if self.requested is not None and self.requested > k:
            return f"episode(s) {k}..{self.requested - 1} were not completed"
        return "nothing"

    def describe(self) -> str:
        """One paragraph for the user."""
        head = f"run {self.run_id} (dataset {self.dataset_id}):"
        if self.already_saved:
            return f"{head} already saved as {self.recovered_id} at {self.path}; staging removed."
        if self.recovered_id is None:
            return f"{head} no episode was complete, nothing to recover; lost: {self.lost()}."
        rename = ("" if self.recovered_id == self.dataset_id else
                  f" ({self.dataset_id} is taken by another dataset)")
        return (f"{head} recovered {self.episodes} episode(s), {self.steps} steps "
                f"({self.episode_steps}) as dataset {self.recovered_id}{rename} at {self.path}; "
                f"lost: {self.lost()}.")


def _free_id(root: Path, dataset_id: str, run_id: str) -> tuple[str, bool]:
    """``dataset_id`` or the next free version of it; ``True`` if this run already saved it."""
    candidate = dataset_id
    prefix, _, version = dataset_id.rpartition("-v")
    v = int(version)
    while (root / candidate).exists():
        if _dataset_run(root / candidate) == run_id:
            return candidate, True
        v += 1
        candidate = f"{prefix}-v{v}"
    return candidate, False


def _recovery_env(info: dict[str, Any]) -> gym.Env:
    from gymnasium.envs.registration import EnvSpec

    import sfm_envs  # noqa: F401 - registers the ids the spec names
    from sfm_envs.recording.envs import SpecOverride

    spec = EnvSpec.from_json(info["env_spec"])
    return SpecOverride(gym.make(spec), spec)


def pending(data_path: str | os.PathLike | None = None) -> list[tuple[Journal, int, int]]:
    """``(journal, completed episodes, their steps)`` of every interrupted run (lock released)."""
    out = []
    with minari_path(data_path):
        for j in interrupted_runs(datasets_root()):
            j.release()
            files = j.episode_files()
            out.append((j, len(files), sum(staged_steps(f) for f in files)))
    return out


def notice(data_path: str | os.PathLike | None = None) -> str | None:
    """A message naming the interrupted runs under the datasets root, or ``None``."""
    runs = pending(data_path)
    if not runs:
        return None
    with minari_path(data_path):
        root = datasets_root()
    lines = [f"sfm-record: {len(runs)} interrupted recording(s) left episodes in "
             f"{root / '.sfm-staging'}:"]
    for j, n, steps in runs:
        lines.append(f"  run {j.run_id}: dataset {j.info.get('dataset_id')}, {n} complete "
                     f"episode(s), {steps} steps, started {j.info.get('started')}")
    lines.append(f"  turn them into datasets with: sfm-record --recover --data-path {root}")
    return "\n".join(lines)


def _recover_run(j: Journal, root: Path) -> RecoveredRun:
    res = RecoveredRun(j.run_id, j.info.get("dataset_id"), None, None,
                       requested=j.info.get("episodes_requested"), in_progress=j.progress())
    if j.episode_files():
        if not j.info.get("env_spec") or not res.dataset_id:
            raise ValueError(f"run {j.run_id} at {j.path} has no readable run.json; its "
                             "episodes cannot be turned into a dataset.")
        new_id, done = _free_id(root, res.dataset_id, j.run_id)
        res.recovered_id, res.path = new_id, root / new_id
        if done:
            res.already_saved = True
        else:
            env = _recovery_env(j.info)
            try:
                _, res.episode_steps = build_dataset(j, new_id, env, root)
            finally:
                env.close()
    j.remove()
    return res


def recover(data_path: str | os.PathLike | None = None, dataset_id: str | None = None,
            run_id: str | None = None, stream: TextIO | None = None) -> list[RecoveredRun]:
    """Turn every interrupted run (or those of ``dataset_id`` / ``run_id``) into a dataset.

    Each run becomes its own dataset: the id it was recording, or, if that is taken by another
    dataset, the next free version (``-v1`` -> ``-v2``...); an existing dataset is never
    replaced. A run without a complete episode is reported (what was lost) and removed.
    """
    out = stream or sys.stdout
    if dataset_id is not None:
        check_id(dataset_id)
    results = []
    with minari_path(data_path):
        root = datasets_root()
        for j in interrupted_runs(root):
            if (dataset_id is not None and j.info.get("dataset_id") != dataset_id) or (
                    run_id is not None and j.run_id != run_id):
                j.release()
                continue
            try:
                res = _recover_run(j, root)
            finally:
                j.release()
            print(res.describe(), file=out, flush=True)
            results.append(res)
    if not results:
        print("sfm-record --recover: no interrupted recording found under "
              f"{root / '.sfm-staging'}" + (f" for {dataset_id}" if dataset_id else ""),
              file=out, flush=True)
    return results
