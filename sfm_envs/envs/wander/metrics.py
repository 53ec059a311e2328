"""Wander episode metrics (``sfm_envs/Wander-v0``): coverage, collisions, stalls, jams, escapes.

Record an episode with :class:`EpisodeRecorder` (``record(info)`` after every ``env.step``), or
pass the arrays to :func:`episode_metrics` directly; :func:`jam_spans` gives the steps each jam
started and ended at.

Definitions (times in s, distances in m)
-----------------------------------------
``coverage``
    The environment's fraction of free cells visited (its last ``info["coverage"]``).
``collisions_per_minute``
    Collisions (rising edges of the bumper, ``info["collisions"]``) per simulated minute.
``stalled_fraction``
    Fraction of the steps with the stall flag up.
*stuck* and *escape*
    The robot is **stuck** from a *jam onset* until it *escapes*. An onset is either a step
    with the stall flag up, or the start of a window of ``stuck_time`` (3 s) during which the
    robot's centre stayed within ``stuck_radius`` (0.15 m) of where it was at the window's start
    (this catches jams without a stall: dithering in a corner, turning on the spot, standing).
    The robot escapes at the first later step at which it is more than ``escape_distance``
    (0.5 m) from its position at the onset and not stalled. ``escape_times`` lists each
    escaped jam's duration; a jam still open at the end of the episode is *unescaped* and counts
    towards ``longest_stuck`` with the time until the end (a censored duration).
``longest_stuck``
    The longest stuck stretch, escaped or not.
``stuck_fraction``
    Fraction of the episode spent stuck.
``jam_xy``, ``jam_durations``
    Where each jam started (the onset position, m) and how long it lasted (s; censored at the
    episode's end for an unescaped one).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = ["EpisodeMetrics", "EpisodeRecorder", "episode_metrics", "jam_spans", "summarize",
           "STUCK_RADIUS", "STUCK_TIME", "ESCAPE_DISTANCE"]

STUCK_RADIUS = 0.15  # m
STUCK_TIME = 3.0  # s
ESCAPE_DISTANCE = 0.5  # m


@dataclass
class EpisodeMetrics:
    """Metrics of one episode (module docstring for the definitions)."""

    duration: float  # s
    coverage: float  # fraction of free cells
    collisions: int
    collisions_per_minute: float
    stalled_fraction: float
    stuck_fraction: float
    n_jams: int
    n_unescaped: int
    longest_stuck: float  # s
    escape_times: np.ndarray = field(repr=False)  # (n_escaped,) s
    jam_xy: np.ndarray = field(repr=False)  # (n_jams, 2) m, where each jam started
    jam_durations: np.ndarray = field(repr=False)  # (n_jams,) s, unescaped ones censored

    def as_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict (``escape_times`` as a list)."""
        d = asdict(self)
        for key in ("escape_times", "jam_durations"):
            d[key] = [float(t) for t in d[key]]
        d["jam_xy"] = np.asarray(self.jam_xy).tolist()
        return d


def _stuck_windows(xy: np.ndarray, w: int, radius: float) -> np.ndarray:
    """``(n,)`` bool: a ``w``-step window starting at step i stays within ``radius`` of xy[i]."""
    n = len(xy)
    out = np.zeros(n, dtype=bool)
    if w < 1 or n <= w:
        return out
    win = np.lib.stride_tricks.sliding_window_view(xy, w + 1, axis=0)  # (n - w, 2, w + 1)
    disp = np.hypot(win[:, 0, :] - win[:, 0, :1], win[:, 1, :] - win[:, 1, :1]).max(axis=1)
    out[: n - w] = disp < radius
    return out


def jam_spans(
    xy: np.ndarray,
    stalled: np.ndarray,
    dt: float,
    stuck_radius: float = STUCK_RADIUS,
    stuck_time: float = STUCK_TIME,
    escape_distance: float = ESCAPE_DISTANCE,
) -> np.ndarray:
    """``(n_jams, 2)`` int: each jam's onset step and the step it escaped at (``n``, the number
    of steps, for a jam still open at the end), by the module docstring's definitions.

    ``xy (n, 2)`` robot positions (m) and ``stalled (n,)`` the stall flag after each step;
    ``dt`` seconds per step.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    stalled = np.asarray(stalled, dtype=bool).reshape(-1)
    n = len(xy)
    if len(stalled) != n:
        raise ValueError(f"xy has {n} steps but stalled has {len(stalled)}; they must match.")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r} s must be positive and finite.")
    window_onset = _stuck_windows(xy, int(round(stuck_time / dt)), stuck_radius)
    spans: list[tuple[int, int]] = []
    i = 0
    while i < n:
        if stalled[i] or window_onset[i]:
            anchor = xy[i]
            j = i + 1
            while j < n and (stalled[j] or math.hypot(*(xy[j] - anchor)) <= escape_distance):
                j += 1
            spans.append((i, j))
            i = j + 1
        else:
            i += 1
    return np.asarray(spans, dtype=int).reshape(-1, 2)


def episode_metrics(
    xy: np.ndarray,
    stalled: np.ndarray,
    dt: float,
    collisions: int,
    coverage: float,
    stuck_radius: float = STUCK_RADIUS,
    stuck_time: float = STUCK_TIME,
    escape_distance: float = ESCAPE_DISTANCE,
) -> EpisodeMetrics:
    """Metrics of one episode.

    Parameters
    ----------
    xy:
        ``(n, 2)`` robot positions (m, world) after each step.
    stalled:
        ``(n,)`` the stall flag after each step.
    dt:
        Seconds per step.
    collisions, coverage:
        The episode's collision count and final coverage fraction.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    stalled = np.asarray(stalled, dtype=bool).reshape(-1)
    n = len(xy)
    spans = jam_spans(xy, stalled, dt, stuck_radius, stuck_time, escape_distance)
    lengths = (spans[:, 1] - spans[:, 0]) * dt
    escaped = spans[:, 1] < n
    duration = n * dt
    minutes = duration / 60.0
    return EpisodeMetrics(
        duration=duration,
        coverage=float(coverage),
        collisions=int(collisions),
        collisions_per_minute=float(collisions / minutes) if minutes > 0 else 0.0,
        stalled_fraction=float(stalled.mean()) if n else 0.0,
        stuck_fraction=int((spans[:, 1] - spans[:, 0]).sum()) / n if n else 0.0,
        n_jams=len(spans),
        n_unescaped=int((~escaped).sum()),
        longest_stuck=float(lengths.max()) if len(spans) else 0.0,
        escape_times=lengths[escaped],
        jam_xy=xy[spans[:, 0]].reshape(-1, 2),
        jam_durations=lengths,
    )


class EpisodeRecorder:
    """Collects ``info`` dicts of one ``Wander-v0`` episode and computes its metrics.

    ``dt`` is the environment's step (``env.unwrapped.dt``).
    """

    def __init__(self, dt: float) -> None:
        self.dt = float(dt)
        self.xy: list[tuple[float, float]] = []
        self.stalled: list[bool] = []
        self.last: dict[str, Any] = {}

    def record(self, info: dict[str, Any]) -> None:
        """Add the ``info`` returned by one ``env.step``."""
        pose = info["pose"]
        self.xy.append((float(pose[0]), float(pose[1])))
        self.stalled.append(bool(info["stalled"]))
        self.last = info

    def metrics(self, **kwargs: float) -> EpisodeMetrics:
        """The episode's :class:`EpisodeMetrics` (``kwargs``: thresholds of
        :func:`episode_metrics`)."""
        if not self.xy:
            raise ValueError("no steps recorded; call record(info) after every env.step.")
        return episode_metrics(np.array(self.xy), np.array(self.stalled), self.dt,
                               collisions=int(self.last["collisions"]),
                               coverage=float(self.last["coverage"]), **kwargs)


def summarize(episodes: list[EpisodeMetrics]) -> dict[str, float]:
    """Means over episodes, the pooled escape-time distribution (median, 90th percentile,
    max) and the longest stuck stretch of all, as a flat dict."""
    if not episodes:
        raise ValueError("no episodes to summarize.")
    esc = np.concatenate([e.escape_times for e in episodes])

    def pct(q: float) -> float:
        return float(np.percentile(esc, q)) if len(esc) else float("nan")

    return {
        "episodes": len(episodes),
        "coverage": float(np.mean([e.coverage for e in episodes])),
        "collisions_per_minute": float(np.mean([e.collisions_per_minute for e in episodes])),
        "stalled_fraction": float(np.mean([e.stalled_fraction for e in episodes])),
        "stuck_fraction": float(np.mean([e.stuck_fraction for e in episodes])),
        "jams_per_episode": float(np.mean([e.n_jams for e in episodes])),
        "unescaped": int(sum(e.n_unescaped for e in episodes)),
        "escapes": int(len(esc)),
        "escape_median": pct(50),
        "escape_p90": pct(90),
        "escape_max": float(esc.max()) if len(esc) else float("nan"),
        "longest_stuck": float(max(e.longest_stuck for e in episodes)),
        "longest_stuck_mean": float(np.mean([e.longest_stuck for e in episodes])),
    }
