"""Wander-v0 skills: the recipe, scoring any controller in seeded arenas, and the baselines' glue.

* The extraction recipe that works best (``WANDER_OBS_KEYS``, ``WANDER_LAGS``), which is also
  ``sfm-skills extract``'s default for Wander-v0 datasets (:func:`skill_defaults`, found by
  :mod:`sfm_toolkit.skills` from the dataset's environment id), and the demonstration it is
  extracted from (``DEMO_*``); see ``docs/wander_skill.md``.
* Scoring: :func:`run_arena`, :func:`evaluate` (below).
* Baselines on the same footing: :class:`LibraryFeatures` / :class:`FeaturePolicy` (a model,
  e.g. behaviour cloning, acting online on the very features the skill's library computes),
  :func:`demonstration_features`, :func:`make_training_env` (SB3 vectorised workers).

A *controller factory* ``make(env) -> controller`` builds, for one environment, anything with
SB3's ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``
(the scripted teacher, the naive avoider, ``PrimitiveLibrary.policy(env)``, an SB3 model).
:func:`run_arena` drives it for ``steps`` steps in arena ``k`` from ``reset(seed=k)`` (the same
start pose as ``benchmarks/wander_baselines.py``) and returns the
:class:`sfm_envs.envs.wander.metrics.EpisodeMetrics`; :func:`evaluate` pools several arenas
with :func:`sfm_envs.envs.wander.metrics.summarize`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np

import sfm_envs  # noqa: F401
from sfm_envs.envs.wander.metrics import EpisodeMetrics, EpisodeRecorder, summarize
from sfm_envs.envs.wander.rays import sector
from sfm_toolkit.skills import SkillDefaults

__all__ = ["ENV_ID", "skill_defaults", "WANDER_DEFAULTS", "run_arena", "evaluate",
           "steps_for_minutes", "make_training_env",
           "WANDER_OBS_KEYS", "WANDER_LAGS", "WANDER_USE_LABELS", "WANDER_EXTRACTOR",
           "WANDER_EXTRACT_ARGS", "front_rays", "DEMO_SEED", "DEMO_EPISODES", "DEMO_STEPS",
           "LibraryFeatures", "FeaturePolicy", "demonstration_features",
           "replay_report"]

ENV_ID = "sfm_envs/Wander-v0"

#: Half-width of the sector whose nearest range is a feature of its own (``minima``): the
#: teacher's, and a careful driver's, slow-down reads the nearest obstacle within +-45 degrees.
FRONT_HALF_ANGLE = np.pi / 4


def front_rays(n_rays: int = 16, half_angle: float = FRONT_HALF_ANGLE) -> list[int]:
    """Indices of the rays within ``+-half_angle`` rad of straight ahead (ray ``k`` looks at
    ``2 pi k / n_rays``): ``[0, 1, 2, 14, 15]`` for the default 16."""
    return [int(k) for k in np.flatnonzero(sector(n_rays, half_angle))]


def _extractor(n_rays: int = 16) -> dict[str, Any]:
    return {"fit": "ls", "hinges": {"ranges": [0.15, 0.3, 0.6]},
            "minima": {"ranges": [front_rays(n_rays)]},
            "traces": {"bump": [10, 40], "stalled": [10, 40]},
            "gate_keys": ["trace:bump", "trace:stalled"], "action_envelope": 0.03,
            "gate_durations": 1.0, "split_modes": 8.0, "reaction_delay": "auto"}


#: The extraction recipe for Wander-v0, chosen on validation arenas 100-111 (docs/wander_skill.md:
#: the evidence): ``sfm-skills extract DATASET --use-labels --obs-keys ranges,bump,stalled
#: --lags 0 --fit ls --hinges ranges:0.15,0.3,0.6 --minima ranges:0,1,2,14,15 --traces
#: "bump:10,40;stalled:10,40" --gate-keys trace:bump,trace:stalled --action-envelope 0.03
#: --gate-durations 1 --split-modes 8 --reaction-delay auto`` (:data:`WANDER_EXTRACT_ARGS`; the
#: duration limits, the nearest range ahead, a primitive per way of a label (a turn to either
#: side) and the operator's reaction delay taken out chosen on styles 20-29's demonstrations,
#: the ways and the delay checked on styles 30-39's).
WANDER_OBS_KEYS = ("ranges", "bump", "stalled")
WANDER_LAGS = (0,)
WANDER_USE_LABELS = True
WANDER_EXTRACTOR: dict[str, Any] = _extractor()
#: The recipe as ``sfm_toolkit.skills.SkillDefaults``: what ``sfm-skills extract`` uses on a
#: Wander-v0 dataset when no option is given.
WANDER_DEFAULTS = SkillDefaults(
    env_id=ENV_ID, source=__name__, obs_keys=WANDER_OBS_KEYS, lags=WANDER_LAGS,
    use_labels=WANDER_USE_LABELS, extractor=WANDER_EXTRACTOR,
    why="chosen on validation arenas 100-111 and styles 20-29, docs/wander_skill.md",
    labels=("cruise", "back", "turn"))
#: The same as ``sfm-skills extract`` options.
WANDER_EXTRACT_ARGS = WANDER_DEFAULTS.cli_args()
#: The demonstration: ``sfm-record sfm_envs/Wander-v0 --task wander --device scripted
#: --stochastic --seed 500 --episodes 1 --max-episode-steps 6000`` (one 5-min episode).
DEMO_SEED = 500
DEMO_EPISODES = 1
DEMO_STEPS = 6000
ControllerFactory = Callable[[gym.Env], Any]


def skill_defaults(env_kwargs: dict[str, Any]) -> SkillDefaults:
    """The extraction defaults for a Wander-v0 dataset: the recipe, its front sector on the
    recorded ring (``n_rays``)."""
    n_rays = int(env_kwargs.get("n_rays", 16))
    if n_rays == 16:
        return WANDER_DEFAULTS
    return replace(WANDER_DEFAULTS, extractor=_extractor(n_rays))


def make_training_env(n_envs: int, episode_steps: int, seed: int, subprocess: bool = True
                      ) -> Any:
    """``n_envs`` Wander-v0 workers for SB3 (``make_vec_env``; ``SubprocVecEnv`` when
    ``subprocess``, else ``DummyVecEnv``), episodes of ``episode_steps`` steps, a new seeded
    arena at every reset."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    # "module:id" makes each worker import sfm_envs (registration) whatever its start method
    return make_vec_env(f"sfm_envs:{ENV_ID}", n_envs=n_envs, seed=seed,
                        vec_env_cls=SubprocVecEnv if subprocess else DummyVecEnv,
                        env_kwargs={"max_episode_steps": episode_steps})


def steps_for_minutes(minutes: float, dt: float = 0.05) -> int:
    """Number of ``dt``-s steps in ``minutes`` simulated minutes."""
    return int(round(minutes * 60.0 / dt))


def run_arena(make: ControllerFactory, arena: int, steps: int, *, deterministic: bool = True,
              keep_trajectory: bool = False, env_kwargs: dict[str, Any] | None = None
              ) -> tuple[EpisodeMetrics, dict[str, Any]]:
    """One episode of ``steps`` steps in arena ``arena`` (reset seed ``arena``).

    Returns the metrics and a dict with ``wall_s`` (wall-clock seconds of the loop) and, when
    ``keep_trajectory``, ``xy (steps, 2)`` m, ``stalled (steps,)`` and ``bump (steps,)`` bool.
    The controller is reset between episodes through ``episode_start`` on the first step.
    """
    env = gym.make(ENV_ID, arena_seed=int(arena), max_episode_steps=int(steps),
                   **(env_kwargs or {}))
    try:
        ctrl = make(env)
        obs, _ = env.reset(seed=int(arena))
        rec = EpisodeRecorder(env.unwrapped.dt)
        bumps: list[bool] = []
        state = None
        start = np.ones(1, dtype=bool)
        t0 = time.perf_counter()
        for _ in range(int(steps)):
            action, state = ctrl.predict(obs, state=state, episode_start=start,
                                         deterministic=deterministic)
            start = np.zeros(1, dtype=bool)
            obs, _, terminated, truncated, info = env.step(np.asarray(action).reshape(2))
            rec.record(info)
            bumps.append(bool(info["bump"]))
            if terminated or truncated:
                break
        extra: dict[str, Any] = {"wall_s": time.perf_counter() - t0}
        if keep_trajectory:
            extra.update(xy=np.array(rec.xy), stalled=np.array(rec.stalled),
                         bump=np.array(bumps))
        return rec.metrics(), extra
    finally:
        env.close()


def evaluate(make: ControllerFactory, arenas: Sequence[int], steps: int, *,
             deterministic: bool = True, workers: int = 1, ray: str | None = None
             ) -> tuple[dict[str, float], list[EpisodeMetrics], float]:
    """:func:`run_arena` in each of ``arenas``: the :func:`summarize` dict, the episodes (in the
    order of ``arenas``) and the total wall-clock seconds of the episodes.

    ``workers`` > 1 runs the arenas on that many local processes, ``ray`` (an address, or
    ``"local"``) as Ray tasks (:func:`sfm_envs.parallel.run_tasks`); ``make`` must then be
    picklable (a module-level function, a ``functools.partial``, a library's bound
    ``policy``). Each arena is determined by its seed: the figures do not depend on either."""
    from functools import partial

    from sfm_envs.parallel import run_tasks

    runs = run_tasks(partial(_arena, make, steps, deterministic), list(arenas),
                     workers=workers, ray=ray)
    episodes = [m for m, _ in runs]
    return summarize(episodes), episodes, float(sum(extra["wall_s"] for _, extra in runs))


def _arena(make: ControllerFactory, steps: int, deterministic: bool, arena: int
           ) -> tuple[EpisodeMetrics, dict[str, Any]]:
    """:func:`run_arena` with the arena last (a task of :func:`evaluate`)."""
    return run_arena(make, arena, steps, deterministic=deterministic)


class LibraryFeatures:
    """The features ``φ_t (d_f,)`` a :class:`primordial.PrimitiveLibrary` acts on, online: the
    library policy's own :meth:`primordial.policy.LibraryPolicy.features` (hinges, delays,
    traces, reset at ``episode_start``), so a baseline (behaviour cloning) sees exactly what the
    skill's primitives and gate see.
    """

    def __init__(self, library: Any) -> None:
        self._policy = library.policy()

    def __call__(self, obs: dict[str, np.ndarray], episode_start: bool) -> np.ndarray:
        phi, _ = self._policy.features(obs, np.array([bool(episode_start)]))
        return phi[0]


class FeaturePolicy:
    """SB3-style controller: a model acting on :class:`LibraryFeatures` of the observations
    (e.g. a behaviour-cloned network with ``predict(Φ (1, d_f)) -> (A (1, d_a), None)``),
    clipped to ``[-1, 1]`` (Wander-v0's action box)."""

    def __init__(self, model: Any, features: LibraryFeatures) -> None:
        self.model = model
        self.features = features

    def predict(self, obs: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        start = bool(np.any(episode_start)) if episode_start is not None else False
        phi = self.features(obs, start)
        a, _ = self.model.predict(phi[None, :], deterministic=deterministic)
        return np.clip(np.asarray(a, dtype=np.float64).reshape(-1), -1.0, 1.0), None


def demonstration_features(sequences: Sequence[Any], library: Any
                           ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``[Φ_i (T_i, d_f)]`` (the ``library``'s features, offline) and ``[A_i (T_i, d_a)]`` of
    recorded ``SkillSequence`` episodes (``sfm_toolkit.skills.load_demonstrations`` with every
    key of ``library.input_keys``)."""
    F, A = [], []
    for sq in sequences:
        F.append(library.features({k: sq.sensors[:, sq.sensor_slices[k]]
                                   for k in library.input_keys}))
        A.append(np.asarray(sq.actions, dtype=np.float64))
    return F, A


def replay_report(library: Any, episodes: int = 10, seed: int = 1000,
                  env_kwargs: dict[str, Any] | None = None, render_mode: str | None = None,
                  video: Any = None) -> str:
    """``sfm-skills replay sfm_envs/Wander-v0 skills.json``: the library's gate policy in arenas
    ``seed, seed + 1, ...`` (arena seed = reset seed), 5 simulated minutes each unless
    ``env_kwargs["max_episode_steps"]`` says otherwise; the Wander metrics per episode and
    pooled, and the share of steps each primitive acted (``video``: not for Wander-v0)."""
    from primordial import PrimitiveLibrary

    if video is not None:
        raise ValueError("the Wander-v0 replay writes no video; drop --video (or --render "
                         "human to watch it).")
    lib = PrimitiveLibrary.load(library) if not isinstance(library, PrimitiveLibrary) \
        else library
    if int(episodes) < 1:
        raise ValueError(f"episodes={episodes}: replay at least 1 episode.")
    kwargs = dict(env_kwargs or {})
    steps = int(kwargs.pop("max_episode_steps", steps_for_minutes(5.0)))
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    names = list(lib.metadata.get("primitive_labels") or [f"primitive {k}" for k in
                                                          range(len(lib))])
    used = np.zeros(len(lib))
    policies: list[Any] = []

    class _Counting:
        def __init__(self, env: gym.Env) -> None:
            self.policy = lib.policy(env)

        def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                    deterministic: bool = True) -> tuple[np.ndarray, None]:
            out = self.policy.predict(obs, state, episode_start, deterministic)
            used[self.policy.last_primitive] += 1
            return out

    lines, eps = [], []
    for k in range(int(seed), int(seed) + int(episodes)):
        m, _ = run_arena(lambda env: policies.append(_Counting(env)) or policies[-1], k, steps,
                         env_kwargs=kwargs)
        eps.append(m)
        lines.append(f"  arena {k}: coverage {m.coverage:.3f}, {m.collisions} collisions, "
                     f"stalled {100 * m.stalled_fraction:.1f} %, stuck "
                     f"{100 * m.stuck_fraction:.1f} %, {m.n_jams} jams "
                     f"({m.n_unescaped} not escaped)")
    s = summarize(eps)
    head = (f"{len(eps)} arena(s) x {steps * 0.05 / 60:g} min: coverage {s['coverage']:.3f}, "
            f"collisions/min {s['collisions_per_minute']:.2f}, stalled "
            f"{100 * s['stalled_fraction']:.1f} %, stuck {100 * s['stuck_fraction']:.1f} %, "
            f"escape median {s['escape_median']:.1f} s")
    share = ", ".join(f"{n} {100 * u / max(used.sum(), 1):.0f} %" for n, u in
                      zip(names, used, strict=True))
    return "\n".join([head, f"steps acted by each primitive: {share}", *lines])
