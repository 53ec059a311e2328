"""Recording demonstrations (:func:`record`, CLI ``sfm-record``).

A device (:mod:`sfm_envs.teleop`) drives the environment; every step goes through the
:mod:`~sfm_envs.recording.infos` callback into a Minari ``EpisodeBuffer``. Episode ``k`` is reset
with seed ``seed + k`` and the given options, both stored per episode. Each completed episode is
staged durably at once (:mod:`~sfm_envs.recording.journal`), so a crash loses at most the
episode in progress; at the end the staged episodes become the dataset
(:func:`~sfm_envs.recording.recover.build_dataset`) and the staging directory goes.

Ctrl-C (handled at a step boundary) or an exception in the middle of an episode drops that
partial episode (``keep_partial`` keeps it, truncated) and saves every completed one as a
valid dataset, then raises :class:`RecordingInterrupted` saying so. An existing dataset id is
never replaced unless ``overwrite=True``.
"""

from __future__ import annotations

import copy
import json
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym

from sfm_envs.recording.common import (
    LABEL_KEY,
    STATE_KEY,
    DatasetExistsError,
    check_id,
    datasets_root,
    minari_path,
)
from sfm_envs.recording.envs import SpecOverride, clean_spec, env_attrs, make_env
from sfm_envs.recording.infos import RecordingContext, make_step_callback
from sfm_envs.recording.journal import Journal
from sfm_envs.recording.progress import progress as make_progress
from sfm_envs.recording.recover import build_dataset, notice

STATE_LAYOUT = "per movable body: pos(3) quat(4) linvel(3) angvel(3) q(n) qd(n)"


@dataclass
class RecordSummary:
    """What a recording produced."""

    dataset_id: str
    path: Path | None
    episodes: int
    steps: int
    seconds: float
    simulated_seconds: float
    episode_steps: list[int] = field(default_factory=list)
    interrupted: str | None = None
    discarded_steps: int = 0
    kept_partial_steps: int = 0
    root: Path | None = None

    def describe(self) -> str:
        """The end-of-recording summary (several lines)."""
        lines = []
        if self.interrupted and self.kept_partial_steps:
            lines.append(f"INTERRUPTED ({self.interrupted}): every completed episode was kept, "
                         f"and the partial one ({self.kept_partial_steps} steps) too, marked "
                         "truncated.")
        elif self.interrupted:
            lines.append(f"INTERRUPTED ({self.interrupted}): the partial episode "
                         f"({self.discarded_steps} steps) was discarded; every completed "
                         "episode was kept.")
        lines.append(f"recorded {self.episodes} episode(s), {self.steps} steps "
                     f"({self.simulated_seconds:.1f} s simulated) in {self.seconds:.1f} s")
        if self.path is not None:
            lines.append(f"dataset {self.dataset_id} at {self.path}")
            lines.append(f"load it with minari.load_dataset({self.dataset_id!r}) "
                         f"with MINARI_DATASETS_PATH={self.root}")
        else:
            lines.append(f"no episode completed: dataset {self.dataset_id} was not written")
        return "\n".join(lines)


class RecordingInterrupted(RuntimeError):
    """Recording stopped by Ctrl-C or an exception; completed episodes were saved.

    ``summary`` describes what was kept; ``__cause__`` is the original exception.
    """

    def __init__(self, summary: RecordSummary) -> None:
        super().__init__(summary.describe())
        self.summary = summary


class SigintAtStepBoundary:
    """First Ctrl-C: raise ``KeyboardInterrupt`` at the next step boundary (never inside a
    file write); a second Ctrl-C interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._old: Any = None

    def __enter__(self) -> SigintAtStepBoundary:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if Ctrl-C was pressed since the last check."""
        if self.requested:
            raise KeyboardInterrupt

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


DeviceSpec = str | Callable[[gym.Env], Any]


def check_options(options: dict[str, Any]) -> None:
    """Reset options must be a dict without ``None`` values (Minari cannot store ``None``)."""
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict (a JSON object); got {options!r}.")

    def walk(v: Any, key: str) -> None:
        if v is None:
            raise ValueError(f"options[{key!r}] is None; Minari cannot store None (omit it).")
        if isinstance(v, dict):
            for k, w in v.items():
                walk(w, f"{key}.{k}" if key else str(k))

    walk(options, "")


def _call(obj: Any, name: str) -> None:
    fn = getattr(obj, name, None)
    if callable(fn):
        fn()


def _make_device(device: DeviceSpec, env: gym.Env, task: str | None, seed: int,
                 stochastic: bool) -> tuple[Any, str]:
    from sfm_envs.teleop import make_device

    env_task = getattr(env.unwrapped, "task", None) if task is None else task
    if isinstance(device, str):
        kw = {"deterministic": not stochastic} if device == "scripted" else {}
        dev: Any = make_device(device, env, task=env_task, seed=seed, **kw)
        name = device
    else:
        dev = device(env)
        name = getattr(dev, "name", type(dev).__name__)
    if not callable(getattr(dev, "action", None)):
        raise TypeError(f"device {dev!r} has no action(obs) method.")
    return dev, name


def _warn_outside(space: gym.Space, value: Any, what: str) -> None:
    if not space.contains(value):
        warnings.warn(f"{what} is not in its space.\n{what}: {value}\nSpace: {space}",
                      stacklevel=3)


def record(
    env_id: str,
    dataset_id: str,
    task: str | None = None,
    device: DeviceSpec = "scripted",
    episodes: int = 1,
    seed: int = 0,
    data_path: str | os.PathLike | None = None,
    overwrite: bool = False,
    realtime: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    max_episode_steps: int | None = None,
    options: dict[str, Any] | None = None,
    stochastic: bool = False,
    progress: bool = True,
    stream: TextIO | None = None,
    author: str = "sfm-toolkit",
    description: str | None = None,
    keep_partial: bool = False,
) -> RecordSummary:
    """Record ``episodes`` demonstrations of ``env_id`` into the Minari dataset ``dataset_id``.

    ``env_id`` is a registered id (``"sfm_envs/PumaWrist-v0"``), ``dataset_id`` a Minari id
    ``namespace/name-vN``. ``task`` is the env kwarg (where the env takes one) and the scripted
    operator's task (``None``: the env's default). ``device`` is ``"scripted"``,
    ``"keyboard"`` (opens the GUI), ``"gamepad"`` or a callable ``env -> device`` (anything
    with ``action(obs)``). Episode ``k`` is reset with seed ``seed + k`` and ``options``
    (stored per episode, no ``None`` values). ``data_path`` replaces ``MINARI_DATASETS_PATH``;
    ``overwrite`` replaces an existing dataset (else :class:`DatasetExistsError`, checked before
    anything runs); ``realtime`` paces steps at the control period (human operators);
    ``env_kwargs`` (JSON-serialisable, kept in the env spec) and ``max_episode_steps`` go to
    ``gym.make``; ``stochastic`` makes scripted operators act with their command noise;
    ``progress`` shows progress on stderr (a bar on a terminal, else one line per episode);
    messages go to ``stream`` (default stdout); ``keep_partial`` keeps an interrupted episode,
    marked truncated.

    Raises :class:`RecordingInterrupted` after Ctrl-C or an exception mid-episode, once the
    completed episodes are saved.
    """
    out = stream or sys.stdout
    check_id(dataset_id)
    if int(episodes) < 1:
        raise ValueError(f"episodes={episodes!r} must be >= 1.")
    if options is not None:
        check_options(options)
    try:
        json.dumps(env_kwargs or {})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"env_kwargs={env_kwargs!r} must be JSON-serialisable (they are kept in "
                         f"the dataset's env spec): {exc}") from exc
    from minari.data_collector import EpisodeBuffer

    from sfm_envs.teleop import HUMAN_DEVICES
    from sfm_envs.teleop.base import RealtimePacer, control_period

    with minari_path(data_path):
        root = datasets_root()
        target = root / dataset_id
        if target.exists() and not overwrite:
            raise DatasetExistsError(
                f"dataset {dataset_id!r} already exists at {target}; pass --overwrite "
                "(overwrite=True) to replace it, or choose another name or version."
            )
        left = notice()
        if left:
            print(left, file=out, flush=True)
        # a person needs to see the robot: human devices open the GUI (the dataset's env spec
        # is kept headless, see clean_spec)
        human = isinstance(device, str) and device in HUMAN_DEVICES
        raw_env = make_env(env_id, task, env_kwargs, max_episode_steps,
                           render_mode="human" if human else None)
        env = SpecOverride(raw_env, clean_spec(raw_env))
        ctx = RecordingContext()
        dt = control_period(raw_env)
        try:  # set-up errors (a device that cannot start) are raised as they are
            dev, device_name = _make_device(device, raw_env, task, seed, stochastic)
            callback = make_step_callback(ctx)()
        except BaseException:
            env.close()
            raise
        env_task = getattr(env.unwrapped, "task", task)
        meta = {
            "env_id": env_id, "task": env_task, "device": device_name, "seed": int(seed),
            "options": options, "stochastic": bool(stochastic), "env_attrs": env_attrs(env),
            "label_key": LABEL_KEY, "state_key": STATE_KEY, "state_layout": STATE_LAYOUT,
        }
        summary = RecordSummary(dataset_id, None, 0, 0, 0.0, 0.0, root=root)
        interrupted: BaseException | None = None
        journal: Journal | None = None
        pacer = RealtimePacer(dt) if realtime else None
        bar = make_progress(episodes, progress, f"{env_id} -> {dataset_id}")
        t0 = time.perf_counter()
        try:
            journal = Journal.create(root, {
                "dataset_id": dataset_id, "env_id": env_id, "episodes_requested": int(episodes),
                "env_spec": env.spec.to_json() if env.spec is not None else None,
                "algorithm_name": f"{device_name}:{env_task}", "author": author,
                "description": description, "meta": meta,
            })
            # a first Ctrl-C stops at the next step boundary, and is held off while saving
            with SigintAtStepBoundary() as sigint:
                buf = None
                try:
                    for ep in range(int(episodes)):
                        ep_seed = int(seed) + ep
                        ep_options = copy.deepcopy(options)
                        journal.heartbeat(ep, 0, force=True)
                        obs, info = env.reset(seed=ep_seed, options=ep_options)
                        data = callback(env=env, obs=obs, info=info)
                        _warn_outside(env.observation_space, data["observation"], "Observation")
                        buf = EpisodeBuffer(id=ep, seed=ep_seed, options=ep_options,
                                            observations=data["observation"], infos=data["info"])
                        _call(dev, "reset")
                        if pacer is not None:
                            pacer.reset()
                        n = 0
                        while True:
                            sigint.check()
                            action = dev.action(obs)
                            ctx.label = str(getattr(dev, "label", "") or "")
                            obs, rew, terminated, truncated, info = env.step(action)
                            data = callback(env=env, obs=obs, info=info, action=action, rew=rew,
                                            terminated=terminated, truncated=truncated)
                            _warn_outside(env.observation_space, data["observation"],
                                          "Observation")
                            _warn_outside(env.action_space, data["action"], "Action")
                            buf = buf.add_step_data(data)
                            n += 1
                            journal.heartbeat(ep, n)
                            if bar is not None and n % 50 == 0:
                                bar.set_postfix(steps=summary.steps + n, refresh=False)
                                bar.refresh()
                            if pacer is not None:
                                pacer.wait()
                            if terminated or truncated or bool(getattr(dev, "end_episode",
                                                                       False)):
                                break
                        if not buf.terminations[-1]:
                            buf.truncations[-1] = True  # ended by the operator or a time limit
                        journal.add_episode(buf)
                        buf = None
                        summary.episodes += 1
                        summary.steps += n
                        summary.episode_steps.append(n)
                        if bar is not None:
                            bar.set_postfix(steps=summary.steps, refresh=False)
                            bar.update(1)
                except (KeyboardInterrupt, Exception) as exc:
                    interrupted = exc
                    n_partial = len(buf) if buf is not None else 0
                    if keep_partial and n_partial > 0:
                        buf.truncations[-1] = not buf.terminations[-1]
                        journal.add_episode(buf, partial=True)
                        summary.kept_partial_steps = n_partial
                        summary.episodes += 1
                        summary.steps += n_partial
                        summary.episode_steps.append(n_partial)
                    else:
                        summary.discarded_steps = n_partial
                    summary.interrupted = ("Ctrl-C" if isinstance(exc, KeyboardInterrupt)
                                           else f"{type(exc).__name__}: {exc}")
                finally:
                    if bar is not None:
                        bar.close()
                summary.seconds = time.perf_counter() - t0
                summary.simulated_seconds = summary.steps * dt
                if summary.episodes > 0:
                    try:
                        summary.path, _ = build_dataset(journal, dataset_id, env, root,
                                                        overwrite=overwrite)
                    except Exception as exc:
                        raise RuntimeError(
                            f"saving dataset {dataset_id!r} failed ({type(exc).__name__}: "
                            f"{exc}); the {summary.episodes} completed episode(s) are kept in "
                            f"{journal.path}: run sfm-record --recover --data-path {root}"
                        ) from exc
                journal.remove()
        finally:
            if journal is not None:
                journal.release()  # kept on disk if saving failed: sfm-record --recover
            env.close()
            _call(dev, "close")
        print(summary.describe(), file=out, flush=True)
        if interrupted is not None:
            raise RecordingInterrupted(summary) from interrupted
        return summary
