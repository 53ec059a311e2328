"""Replaying a dataset (:func:`replay`, CLI ``sfm-replay``).

*Action replay*: recover the environment, reset it with the episode's seed and options,
re-execute the recorded actions, and report the largest deviation from the recorded
observations (and rewards, infos and simulator states). In DIRECT mode it is exactly 0.
*State-restore replay*: reset the same way, then before every step put the simulator into
the stored state (:func:`~sfm_envs.recording.state.set_world_state`) and step the recorded
action; it reports the read-back error of the restore and the one-step deviations from the
recorded next step. Episodes before the first requested one are replayed first (unreported), so
each episode meets the simulator history it was recorded with (Wander-v0 with a fixed arena
depends on it: PyBullet's ``restoreState`` does not restore the boxes' sleeping state).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.recording.common import LABEL_KEY, STATE_KEY, DatasetError, minari_path
from sfm_envs.recording.loaders import episode_data, load_dataset, main_file, py_value
from sfm_envs.recording.progress import progress as make_progress
from sfm_envs.recording.state import env_client, set_world_state, world_layout, world_state
from sfm_envs.recording.video import VideoWriter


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


def replay(
    dataset: str | Any,
    episodes: Sequence[int] | None = None,
    render: str | None = None,
    video: str | os.PathLike | None = None,
    data_path: str | os.PathLike | None = None,
    state_restore: bool = True,
    realtime: bool | None = None,
    warm_up: bool = False,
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
        ``.mp4`` (ffmpeg from imageio-ffmpeg; other suffixes .avi .mov .mkv .webm too).
    state_restore:
        Also run the state-restore replay (in a second, headless environment).
    warm_up:
        Replay the episodes before the first requested one too (not reported), for an
        environment whose reset is not independent of earlier episodes. Every environment of
        ``sfm_envs`` repeats an episode whatever ran before (Wander-v0 rebuilds its world at
        reset; ``tests/envs/test_determinism.py``), so the default is ``False``.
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
    with minari_path(data_path):
        ds = load_dataset(dataset)
        path = Path(ds.storage.data_path).parent
        wanted = list(range(len(ds))) if episodes is None else [int(k) for k in episodes]
        for k in wanted:
            if not 0 <= k < len(ds):
                raise DatasetError(f"episode {k} is out of range: {ds.id} has {len(ds)} "
                                   f"episode(s) ({main_file(ds)}).")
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
                        stride = -(-total // VideoWriter.MAX_GIF_FRAMES)
                writer = VideoWriter(video, fps=1.0 / control_period(env), stride=stride)
            if (render == "human" and realtime is not False) or realtime:
                pacer = RealtimePacer(control_period(env))
            client = env_client(env)
            client_s = env_client(env_s) if env_s is not None else None
            order = range(max(wanted) + 1) if warm_up else sorted(set(wanted))
            bar = make_progress(len(order), progress, f"replay {ds.id}")
            for k in order:
                shown = k in wanted
                ep, meta = episode_data(ds, k)
                seed = py_value(meta.get("seed"))
                options = py_value(meta.get("options"))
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
                    options: dict | None, writer: VideoWriter | None,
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
