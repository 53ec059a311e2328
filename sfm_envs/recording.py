"""Demonstrations as Minari datasets: record, replay exactly, and load for the toolkit.

Recording (:func:`record`, CLI ``sfm-record``)
    A device (:mod:`sfm_envs.teleop`) drives an environment wrapped in Minari's
    ``DataCollector``. Episode ``k`` is reset with seed ``seed + k`` and the given options, both
    stored per episode, so ``dataset.recover_environment()`` plus ``reset(seed, options)``
    rebuilds it. Infos (``record_infos=True``) have a fixed structure: the environment's own keys
    (ground truth such as PumaWrist's true ``wrench``) plus

    ``label`` (``str``)
        The operator's current primitive for the action that led to this step (``""`` at reset):
        the device's ``label`` read right after it chose the action.
    ``sim_state`` (``float64 (d,)``)
        The simulator state after the step (:func:`world_state`): for every body that can move
        (base mass > 0, or a revolute/prismatic joint), in PyBullet body order, base position
        (3, m, world), base quaternion (4, x y z w), base linear (3, m/s) and angular (3, rad/s)
        velocity, then the positions (rad or m) and velocities of its movable joints. Static
        bodies (walls, the PUMA's table) are placed by ``reset(seed, options)`` and not stored.

    Every value is converted to a NumPy scalar or array and its key set, dtype and shape are
    checked against the episode's first info, so a dataset never holds ragged infos. Dataset
    metadata key ``sfm_recording`` (JSON) keeps the env id, task, device, base seed, options and
    the resolved environment settings (``env_attrs``: payload, sensor seed, ...).

    Ctrl-C (handled at a step boundary) or an exception in the middle of an episode drops that
    partial episode (``keep_partial`` keeps it, truncated) and saves every completed one as a
    valid dataset, then raises :class:`RecordingInterrupted` saying so. An existing dataset id
    is never replaced unless ``overwrite=True``.

Replay (:func:`replay`, CLI ``sfm-replay``)
    *Action replay*: recover the environment, reset it with the episode's seed and options,
    re-execute the recorded actions, and report the largest deviation from the recorded
    observations (and rewards, infos and simulator states). In DIRECT mode it is exactly 0.
    *State-restore replay*: reset the same way, then before every step put the simulator into
    the stored state (:func:`set_world_state`) and step the recorded action; it reports the
    read-back error of the restore and the one-step deviations from the recorded next step.
    Episodes before the first requested one are replayed first (unreported), so each episode
    meets the simulator history it was recorded with (Wander-v0 with a fixed arena depends on
    it: PyBullet's ``restoreState`` does not restore the boxes' sleeping state).

Loaders
    :func:`load_dataset` (clear errors naming the missing or broken file),
    :func:`calibration_trials` (raw gauge matrices ``Z`` per trial, with the true wrench and the
    payload settings), :func:`skill_sequences` (``(sensors, actions, labels)`` per episode).

Location: Minari's own (``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``), or
``data_path``, which sets ``MINARI_DATASETS_PATH`` while the function runs.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import inspect
import json
import os
import shutil
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym
import numpy as np
import pybullet

__all__ = [
    "record", "replay", "load_dataset", "calibration_trials", "skill_sequences",
    "world_state", "set_world_state", "world_layout", "dataset_location",
    "RecordSummary", "ReplayReport", "EpisodeReplay", "CalibrationTrial", "SkillSequence",
    "RecordingInterrupted", "DatasetError", "DatasetExistsError", "record_main", "replay_main",
    "LABEL_KEY", "STATE_KEY", "METADATA_KEY",
]

LABEL_KEY = "label"
STATE_KEY = "sim_state"
METADATA_KEY = "sfm_recording"
_MOVABLE_JOINTS = (pybullet.JOINT_REVOLUTE, pybullet.JOINT_PRISMATIC)
# env attributes worth keeping as ground truth when an environment has them
_ENV_ATTRS = ("task", "control", "sensor_seed", "payload_mass", "payload_offset", "n_rays",
              "max_range", "fixed_arena_seed")


class DatasetError(RuntimeError):
    """A dataset is missing, malformed, or lacks what a loader needs (the message names it)."""


class DatasetExistsError(DatasetError):
    """The dataset id is taken and ``overwrite`` was not given."""


# -- simulator state ---------------------------------------------------------------------------
@dataclass(frozen=True)
class BodyLayout:
    """One body in :func:`world_state`: its id and its movable joint indices."""

    body: int
    joints: tuple[int, ...]

    @property
    def size(self) -> int:
        """Entries of this body in the state vector: 13 + 2 per movable joint."""
        return 13 + 2 * len(self.joints)


def world_layout(client: Any) -> tuple[BodyLayout, ...]:
    """The bodies of a PyBullet world that can move (base mass > 0 or movable joints)."""
    out = []
    for i in range(client.getNumBodies()):
        body = client.getBodyUniqueId(i)
        joints = tuple(j for j in range(client.getNumJoints(body))
                       if client.getJointInfo(body, j)[2] in _MOVABLE_JOINTS)
        if joints or client.getDynamicsInfo(body, -1)[0] > 0:
            out.append(BodyLayout(int(body), joints))
    return tuple(out)


def world_state(client: Any, layout: Sequence[BodyLayout] | None = None) -> np.ndarray:
    """The state vector ``float64 (d,)`` of the movable bodies (module docstring for the order)."""
    layout = world_layout(client) if layout is None else layout
    parts: list[float] = []
    for b in layout:
        pos, quat = client.getBasePositionAndOrientation(b.body)
        lin, ang = client.getBaseVelocity(b.body)
        parts.extend(pos)
        parts.extend(quat)
        parts.extend(lin)
        parts.extend(ang)
        if b.joints:
            states = client.getJointStates(b.body, list(b.joints))
            parts.extend(s[0] for s in states)
            parts.extend(s[1] for s in states)
    return np.array(parts, dtype=np.float64)


def set_world_state(client: Any, state: np.ndarray,
                    layout: Sequence[BodyLayout] | None = None) -> None:
    """Put the movable bodies into ``state`` (from :func:`world_state` on the same world)."""
    layout = world_layout(client) if layout is None else layout
    state = np.asarray(state, dtype=np.float64)
    need = sum(b.size for b in layout)
    if state.shape != (need,):
        raise ValueError(
            f"simulator state has shape {state.shape}; this world's movable bodies need "
            f"({need},). Was the environment reset with the episode's seed and options?"
        )
    i = 0
    for b in layout:
        s = state[i:i + b.size].tolist()
        i += b.size
        client.resetBasePositionAndOrientation(b.body, s[0:3], s[3:7])
        client.resetBaseVelocity(b.body, s[7:10], s[10:13])
        n = len(b.joints)
        for k, j in enumerate(b.joints):
            client.resetJointState(b.body, j, s[13 + k], s[13 + n + k])


def _client(env: gym.Env) -> Any:
    sim = getattr(env.unwrapped, "sim", None)
    client = getattr(sim, "client", None)
    if client is None:
        raise ValueError(
            f"{env.unwrapped!r} has no connected sfm_envs Simulation (env.unwrapped.sim.client); "
            "recording needs it for the per-step simulator state."
        )
    return client


# -- infos with a fixed structure ----------------------------------------------------------------
def _normalise(value: Any, key: str) -> Any:
    """A NumPy scalar/array (or str, or dict of those) for an info value."""
    if isinstance(value, dict):
        return {str(k): _normalise(v, f"{key}.{k}") for k, v in value.items()}
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (int, np.integer)):
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    if isinstance(value, (np.ndarray, list, tuple)):
        arr = np.array(value)
        if arr.dtype == object:
            raise ValueError(f"info[{key!r}] = {value!r} is not a numeric array; cannot store it.")
        return arr
    raise ValueError(
        f"info[{key!r}] = {value!r} ({type(value).__name__}) cannot be stored in a Minari "
        "dataset; infos must hold numbers, bools, strings, arrays or dicts of those (no None)."
    )


def _signature(info: dict[str, Any], prefix: str = "") -> dict[str, tuple[str, tuple[int, ...]]]:
    out: dict[str, tuple[str, tuple[int, ...]]] = {}
    for k, v in info.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_signature(v, name + "."))
        elif isinstance(v, str):
            out[name] = ("str", ())
        else:
            out[name] = (str(np.asarray(v).dtype), tuple(np.shape(v)))
    return out


class _RecordingContext:
    """What the step callback needs from the recorder: the device's label, the state layout."""

    def __init__(self) -> None:
        self.label = ""
        self.layout: tuple[BodyLayout, ...] = ()
        self.dataset_signature: dict[str, tuple[str, tuple[int, ...]]] | None = None
        self.episode_signature: dict[str, tuple[str, tuple[int, ...]]] | None = None


def _make_step_callback(ctx: _RecordingContext) -> type:
    from minari import StepDataCallback

    class SfmStepDataCallback(StepDataCallback):
        """Adds ``label`` and ``sim_state`` and enforces a fixed info structure."""

        def __call__(self, env: gym.Env, obs: Any, info: dict[str, Any],
                     action: Any = None, rew: Any = None, terminated: Any = None,
                     truncated: Any = None) -> Any:
            data = super().__call__(env=env, obs=obs, info=info, action=action, rew=rew,
                                    terminated=terminated, truncated=truncated)
            client = _client(env)
            reset = action is None
            if reset:  # the world may have been rebuilt (a new arena)
                ctx.layout = world_layout(client)
            full = {k: _normalise(v, k) for k, v in info.items()}
            for key in (LABEL_KEY, STATE_KEY):
                if key in full:
                    raise ValueError(f"the environment's info already has a {key!r} key; the "
                                     "recorder reserves it.")
            full[LABEL_KEY] = "" if reset else str(ctx.label)
            full[STATE_KEY] = world_state(client, ctx.layout)
            sig = _signature(full)
            if reset:
                ctx.episode_signature = sig
            _check_signature(sig, ctx.episode_signature, "this episode's first info")
            shapeless = {k: (d, s) for k, (d, s) in sig.items() if k != STATE_KEY}
            if ctx.dataset_signature is None:
                ctx.dataset_signature = shapeless
            _check_signature(shapeless, ctx.dataset_signature, "the dataset's first info")
            data["info"] = full
            return data

    return SfmStepDataCallback


def _check_signature(sig: dict, ref: dict | None, what: str) -> None:
    if ref is None or sig == ref:
        return
    missing = sorted(set(ref) - set(sig))
    extra = sorted(set(sig) - set(ref))
    changed = sorted(k for k in set(sig) & set(ref) if sig[k] != ref[k])
    raise ValueError(
        f"info structure changed against {what}: missing {missing}, new {extra}, changed "
        f"{[(k, ref[k], sig[k]) for k in changed]} (dtype, shape). Minari needs infos with a "
        "fixed structure; make the environment return the same keys every step."
    )


class _SpecOverride(gym.Wrapper):
    """Reports a cleaned spec (no ``render_mode``) so the dataset recovers a headless env."""

    def __init__(self, env: gym.Env, spec: Any) -> None:
        super().__init__(env)
        self._clean_spec = spec

    @property
    def spec(self) -> Any:  # noqa: D102 - gym.Wrapper API
        return self._clean_spec


def _clean_spec(env: gym.Env) -> Any:
    spec = copy.deepcopy(env.spec)
    if spec is None:
        return None
    spec.kwargs = {k: v for k, v in spec.kwargs.items() if k != "render_mode"}
    return spec


# -- dataset location ----------------------------------------------------------------------------
@contextlib.contextmanager
def _minari_path(data_path: str | os.PathLike | None) -> Iterator[None]:
    """Set ``MINARI_DATASETS_PATH`` to ``data_path`` (if given) for the duration."""
    if data_path is None:
        yield
        return
    root = Path(data_path).expanduser().resolve()
    if root.exists() and not root.is_dir():
        raise ValueError(f"data path {root} is a file; it must be a directory (the datasets "
                         "root, created if missing).")
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _check_id(dataset_id: str) -> None:
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError) as exc:
        raise ValueError(
            f"dataset id {dataset_id!r} is malformed: Minari ids look like "
            "'namespace/name-v0' (e.g. 'sfm/puma-calibrate/scripted-v0'), the version is needed."
        ) from exc


def dataset_location(dataset_id: str, data_path: str | os.PathLike | None = None) -> Path:
    """The directory a dataset id lives in (``<MINARI_DATASETS_PATH or data_path>/<id>``)."""
    _check_id(dataset_id)
    from minari.storage.datasets_root_dir import get_dataset_path

    with _minari_path(data_path):
        return Path(get_dataset_path(dataset_id))


# -- environment construction ---------------------------------------------------------------------
def _accepts(env_id: str, name: str) -> bool:
    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(env_id)
    entry = spec.entry_point
    creator = load_env_creator(entry) if isinstance(entry, str) else entry
    try:
        return name in inspect.signature(creator).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins
        return False


def make_env(
    env_id: str,
    task: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    max_episode_steps: int | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """``gym.make`` with ``task`` passed as a kwarg when the environment takes one."""
    import sfm_envs  # noqa: F401 - registers the ids

    if env_id not in gym.registry:
        raise ValueError(f"environment {env_id!r} is not registered; sfm_envs has "
                         f"{list(sfm_envs.ENV_IDS)}.")
    kwargs = dict(env_kwargs or {})
    if task is not None and _accepts(env_id, "task"):
        if kwargs.get("task", task) != task:
            raise ValueError(f"task={task!r} contradicts env_kwargs['task']={kwargs['task']!r}.")
        kwargs["task"] = task
    if max_episode_steps is not None:
        if int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps={max_episode_steps!r} must be >= 1.")
        kwargs["max_episode_steps"] = int(max_episode_steps)
    env = gym.make(env_id, render_mode=render_mode, **kwargs)
    own_task = getattr(env.unwrapped, "task", None)
    if task is not None and own_task is not None and own_task != task:
        env.close()
        raise ValueError(f"{env_id} runs task {own_task!r}; --task {task!r} does not apply.")
    return env


def _env_attrs(env: gym.Env) -> dict[str, Any]:
    base = env.unwrapped
    out: dict[str, Any] = {}
    for name in _ENV_ATTRS:
        if hasattr(base, name):
            v = getattr(base, name)
            out[name] = np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
    return out


# -- recording -----------------------------------------------------------------------------------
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


class _SigintAtStepBoundary:
    """First Ctrl-C: raise ``KeyboardInterrupt`` at the next step boundary (never inside an
    HDF5 write); a second Ctrl-C interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._old: Any = None

    def __enter__(self) -> _SigintAtStepBoundary:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


DeviceSpec = str | Callable[[gym.Env], Any]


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

    Parameters
    ----------
    env_id:
        A registered id, e.g. ``"sfm_envs/PumaWrist-v0"``.
    dataset_id:
        Minari id ``namespace/name-vN``, e.g. ``"sfm/puma-calibrate/scripted-v0"``.
    task:
        The task (an env kwarg where the env takes one, e.g. PumaWrist's ``task``) and the
        scripted operator's task; ``None`` keeps the environment's default.
    device:
        ``"scripted"``, ``"keyboard"`` (opens the GUI), ``"gamepad"``, or a callable
        ``env -> device`` (anything with ``action(obs)``).
    episodes:
        Number of episodes (>= 1); episode ``k`` is reset with seed ``seed + k``.
    data_path:
        Datasets root instead of ``MINARI_DATASETS_PATH``.
    overwrite:
        Replace an existing dataset with this id (otherwise :class:`DatasetExistsError`).
    realtime:
        Pace steps at the environment's control period (wall clock), for human operators.
    env_kwargs, max_episode_steps:
        Extra ``gym.make`` kwargs (JSON-serialisable; kept in the dataset's env spec) and an
        episode length limit.
    options:
        ``reset`` options for every episode (stored per episode; no ``None`` values).
    stochastic:
        Scripted operators act with ``deterministic=False`` (their white command noise).
    progress, stream:
        Show a progress bar (stderr); print messages to ``stream`` (default stdout).
    keep_partial:
        On an interruption keep the partial episode too, marked truncated (a person's
        demonstration cut short); by default it is dropped.

    Returns
    -------
    RecordSummary

    Raises
    ------
    RecordingInterrupted
        After Ctrl-C or an exception mid-episode, once the completed episodes are saved.
    DatasetExistsError
        The id is taken and ``overwrite`` is false (checked before anything runs).
    """
    out = stream or sys.stdout
    _check_id(dataset_id)
    if int(episodes) < 1:
        raise ValueError(f"episodes={episodes!r} must be >= 1.")
    if options is not None:
        _check_options(options)
    try:
        json.dumps(env_kwargs or {})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"env_kwargs={env_kwargs!r} must be JSON-serialisable (they are kept in "
                         f"the dataset's env spec): {exc}") from exc
    import minari
    from minari.storage.datasets_root_dir import get_dataset_path

    from sfm_envs.teleop import HUMAN_DEVICES, make_device
    from sfm_envs.teleop.base import RealtimePacer, control_period

    with _minari_path(data_path):
        target = Path(get_dataset_path(dataset_id))
        if target.exists() and not overwrite:
            raise DatasetExistsError(
                f"dataset {dataset_id!r} already exists at {target}; pass --overwrite "
                "(overwrite=True) to replace it, or choose another name or version."
            )
        # a person needs to see the robot: human devices open the GUI (the dataset's env spec
        # is kept headless, see _clean_spec)
        human = isinstance(device, str) and device in HUMAN_DEVICES
        env = make_env(env_id, task, env_kwargs, max_episode_steps,
                       render_mode="human" if human else None)
        ctx = _RecordingContext()
        dt = control_period(env)
        # set-up errors (a device that cannot start) are raised as they are
        try:
            env_task = getattr(env.unwrapped, "task", None) if task is None else task
            if isinstance(device, str):
                kw = {"deterministic": not stochastic} if device == "scripted" else {}
                dev: Any = make_device(device, env, task=env_task, seed=seed, **kw)
                device_name = device
            else:
                dev = device(env)
                device_name = getattr(dev, "name", type(dev).__name__)
            if not callable(getattr(dev, "action", None)):
                raise TypeError(f"device {dev!r} has no action(obs) method.")
            collector = minari.DataCollector(
                _SpecOverride(env, _clean_spec(env)), record_infos=True,
                step_data_callback=_make_step_callback(ctx),
            )
        except BaseException:
            env.close()
            raise
        summary = RecordSummary(dataset_id, None, 0, 0, 0.0, 0.0,
                                root=Path(get_dataset_path()))
        interrupted: BaseException | None = None
        pacer = RealtimePacer(dt) if realtime else None
        bar = _progress(episodes, progress, f"{env_id} -> {dataset_id}")
        t0 = time.perf_counter()
        try:
            # a first Ctrl-C stops at the next step boundary, and is held off while saving
            with _SigintAtStepBoundary() as sigint:
                try:
                    for ep in range(int(episodes)):
                        obs, _ = collector.reset(seed=int(seed) + ep,
                                                 options=copy.deepcopy(options))
                        _call(dev, "reset")
                        if pacer is not None:
                            pacer.reset()
                        n = 0
                        while True:
                            sigint.check()
                            action = dev.action(obs)
                            ctx.label = str(getattr(dev, "label", "") or "")
                            obs, _, terminated, truncated, _ = collector.step(action)
                            n += 1
                            if bar is not None and n % 50 == 0:
                                bar.set_postfix(steps=summary.steps + n, refresh=False)
                                bar.refresh()
                            if pacer is not None:
                                pacer.wait()
                            if terminated or truncated or bool(getattr(dev, "end_episode",
                                                                       False)):
                                break
                        summary.episodes += 1
                        summary.steps += n
                        summary.episode_steps.append(n)
                        if bar is not None:
                            bar.set_postfix(steps=summary.steps, refresh=False)
                            bar.update(1)
                except (KeyboardInterrupt, Exception) as exc:
                    interrupted = exc
                    buf = collector._buffer  # the partial episode (Minari keeps it in memory)
                    n_partial = len(buf) if buf is not None else 0
                    if keep_partial and n_partial > 0:
                        # Minari flushes it at create_dataset, marking its last step truncated
                        summary.kept_partial_steps = n_partial
                        summary.episodes += 1
                        summary.steps += n_partial
                        summary.episode_steps.append(n_partial)
                    else:
                        summary.discarded_steps = n_partial
                        collector._buffer = None  # drop it: only completed episodes are saved
                    summary.interrupted = ("Ctrl-C" if isinstance(exc, KeyboardInterrupt)
                                           else f"{type(exc).__name__}: {exc}")
                finally:
                    if bar is not None:
                        bar.close()
                summary.seconds = time.perf_counter() - t0
                summary.simulated_seconds = summary.steps * dt
                if summary.episodes > 0:
                    _save(collector, env, target, dataset_id, summary, device_name, task, seed,
                          options, stochastic, author, description, env_id)
        finally:
            with contextlib.suppress(Exception):
                collector.close()  # also closes the environment
            _call(dev, "close")
        print(summary.describe(), file=out, flush=True)
        if interrupted is not None:
            raise RecordingInterrupted(summary) from interrupted
        return summary


def _save(collector: Any, env: gym.Env, target: Path, dataset_id: str, summary: RecordSummary,
          device_name: str, task: str | None, seed: int, options: dict[str, Any] | None,
          stochastic: bool, author: str, description: str | None, env_id: str) -> None:
    """Write the completed episodes as the dataset ``dataset_id`` (replacing ``target``)."""
    if target.exists():  # overwrite was given (checked before recording)
        shutil.rmtree(target)
    meta = {
        "env_id": env_id, "task": getattr(env.unwrapped, "task", task),
        "device": device_name, "seed": int(seed), "options": options,
        "stochastic": bool(stochastic), "env_attrs": _env_attrs(env),
        "label_key": LABEL_KEY, "state_key": STATE_KEY,
        "state_layout": "per movable body: pos(3) quat(4) linvel(3) angvel(3) q(n) qd(n)",
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # eval_env is the recording env
        dataset = collector.create_dataset(
            dataset_id=dataset_id,
            algorithm_name=f"{device_name}:{meta['task']}",
            author=author,
            author_email="n/a",
            code_permalink="sfm_envs/recording.py",
            description=description or (
                f"{summary.episodes} {device_name} demonstration(s) of {env_id} "
                f"task {meta['task']!r}, seeds {seed}..{seed + summary.episodes - 1}"
            ),
        )
    dataset.storage.update_metadata({METADATA_KEY: json.dumps(meta)})
    summary.path = target


def _check_options(options: dict[str, Any]) -> None:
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


def _progress(total: int, enabled: bool, desc: str) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="episode", file=sys.stderr, dynamic_ncols=True)


# -- loading -------------------------------------------------------------------------------------
def load_dataset(dataset: str | Any, data_path: str | os.PathLike | None = None) -> Any:
    """Open a Minari dataset by id (or pass a ``MinariDataset`` through), with clear errors.

    Raises :class:`DatasetError` naming the directory or file that is missing or unreadable.
    """
    import minari

    if isinstance(dataset, minari.MinariDataset):
        return dataset
    _check_id(dataset)
    import h5py

    with _minari_path(data_path):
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


def _main_file(ds: Any) -> Path:
    return Path(ds.storage.data_path) / "main_data.hdf5"


def _episode(ds: Any, k: int) -> tuple[Any, dict[str, Any]]:
    """Episode ``k`` (position in the dataset) and its metadata (seed, options)."""
    if not 0 <= k < len(ds):
        raise DatasetError(f"episode {k} is out of range: {ds.id} has {len(ds)} episode(s) "
                           f"({_main_file(ds)}).")
    idx = int(ds.episode_indices[k])
    try:
        meta = next(iter(ds.storage.get_episode_metadata([idx])))
        ep = next(iter(ds.storage.get_episodes([idx])))
    except (KeyError, OSError, AssertionError, ValueError) as exc:
        raise DatasetError(f"episode {k} of {ds.id} is unreadable in {_main_file(ds)}: "
                           f"{type(exc).__name__}: {exc}") from exc
    from minari.dataset.episode_data import EpisodeData

    return EpisodeData(**ep), meta


def _py(v: Any) -> Any:
    """NumPy scalars/arrays (HDF5 attributes) back to Python values."""
    if isinstance(v, dict):
        return {k: _py(w) for k, w in v.items()}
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
    with _minari_path(data_path):
        ds = load_dataset(dataset)
        space = ds.observation_space
        if not isinstance(space, gym.spaces.Dict) or gauge_key not in space.spaces:
            raise DatasetError(
                f"{ds.id} has no {gauge_key!r} observations (observation space {space}); "
                f"calibration needs a sensor emitting raw gauges ({_main_file(ds)})."
            )
        spec_kwargs = dict(ds.env_spec.kwargs) if ds.env_spec is not None else {}
        attrs = _recording_meta(ds).get("env_attrs", {})

        def setting(name: str) -> Any:
            return spec_kwargs[name] if spec_kwargs.get(name) is not None else attrs.get(name)

        mass, offset, sensor_seed = (setting("payload_mass"), setting("payload_offset"),
                                     setting("sensor_seed"))
        out = []
        for k in (range(len(ds)) if episodes is None else episodes):
            ep, meta = _episode(ds, int(k))
            infos = ep.infos or {}
            wrench = infos.get(wrench_key)
            t = infos.get("time")
            out.append(CalibrationTrial(
                dataset_id=ds.id, episode=int(k), seed=_py(meta.get("seed")),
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
    with _minari_path(data_path):
        ds = load_dataset(dataset)
        space = ds.observation_space
        keys: tuple[str, ...]
        if isinstance(space, gym.spaces.Dict):
            keys = tuple(space.spaces) if sensor_keys is None else tuple(sensor_keys)
            unknown = [k for k in keys if k not in space.spaces]
            if unknown:
                raise DatasetError(f"{ds.id} has no observation key(s) {unknown}; it has "
                                   f"{list(space.spaces)} ({_main_file(ds)}).")
        else:
            if sensor_keys is not None:
                raise DatasetError(f"{ds.id} has a non-Dict observation space {space}; "
                                   "sensor_keys do not apply.")
            keys = ()
        out = []
        for k in (range(len(ds)) if episodes is None else episodes):
            ep, _ = _episode(ds, int(k))
            infos = ep.infos or {}
            if LABEL_KEY not in infos:
                raise DatasetError(f"episode {k} of {ds.id} has no info[{LABEL_KEY!r}] "
                                   f"(not recorded by sfm-record?) in {_main_file(ds)}.")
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


# -- replay --------------------------------------------------------------------------------------
@dataclass
class EpisodeReplay:
    """Deviations of one replayed episode (max absolute differences, in the stored units)."""

    episode: int
    seed: int | None
    steps: int
    obs_deviation: dict[str, float]
    reward_deviation: float
    info_deviation: float
    state_deviation: float
    flags_match: bool
    restore_error: float | None = None
    restore_obs_deviation: float | None = None
    restore_state_deviation: float | None = None

    @property
    def max_obs_deviation(self) -> float:
        """The largest deviation over all observation keys."""
        return max(self.obs_deviation.values(), default=0.0)


@dataclass
class ReplayReport:
    """All replayed episodes of a dataset."""

    dataset_id: str
    path: Path
    episodes: list[EpisodeReplay]
    render_mode: str | None
    video: Path | None = None
    frames: int = 0
    warm_up_episodes: int = 0

    @property
    def max_obs_deviation(self) -> float:
        """Largest observation deviation over every replayed episode (0 means exact)."""
        return max((e.max_obs_deviation for e in self.episodes), default=0.0)

    @property
    def exact(self) -> bool:
        """Observations, rewards, infos, states and end flags all reproduced exactly."""
        return all(e.max_obs_deviation == 0 and e.reward_deviation == 0
                   and e.info_deviation == 0 and e.state_deviation == 0 and e.flags_match
                   for e in self.episodes)

    def describe(self) -> str:
        """A per-episode table and the verdict."""
        lines = [f"replay of {self.dataset_id} ({self.path}), render_mode={self.render_mode}"]
        if self.warm_up_episodes:
            lines.append(f"(episodes before the first requested one were replayed first, "
                         f"unreported: {self.warm_up_episodes}, to reproduce the simulator's "
                         "history)")
        lines.append("episode  seed        steps  max|obs dev|  reward  info   state  flags"
                     "  | restore: readback  obs 1-step  state 1-step")
        for e in self.episodes:
            r = ("" if e.restore_error is None else
                 f"  | {e.restore_error:17.3g}  {e.restore_obs_deviation:10.3g}  "
                 f"{e.restore_state_deviation:12.3g}")
            lines.append(f"{e.episode:7d}  {e.seed!s:10.10}  {e.steps:5d}  "
                         f"{e.max_obs_deviation:12.3g}  {e.reward_deviation:6.3g}  "
                         f"{e.info_deviation:5.3g}  {e.state_deviation:5.3g}  "
                         f"{'ok' if e.flags_match else 'DIFF':5}{r}")
        worst = {}
        for e in self.episodes:
            for k, v in e.obs_deviation.items():
                worst[k] = max(worst.get(k, 0.0), v)
        lines.append("largest observation deviation per key: "
                     + ", ".join(f"{k} {v:.3g}" for k, v in worst.items()))
        lines.append(f"largest deviation from the recorded observations: "
                     f"{self.max_obs_deviation:.17g} "
                     f"({'EXACT' if self.exact else 'NOT exact'})")
        if self.video is not None:
            lines.append(f"video: {self.frames} frames written to {self.video}")
        return "\n".join(lines)


def _obs_dev(a: Any, b: Any, acc: dict[str, float], key: str = "obs") -> None:
    if isinstance(a, dict):
        for k in a:
            _obs_dev(a[k], b[k], acc, k)
        return
    d = float(np.max(np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)),
                     initial=0.0))
    if d != d:  # NaN
        d = float("inf")
    acc[key] = max(acc.get(key, 0.0), d)


def _index(tree: Any, t: int) -> Any:
    if isinstance(tree, dict):
        return {k: _index(v, t) for k, v in tree.items()}
    return tree[t]


def _numeric_info_dev(info: dict[str, Any], rec: dict[str, Any], t: int) -> float:
    dev = 0.0
    for k, v in info.items():
        if k in (LABEL_KEY, STATE_KEY) or k not in rec:
            continue
        if isinstance(v, dict):
            dev = max(dev, _numeric_info_dev(v, rec[k], t))
            continue
        if isinstance(v, str):
            continue
        d = np.abs(np.asarray(v, dtype=np.float64) - np.asarray(rec[k][t], dtype=np.float64))
        dev = max(dev, float(np.max(d, initial=0.0)))
    return dev


class _VideoWriter:
    """Frames to ``.gif`` (Pillow), a directory of PNGs, or ``.mp4`` (needs imageio[ffmpeg]).

    Every ``stride``-th frame is kept (``wants()`` tells the caller whether to render the next
    one); PNGs are written as they come, GIF frames are kept palette-quantised in memory (about
    77 kB each at 320 x 240), so long GIFs are thinned to at most ``MAX_GIF_FRAMES``.
    """

    MAX_GIF_FRAMES = 1000

    def __init__(self, path: str | os.PathLike, fps: float, stride: int = 1) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        if int(stride) < 1:
            raise ValueError(f"video stride={stride!r} must be >= 1.")
        self.stride = int(stride)
        suffix = self.path.suffix.lower()
        self._ffmpeg: Any = None
        if suffix in (".mp4", ".avi", ".mov", ".mkv", ".webm"):
            try:
                import imageio.v2 as imageio
                import imageio_ffmpeg  # noqa: F401
            except ImportError as exc:
                raise ValueError(
                    f"--video {self.path}: no video encoder is installed (imageio with "
                    "imageio-ffmpeg). Install one (pip install 'imageio[ffmpeg]'), or write an "
                    "animated GIF (--video out.gif) or PNG frames (--video frames_dir/) with "
                    "Pillow, which is installed."
                ) from exc
            self.kind = "ffmpeg"  # pragma: no cover - needs imageio[ffmpeg]
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._ffmpeg = imageio.get_writer(self.path, fps=self.fps / self.stride)
        elif suffix == ".gif":
            self.kind = "gif"
        elif suffix == "" or self.path.is_dir():
            self.kind = "png"
            self.path.mkdir(parents=True, exist_ok=True)
        else:
            raise ValueError(f"--video {self.path}: use .gif, .mp4 or a directory for PNGs.")
        self._gif: list[Any] = []
        self._seen = 0
        self.frames = 0

    def wants(self) -> bool:
        """Whether the next frame offered will be kept."""
        return self._seen % self.stride == 0

    def add(self, frame: np.ndarray | None) -> None:
        """Offer a ``uint8 (H, W, 3)`` frame (``None`` is ignored)."""
        keep = self.wants()
        self._seen += 1
        if frame is None or not keep:
            return
        from PIL import Image

        img = np.asarray(frame, dtype=np.uint8)
        if self.kind == "png":
            Image.fromarray(img).save(self.path / f"frame_{self.frames:05d}.png")
        elif self.kind == "gif":
            self._gif.append(Image.fromarray(img).quantize(colors=256))
        else:  # pragma: no cover - needs imageio[ffmpeg]
            self._ffmpeg.append_data(img)
        self.frames += 1

    def close(self) -> None:
        """Finish the file; an error if no frame was written."""
        if self._ffmpeg is not None:  # pragma: no cover - needs imageio[ffmpeg]
            self._ffmpeg.close()
        if self.frames == 0:
            raise RuntimeError("no frames were rendered; nothing to write.")
        if self.kind == "gif":
            self.path.parent.mkdir(parents=True, exist_ok=True)
            ms = max(20, int(round(1000.0 * self.stride / self.fps)))
            self._gif[0].save(self.path, save_all=True, append_images=self._gif[1:],
                              duration=ms, loop=0)
            self._gif = []


def replay(
    dataset: str | Any,
    episodes: Sequence[int] | None = None,
    render: str | None = None,
    video: str | os.PathLike | None = None,
    data_path: str | os.PathLike | None = None,
    state_restore: bool = True,
    realtime: bool | None = None,
    warm_up: bool = True,
    progress: bool = False,
    video_stride: int | None = None,
) -> ReplayReport:
    """Replay episodes (default all) by their actions, and optionally from the stored states.

    Parameters
    ----------
    episodes:
        Episode positions to report (default all).
    render:
        ``None`` (DIRECT), ``"human"`` (GUI, paced in real time unless ``realtime=False``) or
        ``"rgb_array"``. ``video`` implies ``"rgb_array"``.
    video:
        Write the rendered frames of the action replay: ``.gif``, a directory (PNGs), or
        ``.mp4`` (needs ``imageio[ffmpeg]``, not installed by default: a clear error).
    state_restore:
        Also run the state-restore replay (in a second, headless environment).
    warm_up:
        Replay the episodes before the first requested one too (not reported), so that every
        replayed episode finds the simulator with the same history as when it was recorded.
        Needed where an environment's reset is not independent of earlier episodes (seen in
        Wander-v0 with a fixed ``arena_seed``: ``restoreState`` does not restore the sleeping
        state of the movable boxes). ``False`` replays each requested episode in a fresh
        history.
    progress:
        Show a progress bar (stderr), one tick per replayed episode.
    video_stride:
        Keep every n-th frame (default 1; for a GIF enough to keep at most 1000 frames).
    """
    from sfm_envs.teleop.base import RealtimePacer, control_period

    if render not in (None, "human", "rgb_array"):
        raise ValueError(f"render={render!r} must be None, 'human' or 'rgb_array'.")
    if video is not None:
        if render == "human":
            raise ValueError("--video needs rgb_array frames: omit --render or use rgb_array.")
        render = "rgb_array"
    with _minari_path(data_path):
        ds = load_dataset(dataset)
        path = Path(ds.storage.data_path).parent
        wanted = list(range(len(ds))) if episodes is None else [int(k) for k in episodes]
        for k in wanted:
            if not 0 <= k < len(ds):
                raise DatasetError(f"episode {k} is out of range: {ds.id} has {len(ds)} "
                                   f"episode(s) ({_main_file(ds)}).")
        if not wanted:
            raise ValueError("no episode to replay.")
        import sfm_envs  # noqa: F401 - the spec's entry point lives there

        env = ds.recover_environment(render_mode=render)
        env_s = ds.recover_environment(render_mode=None) if state_restore else None
        writer = None
        pacer = None
        results: dict[int, EpisodeReplay] = {}
        warmed = 0
        try:
            if video is not None:
                stride = video_stride
                if stride is None:
                    stride = 1
                    if str(video).lower().endswith(".gif"):
                        lengths = ds.storage.get_episode_metadata(
                            [int(ds.episode_indices[k]) for k in wanted])
                        total = sum(int(m["total_steps"]) + 1 for m in lengths)
                        stride = -(-total // _VideoWriter.MAX_GIF_FRAMES)
                writer = _VideoWriter(video, fps=1.0 / control_period(env), stride=stride)
            if (render == "human" and realtime is not False) or realtime:
                pacer = RealtimePacer(control_period(env))
            client = _client(env)
            client_s = _client(env_s) if env_s is not None else None
            order = range(max(wanted) + 1) if warm_up else sorted(set(wanted))
            bar = _progress(len(order), progress, f"replay {ds.id}")
            for k in order:
                shown = k in wanted
                ep, meta = _episode(ds, k)
                seed = _py(meta.get("seed"))
                options = _py(meta.get("options"))
                res = _replay_actions(env, client, ep, k, seed, options,
                                      writer if shown else None, pacer if shown else None)
                if env_s is not None:
                    _replay_states(env_s, client_s, ep, seed, options, res)
                if shown:
                    results[k] = res
                else:
                    warmed += 1
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.close()
        finally:
            env.close()
            if env_s is not None:
                env_s.close()
        report = ReplayReport(ds.id, path, [results[k] for k in wanted], render,
                              warm_up_episodes=warmed)
        if writer is not None:
            writer.close()
            report.video, report.frames = writer.path, writer.frames
        return report


def _recorded_states(ep: Any) -> np.ndarray | None:
    infos = ep.infos or {}
    s = infos.get(STATE_KEY)
    return None if s is None else np.asarray(s, dtype=np.float64)


def _replay_actions(env: gym.Env, client: Any, ep: Any, k: int, seed: int | None,
                    options: dict | None, writer: _VideoWriter | None,
                    pacer: Any) -> EpisodeReplay:
    infos = ep.infos or {}
    states = _recorded_states(ep)
    obs, info = env.reset(seed=seed, options=copy.deepcopy(options))
    layout = world_layout(client)
    dev: dict[str, float] = {}
    _obs_dev(obs, _index(ep.observations, 0), dev)
    info_dev = _numeric_info_dev(info, infos, 0)
    state_dev = 0.0
    if states is not None:
        s = world_state(client, layout)
        if s.shape != states[0].shape:
            raise DatasetError(f"episode {k}: the recovered world has a state of shape "
                               f"{s.shape}, the recording {states[0].shape}.")
        state_dev = float(np.max(np.abs(s - states[0]), initial=0.0))
    reward_dev = 0.0
    flags = True
    if writer is not None:
        writer.add(env.render() if writer.wants() else None)
    if pacer is not None:
        pacer.reset()
    n = len(ep.rewards)
    for t in range(n):
        obs, rew, term, trunc, info = env.step(_index(ep.actions, t))
        _obs_dev(obs, _index(ep.observations, t + 1), dev)
        reward_dev = max(reward_dev, abs(float(rew) - float(ep.rewards[t])))
        info_dev = max(info_dev, _numeric_info_dev(info, infos, t + 1))
        if states is not None:
            state_dev = max(state_dev, float(np.max(
                np.abs(world_state(client, layout) - states[t + 1]), initial=0.0)))
        # an operator may end an episode early (recorded truncated): only a termination, or an
        # end that the recording did not have, is a mismatch
        if bool(term) != bool(ep.terminations[t]) or (bool(trunc) and not ep.truncations[t]):
            flags = False
        if writer is not None:
            writer.add(env.render() if writer.wants() else None)
        if pacer is not None:
            pacer.wait()
        if (term or trunc) and t < n - 1:
            flags = False
            break
    return EpisodeReplay(k, seed, n, dev, reward_dev, info_dev, state_dev, flags)


def _replay_states(env: gym.Env, client: Any, ep: Any, seed: int | None,
                   options: dict | None, result: EpisodeReplay) -> None:
    states = _recorded_states(ep)
    if states is None:
        return
    env.reset(seed=seed, options=copy.deepcopy(options))
    layout = world_layout(client)
    readback = obs_dev = state_dev = 0.0
    for t in range(len(ep.rewards)):
        set_world_state(client, states[t], layout)
        readback = max(readback, float(np.max(np.abs(world_state(client, layout) - states[t]),
                                              initial=0.0)))
        obs, *_ = env.step(_index(ep.actions, t))
        acc: dict[str, float] = {}
        _obs_dev(obs, _index(ep.observations, t + 1), acc)
        obs_dev = max(obs_dev, max(acc.values(), default=0.0))
        state_dev = max(state_dev, float(np.max(
            np.abs(world_state(client, layout) - states[t + 1]), initial=0.0)))
    result.restore_error = readback
    result.restore_obs_deviation = obs_dev
    result.restore_state_deviation = state_dev


# -- command line --------------------------------------------------------------------------------
def _json_arg(text: str | None, what: str) -> dict[str, Any] | None:
    if text is None:
        return None
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise SystemExit(f"{what}: not valid JSON ({exc}): {text!r}") from exc
    if not isinstance(value, dict):
        raise SystemExit(f"{what}: expected a JSON object, got {text!r}")
    return value


def record_main(argv: Sequence[str] | None = None) -> int:
    """``sfm-record ENV_ID --task TASK --device scripted --episodes N --dataset-id ID ...``."""
    p = argparse.ArgumentParser(
        prog="sfm-record",
        description="Record demonstrations of an sfm_envs environment as a Minari dataset.",
    )
    p.add_argument("env_id", help="e.g. sfm_envs/PumaWrist-v0")
    p.add_argument("--task", default=None, help="task (env kwarg and operator), e.g. calibrate")
    p.add_argument("--device", default="scripted", choices=("scripted", "keyboard", "gamepad"))
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--dataset-id", required=True, help="e.g. sfm/puma-calibrate/scripted-v0")
    p.add_argument("--seed", type=int, default=0, help="episode k is reset with seed + k")
    p.add_argument("--data-path", default=None,
                   help="datasets root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--realtime", action="store_true",
                   help="pace at the control rate (default for keyboard/gamepad)")
    p.add_argument("--max-episode-steps", type=int, default=None, help="episode length limit")
    p.add_argument("--env-kwargs", default=None, help="JSON object of extra gym.make kwargs")
    p.add_argument("--options", default=None, help="JSON object of reset options")
    p.add_argument("--stochastic", action="store_true",
                   help="scripted operator with its white command noise (deterministic=False)")
    p.add_argument("--keep-partial", action="store_true",
                   help="on Ctrl-C keep the interrupted episode too (marked truncated)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        record(a.env_id, a.dataset_id, task=a.task, device=a.device, episodes=a.episodes,
               seed=a.seed, data_path=a.data_path, overwrite=a.overwrite,
               realtime=True if (a.realtime or a.device != "scripted") else False,
               env_kwargs=_json_arg(a.env_kwargs, "--env-kwargs"),
               max_episode_steps=a.max_episode_steps,
               options=_json_arg(a.options, "--options"), stochastic=a.stochastic,
               progress=not a.no_progress, keep_partial=a.keep_partial)
    except RecordingInterrupted as exc:
        cause = exc.__cause__
        if isinstance(cause, KeyboardInterrupt):
            return 130
        import traceback

        traceback.print_exception(cause, file=sys.stderr)
        print(f"sfm-record: recording failed: {type(cause).__name__}: {cause} (completed "
              "episodes were kept, see above)", file=sys.stderr)
        return 1
    except (DatasetError, ValueError, TypeError, ImportError, RuntimeError) as exc:
        print(f"sfm-record: error: {exc}", file=sys.stderr)
        return 2
    return 0


def replay_main(argv: Sequence[str] | None = None) -> int:
    """``sfm-replay DATASET_ID [--episode K] [--render human|rgb_array] [--video out.mp4]``."""
    p = argparse.ArgumentParser(
        prog="sfm-replay",
        description="Re-execute a recorded dataset's actions and report the deviation from the "
                    "recorded observations (exactly 0 in DIRECT mode); also replay from the "
                    "stored simulator states.",
    )
    p.add_argument("dataset_id")
    p.add_argument("--episode", type=int, action="append", default=None,
                   help="episode index (repeatable; default: all)")
    p.add_argument("--render", choices=("human", "rgb_array"), default=None)
    p.add_argument("--video", default=None,
                   help="out.gif, a directory for PNG frames, or out.mp4 (needs imageio[ffmpeg])")
    p.add_argument("--data-path", default=None)
    p.add_argument("--no-state-restore", action="store_true",
                   help="skip the state-restore replay")
    p.add_argument("--no-warm-up", action="store_true",
                   help="do not replay the episodes before the first requested one")
    p.add_argument("--video-stride", type=int, default=None,
                   help="keep every n-th frame (default 1; GIFs thinned to <= 1000 frames)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        report = replay(a.dataset_id, episodes=a.episode, render=a.render, video=a.video,
                        data_path=a.data_path, state_restore=not a.no_state_restore,
                        warm_up=not a.no_warm_up, progress=not a.no_progress,
                        video_stride=a.video_stride)
    except (DatasetError, ValueError, RuntimeError) as exc:
        print(f"sfm-replay: error: {exc}", file=sys.stderr)
        return 2
    print(report.describe(), flush=True)
    if not report.exact:
        print("sfm-replay: the replay did not reproduce the recording exactly", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(record_main())
