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
import tempfile
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym
import numpy as np

from sfm_envs.parallel import TaskError, check_engine, connect_ray, run_tasks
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
from sfm_envs.recording.journal import Journal, write_durably
from sfm_envs.recording.progress import progress as make_progress
from sfm_envs.recording.recover import build_dataset, notice
from sfm_envs.teleop.takeover import ACTOR_KEY, POLICY_ACTION_KEY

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
    #: with a policy: handovers to the operator, and the steps the operator acted
    takeovers: int | None = None
    operator_steps: int | None = None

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
        if self.takeovers is not None:
            lines.append(f"the operator took over {self.takeovers} time(s) and acted "
                         f"{self.operator_steps} step(s); the policy acted the others")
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
                 stochastic: bool, policy: Any = None) -> tuple[Any, str]:
    from sfm_envs.teleop import make_device

    env_task = getattr(env.unwrapped, "task", None) if task is None else task
    if policy is not None:
        from sfm_envs.teleop.takeover import ScriptedTakeover, Takeover, make_takeover

        if isinstance(device, str):
            dev = make_takeover(device, env, policy, task=env_task, seed=seed,
                                deterministic=not stochastic)
        else:  # a takeover device, or a scripted teacher's device (e.g. in a style)
            dev = device(env)
            if not isinstance(dev, Takeover):
                dev = ScriptedTakeover(env, policy, dev)
        return dev, dev.name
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
                      stacklevel=_caller_stacklevel())


def _caller_stacklevel() -> int:
    """The ``stacklevel`` (for a warning raised by our caller) of the first frame outside this
    module: the warning points at the code that called :func:`record`."""
    frame, level = sys._getframe(2), 2
    while frame is not None and frame.f_code.co_filename == __file__:
        frame, level = frame.f_back, level + 1
    return level


@dataclass
class _Session:
    """One recording's state: the environment (with the dataset's spec), the device and its
    name, the step callback and the context it reads, the control period ``dt`` (s), the
    summary being filled in, the optional pacer and progress bar, the journal and the buffer of
    the episode in progress (``None`` between episodes)."""

    env: gym.Env
    dev: Any
    device_name: str
    callback: Callable[..., dict[str, Any]]
    ctx: RecordingContext
    dt: float
    summary: RecordSummary
    pacer: Any = None
    bar: Any = None
    journal: Journal | None = None
    buf: Any = None
    #: with a policy: the per-step ``actor`` and ``policy_action`` infos of the last action
    takeover: dict[str, Any] | None = None
    #: a scripted device named by string: ``seed -> device`` (each episode ``k`` gets a device
    #: seeded ``seed + k``, so it is determined by its own seed, whichever worker records it)
    remake: Callable[[int], Any] | None = None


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
    policy: Any = None,
    workers: int = 1,
    ray: str | None = None,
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

    ``policy`` (an object with SB3's ``predict``, or a callable ``env -> policy``) drives and
    the device takes over to correct it (:mod:`sfm_envs.teleop.takeover`: the scripted teacher
    by its rules, the keyboard while a drive key is held, the gamepad while a button is held);
    every step then also records ``info["actor"]`` (``"policy"`` or ``"operator"``) and
    ``info["policy_action"]`` (the policy's proposed action), at the reset ``""`` and zeros.

    A scripted device (``device="scripted"``) is made anew for every episode, seeded
    ``seed + k``, so episode ``k`` depends on its own seed only. ``workers`` > 1 records the
    episodes on that many local processes, ``ray`` (an address, or ``"local"``) as Ray tasks
    (:mod:`sfm_envs.parallel`): each episode is sent back to this process and staged at once,
    and the dataset is the one a serial recording makes, episodes in seed order
    (:func:`_record_parallel`; scripted devices, or picklable device factories, only).

    Raises :class:`RecordingInterrupted` after Ctrl-C or an exception mid-episode, once the
    completed episodes are saved.
    """
    out = stream or sys.stdout
    _check_arguments(dataset_id, episodes, options, env_kwargs)
    check_engine(workers, ray)
    if int(workers) > 1 or ray is not None:
        return _record_parallel(
            _EpisodeJob(env_id, task, device, 0, int(seed), options, env_kwargs,
                        max_episode_steps, stochastic, policy),
            dataset_id, episodes, data_path, overwrite, realtime, progress, out, author,
            description, workers, ray)
    from sfm_envs.teleop.base import RealtimePacer

    with minari_path(data_path):
        root = _prepare_root(dataset_id, overwrite, out)
        s = _open_session(env_id, task, device, seed, stochastic, env_kwargs, max_episode_steps,
                          RecordSummary(dataset_id, None, 0, 0, 0.0, 0.0, root=root), policy)
        meta = _meta(s, env_id, task, seed, options, stochastic)
        interrupted: BaseException | None = None
        s.pacer = RealtimePacer(s.dt) if realtime else None
        s.bar = make_progress(episodes, progress, f"{env_id} -> {dataset_id}")
        t0 = time.perf_counter()
        try:
            s.journal = Journal.create(root, _journal_header(s, dataset_id, episodes, meta,
                                                             author, description))
            # a first Ctrl-C stops at the next step boundary, and is held off while saving
            with SigintAtStepBoundary() as sigint:
                interrupted = _record_episodes(s, episodes, seed, options, keep_partial, sigint)
                _save(s, time.perf_counter() - t0, dataset_id, root, overwrite)
        finally:
            _add_takeovers(s)
            if s.journal is not None:
                s.journal.release()  # kept on disk if saving failed: sfm-record --recover
            s.env.close()
            _call(s.dev, "close")
        print(s.summary.describe(), file=out, flush=True)
        if interrupted is not None:
            raise RecordingInterrupted(s.summary) from interrupted
        return s.summary


def _check_arguments(dataset_id: str, episodes: int, options: dict[str, Any] | None,
                     env_kwargs: dict[str, Any] | None) -> None:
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


def _prepare_root(dataset_id: str, overwrite: bool, out: TextIO) -> Path:
    """The datasets root (inside ``minari_path``), checked free for ``dataset_id``; the
    interrupted runs left there are named on ``out``."""
    root = datasets_root()
    _check_free(root, dataset_id, overwrite)
    left = notice()
    if left:
        print(left, file=out, flush=True)
    return root


def _check_free(root: Path, dataset_id: str, overwrite: bool) -> None:
    target = root / dataset_id
    if target.exists() and not overwrite:
        raise DatasetExistsError(
            f"dataset {dataset_id!r} already exists at {target}; pass --overwrite "
            "(overwrite=True) to replace it, or choose another name or version."
        )


def _open_session(env_id: str, task: str | None, device: DeviceSpec, seed: int,
                  stochastic: bool, env_kwargs: dict[str, Any] | None,
                  max_episode_steps: int | None, summary: RecordSummary,
                  policy: Any = None) -> _Session:
    """The environment, the device and the step callback; the environment is closed again if
    the device cannot start (set-up errors are raised as they are)."""
    from sfm_envs.teleop import HUMAN_DEVICES
    from sfm_envs.teleop.base import control_period

    # a person needs to see the robot: human devices open the GUI (the dataset's env spec
    # is kept headless, see clean_spec)
    human = isinstance(device, str) and device in HUMAN_DEVICES
    raw_env = make_env(env_id, task, env_kwargs, max_episode_steps,
                       render_mode="human" if human else None)
    env = SpecOverride(raw_env, clean_spec(raw_env))
    ctx = RecordingContext()
    dt = control_period(raw_env)
    try:
        dev, device_name = _make_device(device, raw_env, task, seed, stochastic, policy)
        callback = make_step_callback(ctx)()
    except BaseException:
        env.close()
        raise
    s = _Session(env, dev, device_name, callback, ctx, dt, summary)
    if device == "scripted":
        s.remake = lambda ep_seed: _make_device(device, raw_env, task, ep_seed, stochastic,
                                                policy)[0]
    if policy is not None:
        s.takeover = _takeover_info(env, "", np.zeros(env.action_space.shape,
                                                      dtype=env.action_space.dtype))
    return s


def _meta(s: _Session, env_id: str, task: str | None, seed: int,
          options: dict[str, Any] | None, stochastic: bool) -> dict[str, Any]:
    """The recording's metadata, kept in the dataset."""
    return {
        "env_id": env_id, "task": getattr(s.env.unwrapped, "task", task),
        "device": s.device_name, "seed": int(seed), "options": options,
        "stochastic": bool(stochastic), "env_attrs": env_attrs(s.env), "label_key": LABEL_KEY,
        "state_key": STATE_KEY, "state_layout": STATE_LAYOUT,
    }


def _journal_header(s: _Session, dataset_id: str, episodes: int, meta: dict[str, Any],
                    author: str, description: str | None) -> dict[str, Any]:
    """What the journal (and then the dataset) records about the recording."""
    return {
        "dataset_id": dataset_id, "env_id": meta["env_id"], "episodes_requested": int(episodes),
        "env_spec": s.env.spec.to_json() if s.env.spec is not None else None,
        "algorithm_name": f"{s.device_name}:{meta['task']}", "author": author,
        "description": description, "meta": meta,
    }


def _record_episodes(s: _Session, episodes: int, seed: int, options: dict[str, Any] | None,
                     keep_partial: bool, sigint: SigintAtStepBoundary) -> BaseException | None:
    """Record and stage every episode; return the Ctrl-C or exception that stopped them (the
    partial episode then kept or dropped), or ``None``."""
    try:
        for ep in range(int(episodes)):
            if ep > 0 and s.remake is not None:
                _add_takeovers(s)
                _call(s.dev, "close")
                s.dev = s.remake(int(seed) + ep)
            obs = _start_episode(s, ep, int(seed) + ep, copy.deepcopy(options))
            n = _run_episode(s, ep, obs, sigint)
            _flush_episode(s, n)
    except (KeyboardInterrupt, Exception) as exc:
        _end_partial(s, keep_partial)
        s.summary.interrupted = ("Ctrl-C" if isinstance(exc, KeyboardInterrupt)
                                 else f"{type(exc).__name__}: {exc}")
        return exc
    finally:
        if s.bar is not None:
            s.bar.close()
    return None


def _add_takeovers(s: _Session) -> None:
    """Add the device's handovers and operator steps to the summary (with a policy)."""
    if s.takeover is not None:
        s.summary.takeovers = (s.summary.takeovers or 0) + int(s.dev.takeovers)
        s.summary.operator_steps = (s.summary.operator_steps or 0) + int(s.dev.operator_steps)


def _start_episode(s: _Session, ep: int, ep_seed: int, ep_options: dict[str, Any] | None) -> Any:
    """Reset episode ``ep`` into a new buffer; return the first observation."""
    from minari.data_collector import EpisodeBuffer

    s.journal.heartbeat(ep, 0, force=True)
    obs, info = s.env.reset(seed=ep_seed, options=ep_options)
    if s.takeover is not None:  # the reset's info: no actor yet
        info = _with_takeover(info, _takeover_info(s.env, "", np.zeros_like(
            s.takeover[POLICY_ACTION_KEY])))
    data = s.callback(env=s.env, obs=obs, info=info)
    _warn_outside(s.env.observation_space, data["observation"], "Observation")
    s.buf = EpisodeBuffer(id=ep, seed=ep_seed, options=ep_options,
                          observations=data["observation"], infos=data["info"])
    _call(s.dev, "reset")
    if s.pacer is not None:
        s.pacer.reset()
    return obs


def _run_episode(s: _Session, ep: int, obs: Any, sigint: SigintAtStepBoundary) -> int:
    """Step until the environment or the device ends the episode; return its steps."""
    n = 0
    while True:
        sigint.check()
        obs, done = _step(s, obs)
        n += 1
        s.journal.heartbeat(ep, n)
        if s.bar is not None and n % 50 == 0:
            s.bar.set_postfix(steps=s.summary.steps + n, refresh=False)
            s.bar.refresh()
        if s.pacer is not None:
            s.pacer.wait()
        if done or bool(getattr(s.dev, "end_episode", False)):
            return n


def _act(s: _Session, obs: Any) -> Any:
    """The action for ``obs``, and the label the recording stores with it (with a policy: who
    acted and what the policy proposed, from the takeover device)."""
    action = s.dev.action(obs)
    s.ctx.label = str(getattr(s.dev, "label", "") or "")
    if s.takeover is not None:
        s.takeover = _takeover_info(s.env, s.dev.actor, s.dev.policy_action)
    return action


def _takeover_info(env: gym.Env, actor: str, policy_action: Any) -> dict[str, Any]:
    space = env.action_space
    return {ACTOR_KEY: str(actor),
            POLICY_ACTION_KEY: np.asarray(policy_action, dtype=space.dtype).reshape(space.shape)}


def _with_takeover(info: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``info`` with the takeover keys added (the environment must not have them)."""
    clash = sorted(set(info) & set(extra))
    if clash:
        raise ValueError(f"the environment's info already has {clash}; a recording with a "
                         "policy reserves them.")
    return {**info, **extra}


def _step(s: _Session, obs: Any) -> tuple[Any, bool]:
    """One step into the buffer; return the new observation and whether the env ended."""
    action = _act(s, obs)
    obs, rew, terminated, truncated, info = s.env.step(action)
    if s.takeover is not None:
        info = _with_takeover(info, s.takeover)
    data = s.callback(env=s.env, obs=obs, info=info, action=action, rew=rew,
                      terminated=terminated, truncated=truncated)
    _warn_outside(s.env.observation_space, data["observation"], "Observation")
    _warn_outside(s.env.action_space, data["action"], "Action")
    s.buf = s.buf.add_step_data(data)
    return obs, terminated or truncated


def _flush_episode(s: _Session, n: int) -> None:
    """Stage the completed episode of ``n`` steps durably and count it."""
    if not s.buf.terminations[-1]:
        s.buf.truncations[-1] = True  # ended by the operator or a time limit
    s.journal.add_episode(s.buf)
    s.buf = None
    s.summary.episodes += 1
    s.summary.steps += n
    s.summary.episode_steps.append(n)
    if s.bar is not None:
        s.bar.set_postfix(steps=s.summary.steps, refresh=False)
        s.bar.update(1)


def _end_partial(s: _Session, keep_partial: bool) -> None:
    """Keep the interrupted episode (truncated) if asked and it has steps, else drop it."""
    n_partial = len(s.buf) if s.buf is not None else 0
    if keep_partial and n_partial > 0:
        s.buf.truncations[-1] = not s.buf.terminations[-1]
        s.journal.add_episode(s.buf, partial=True)
        s.summary.kept_partial_steps = n_partial
        s.summary.episodes += 1
        s.summary.steps += n_partial
        s.summary.episode_steps.append(n_partial)
    else:
        s.summary.discarded_steps = n_partial


def _save(s: _Session, seconds: float, dataset_id: str, root: Path, overwrite: bool) -> None:
    """Fill in the summary's times, turn the staged episodes into the dataset (if any) and
    remove the staging directory."""
    s.summary.seconds = seconds
    s.summary.simulated_seconds = s.summary.steps * s.dt
    if s.summary.episodes > 0:
        try:
            s.summary.path, _ = build_dataset(s.journal, dataset_id, s.env, root,
                                              overwrite=overwrite)
        except Exception as exc:
            raise RuntimeError(
                f"saving dataset {dataset_id!r} failed ({type(exc).__name__}: "
                f"{exc}); the {s.summary.episodes} completed episode(s) are kept in "
                f"{s.journal.path}: run sfm-record --recover --data-path {root}"
            ) from exc
    s.journal.remove()


# -- recording on several workers ----------------------------------------------------------------
@dataclass(frozen=True)
class _EpisodeJob:
    """One episode for a worker (plain, picklable data): the environment, the device, the
    episode's index and seed (``seed`` of the recording + ``episode``), its reset options."""

    env_id: str
    task: str | None
    device: DeviceSpec
    episode: int
    seed: int
    options: dict[str, Any] | None
    env_kwargs: dict[str, Any] | None
    max_episode_steps: int | None
    stochastic: bool
    policy: Any = None


def _record_episode(job: _EpisodeJob) -> dict[str, Any]:
    """Record episode ``job.episode`` in this process (a worker); return its staged ``.npz``
    file's bytes (what :meth:`Journal.add_episode` writes), its steps and takeover counts."""
    s = _open_session(job.env_id, job.task, job.device, job.seed, job.stochastic,
                      job.env_kwargs, job.max_episode_steps,
                      RecordSummary("", None, 0, 0, 0.0, 0.0), job.policy)
    try:
        with tempfile.TemporaryDirectory(prefix="sfm-episode-") as tmp:
            s.journal = Journal.create(Path(tmp), {})
            obs = _start_episode(s, job.episode, job.seed, copy.deepcopy(job.options))
            n = _run_episode(s, job.episode, obs, SigintAtStepBoundary())
            _flush_episode(s, n)
            data = s.journal.episode_files()[0].read_bytes()
            s.journal.remove()
        _add_takeovers(s)
    finally:
        s.env.close()
        _call(s.dev, "close")
    return {"npz": data, "steps": n, "takeovers": s.summary.takeovers,
            "operator_steps": s.summary.operator_steps}


def _record_parallel(first: _EpisodeJob, dataset_id: str, episodes: int,
                     data_path: str | os.PathLike | None, overwrite: bool, realtime: bool,
                     progress: bool, out: TextIO, author: str, description: str | None,
                     workers: int, ray: str | None) -> RecordSummary:
    """:func:`record` with its episodes on ``workers`` processes or Ray: each episode comes back
    to this process and is staged in the run's journal as ``episode_<k>.npz`` at once (a killed
    worker loses only its episode; ``sfm-record --recover`` finds the others if this process is
    killed), then the journal becomes the dataset in seed order, as in a serial recording."""
    from sfm_envs.teleop import HUMAN_DEVICES

    if (isinstance(first.device, str) and first.device in HUMAN_DEVICES) or realtime:
        raise ValueError("recording on several workers (--workers N, --ray) needs the scripted "
                         "device and no --realtime: a person drives one episode at a time "
                         "(use --workers 1).")
    if ray is not None:
        connect_ray(ray)  # an unreachable cluster fails here, before any work
    with minari_path(data_path):
        root = _prepare_root(dataset_id, overwrite, out)
        s = _open_session(first.env_id, first.task, first.device, first.seed, first.stochastic,
                          first.env_kwargs, first.max_episode_steps,
                          RecordSummary(dataset_id, None, 0, 0, 0.0, 0.0, root=root),
                          first.policy)
        _call(s.dev, "close")  # the header's device name; each worker makes its own
        meta = _meta(s, first.env_id, first.task, first.seed, first.options, first.stochastic)
        engine = f"Ray {ray}" if ray is not None else f"{workers} workers"
        s.bar = make_progress(episodes, progress, f"{first.env_id} -> {dataset_id} ({engine})")
        jobs = [_EpisodeJob(**{**first.__dict__, "episode": k, "seed": first.seed + k})
                for k in range(int(episodes))]
        t0 = time.perf_counter()
        interrupted: BaseException | None = None
        try:
            s.journal = Journal.create(root, _journal_header(s, dataset_id, episodes, meta,
                                                             author, description))
            interrupted = _run_jobs(s, jobs, workers, ray)
            with SigintAtStepBoundary():
                _save(s, time.perf_counter() - t0, dataset_id, root, overwrite)
        finally:
            if s.journal is not None:
                s.journal.release()  # kept on disk if saving failed: sfm-record --recover
            s.env.close()
        print(s.summary.describe(), file=out, flush=True)
        if interrupted is not None:
            raise RecordingInterrupted(s.summary) from interrupted
        return s.summary


def _run_jobs(s: _Session, jobs: list[_EpisodeJob], workers: int,
              ray: str | None) -> BaseException | None:
    """Run the episodes, staging each as it arrives; fill in the summary in seed order; return
    the first failure (a worker's error or death, Ctrl-C here), or ``None``."""
    done: dict[int, dict[str, Any]] = {}

    def stage(k: int, res: dict[str, Any]) -> None:
        write_durably(s.journal.path / f"episode_{k:06d}.npz", lambda f: f.write(res["npz"]))
        done[k] = {key: v for key, v in res.items() if key != "npz"}
        if s.bar is not None:
            s.bar.update(1)

    interrupted: BaseException | None = None
    try:
        results = run_tasks(_record_episode, jobs, workers=workers, ray=ray,
                            return_exceptions=True, on_result=stage)
        failed = [r for r in results if isinstance(r, TaskError)]
        if failed:
            interrupted = failed[0]
            s.summary.interrupted = (f"{len(failed)} of {len(jobs)} episode(s) failed, first "
                                     f"{str(failed[0]).splitlines()[0]}")
    except (KeyboardInterrupt, Exception) as exc:
        interrupted = exc
        s.summary.interrupted = ("Ctrl-C" if isinstance(exc, KeyboardInterrupt)
                                 else f"{type(exc).__name__}: {exc}")
    finally:
        if s.bar is not None:
            s.bar.close()
    for k in sorted(done):
        s.summary.episodes += 1
        s.summary.steps += done[k]["steps"]
        s.summary.episode_steps.append(done[k]["steps"])
        if done[k]["takeovers"] is not None:
            s.summary.takeovers = (s.summary.takeovers or 0) + done[k]["takeovers"]
            s.summary.operator_steps = ((s.summary.operator_steps or 0)
                                        + done[k]["operator_steps"])
    return interrupted
