"""Scripted, human-like operators for every environment: ``make_operator(env, task)``.

Each operator has Stable-Baselines3's policy interface, ``predict(obs, state=None,
episode_start=None, deterministic=True) -> (action, state)``, so
``stable_baselines3.common.evaluation.evaluate_policy`` scores it like a trained agent. The
shared plumbing (reaction delay, Ornstein-Uhlenbeck wander, white noise when
``deterministic=False``, episode resets, seeding) is :class:`base.Operator`; one module per
environment holds its operators:

=========================  ==========  ===========================================================
environment                module      operators (``task``)
=========================  ==========  ===========================================================
``sfm_envs/PumaWrist-v0``  ``puma``    :class:`CalibrateOperator` (``calibrate``),
                                       :class:`DampingOperator` (``guarded_move``, ``accommodate``)
``sfm_envs/Wander-v0``     ``wander``  :class:`WanderTeacher` (``wander``); :class:`NaiveAvoider`
                                       (``make_naive_controller``, a baseline, not a task)
``sfm_envs/FingerPress-v0``  ``finger``  :class:`PressOperator` (``press``)
=========================  ==========  ===========================================================
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sfm_envs.operators.base import Operator
from sfm_envs.operators.finger import STRATA, PressOperator, make_press_operator
from sfm_envs.operators.puma import (
    ACCOMMODATE_KD,
    GUARDED_MOVE_KD,
    CalibrateOperator,
    DampingOperator,
    ScriptedOperator,
)
from sfm_envs.operators.wander import (
    NaiveAvoider,
    WanderStyle,
    WanderTeacher,
    make_naive_controller,
    make_wander_operator,
)

__all__ = ["make_operator", "Operator", "CalibrateOperator", "DampingOperator",
           "ScriptedOperator", "GUARDED_MOVE_KD", "ACCOMMODATE_KD", "WanderTeacher",
           "WanderStyle", "NaiveAvoider", "make_wander_operator", "make_naive_controller",
           "PressOperator", "make_press_operator", "STRATA"]


def make_operator(env: gym.Env, task: str | None = None, **kwargs: Any) -> Operator:
    """The scripted operator for ``task`` (default: the environment's own task).

    ``kwargs`` go to the operator class (``seed``, ``delay_steps``, gains, ...).
    """
    base = env.unwrapped
    task = getattr(base, "task", None) if task is None else task
    if task == "calibrate":
        return CalibrateOperator(env, **kwargs)
    if task in ("guarded_move", "accommodate"):
        return DampingOperator(env, task, **kwargs)
    if task == "wander":
        return make_wander_operator(env, **kwargs)
    if task == "press" or (task is None and type(base).__name__ == "FingerPressEnv"):
        return make_press_operator(env, **kwargs)
    raise ValueError(
        f"task={task!r}: no scripted operator; use 'calibrate', 'guarded_move', 'accommodate', "
        "'wander' or 'press'."
    )
