"""The :class:`Device` protocol, scripted operators as devices, and real-time pacing.

A device turns the current observation into an action: ``device.action(obs) -> action``. That
one method is the whole protocol, so adding a device is one class. The recorder also uses, when
present:

``reset()``
    Called at the start of every episode (forget the previous one).
``label``
    ``str``: the operator's current primitive (e.g. ``"cruise"``, ``"back"``, ``"turn"`` for the
    wandering teacher), read right after :meth:`Device.action`; it is stored in ``info["label"]``
    of the step that action produced. Devices without a notion of primitives leave it constant.
``end_episode``
    ``bool``: the operator asks to end the episode now (a human pressing a key). The episode is
    then kept as *truncated*.
``close()``
    Release the device (a window, a joystick).
"""

from __future__ import annotations

import time
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

__all__ = ["Device", "ScriptedDevice", "RealtimePacer", "control_period"]


@runtime_checkable
class Device(Protocol):
    """Anything that maps an observation to an action of the environment's action space."""

    def action(self, obs: Any) -> np.ndarray:
        """The action for observation ``obs`` (the environment's observation, unbatched)."""
        ...


class ScriptedDevice:
    """A scripted operator (``predict(obs, deterministic=...)``) used as a device.

    Parameters
    ----------
    env:
        The environment the operator drives (wrapped or not).
    task:
        The operator's task for ``sfm_envs.operators.make_operator``; ``None`` uses the
        environment's own ``task`` attribute (``"wander"`` for ``Wander-v0``).
    seed:
        Seeds the operator's own generator (its wander, delays drawn, noise).
    deterministic:
        Passed to ``predict``; ``False`` adds the operator's white command noise.
    operator:
        An already built operator to wrap instead of calling ``make_operator``.
    """

    name = "scripted"

    def __init__(
        self,
        env: gym.Env,
        task: str | None = None,
        seed: int | None = 0,
        deterministic: bool = True,
        operator: Any = None,
    ) -> None:
        if operator is None:
            from sfm_envs.operators import make_operator

            operator = make_operator(env, task, seed=seed)
        if not callable(getattr(operator, "predict", None)):
            raise TypeError(f"operator {operator!r} has no predict(obs) method.")
        self.operator = operator
        self.deterministic = bool(deterministic)
        self.task = task if task is not None else getattr(env.unwrapped, "task", None)
        self.end_episode = False

    def reset(self) -> None:
        """Reset the operator for a new episode."""
        reset = getattr(self.operator, "reset", None)
        if callable(reset):
            reset()

    def action(self, obs: Any) -> np.ndarray:
        """The operator's action for ``obs`` (its ``predict`` with ``deterministic``)."""
        act, _ = self.operator.predict(obs, deterministic=self.deterministic)
        return act

    @property
    def label(self) -> str:
        """The operator's current primitive: its ``mode`` if it has one, else its ``label``."""
        mode = getattr(self.operator, "mode", None)
        if isinstance(mode, str):
            return mode
        label = getattr(self.operator, "label", None)
        return str(label) if label is not None else str(self.task or "")


def control_period(env: gym.Env) -> float:
    """Seconds of simulated time per environment step.

    From the environment's ``sim.control_dt`` when it has one, else ``1 / metadata["render_fps"]``.
    """
    base = env.unwrapped
    sim = getattr(base, "sim", None)
    dt = getattr(sim, "control_dt", None)
    if dt is None:
        fps = base.metadata.get("render_fps")
        if not fps:
            raise ValueError(
                f"{base!r} has neither sim.control_dt nor metadata['render_fps']; cannot pace "
                "it in real time."
            )
        dt = 1.0 / float(fps)
    return float(dt)


class RealtimePacer:
    """Sleeps so that successive :meth:`wait` calls are ``period`` seconds apart (wall clock).

    A human operator needs the simulation at real speed; scripted recording runs unpaced. If a
    step takes longer than ``period`` the pacer does not try to catch up by skipping sleeps for
    ever: it re-anchors after falling more than one period behind (``late_steps`` counts them).
    """

    def __init__(self, period: float) -> None:
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period={period!r} s must be positive and finite.")
        self.period = float(period)
        self._next: float | None = None
        self.late_steps = 0

    def reset(self) -> None:
        """Start a new run of ticks from now."""
        self._next = None

    def wait(self) -> None:
        """Block until the next tick."""
        now = time.perf_counter()
        if self._next is None:
            self._next = now + self.period
            return
        delay = self._next - now
        if delay > 0:
            time.sleep(delay)
            self._next += self.period
        else:
            if -delay > self.period:
                self.late_steps += 1
                self._next = now + self.period
            else:
                self._next += self.period
