"""Gamepad teleoperation through pygame (an optional extra: ``pip install pygame``).

pygame is imported only when a :class:`GamepadDevice` is created, so nothing else needs it. The
mapping is pure (:class:`GamepadMapper`): stick axes in [-1, 1] (pygame's convention: x right,
y *down*), a dead zone, then ``action = clip(mix @ command, -1, 1)``; it is tested without a
joystick.

Layouts (SDL's standard controller order: axis 0/1 left stick x/y, 3/4 right stick x/y on most
pads; override ``axes`` if yours differs)
    ``PumaWrist-v0`` (twist): left stick up/left = tool +x/+y, right stick up/down = tool +-z,
    right stick x = yaw; rotations about x and y are not on the sticks (use the keyboard).
    ``Wander-v0``: left stick up = forward, left stick x = turn.
    Otherwise: axis ``k`` drives action entry ``k``.
Button 0 ends the episode (kept, marked truncated).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["GamepadLayout", "GamepadMapper", "GamepadDevice", "layout_for"]


@dataclass(frozen=True)
class GamepadLayout:
    """``axes[i] = (gamepad axis, sign)`` feeds command ``i``; ``mix (action_dim, n_commands)``."""

    name: str
    axes: tuple[tuple[int, float], ...]
    mix: np.ndarray
    deadzone: float = 0.1
    end_button: int = 0


def layout_for(env: gym.Env) -> GamepadLayout:
    """The layout of ``env`` (module docstring)."""
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"gamepad control needs a 1-D Box action space; got {space}.")
    dim = int(space.shape[0])
    base = env.unwrapped
    spec_id = getattr(getattr(env, "spec", None), "id", None) or type(base).__name__
    if "PumaWrist" in spec_id and getattr(base, "control", "twist") == "twist" and dim == 6:
        mix = np.zeros((6, 4))
        mix[0, 0] = mix[1, 1] = mix[2, 2] = mix[5, 3] = 1.0
        return GamepadLayout("PumaWrist-v0, TCP twist",
                             ((1, -0.5), (0, -0.5), (4, -0.5), (3, -0.5)), mix)
    if "Wander" in spec_id and dim == 2:
        return GamepadLayout("Wander-v0, wheel speeds", ((1, -0.6), (0, -0.6)),
                             np.array([[1.0, -1.0], [1.0, 1.0]]))
    return GamepadLayout(spec_id, tuple((k, 1.0) for k in range(dim)), np.eye(dim))


class GamepadMapper:
    """Pure stick-to-action logic: dead zone, signs and gains, mixing, clipping."""

    def __init__(self, layout: GamepadLayout, low: np.ndarray | None = None,
                 high: np.ndarray | None = None) -> None:
        self.layout = layout
        dim = layout.mix.shape[0]
        self.low = -np.ones(dim) if low is None else np.asarray(low, dtype=float)
        self.high = np.ones(dim) if high is None else np.asarray(high, dtype=float)
        self.end_episode = False

    def reset(self) -> None:
        """A new episode."""
        self.end_episode = False

    def update(self, axes: Sequence[float], buttons: Sequence[int] = ()) -> np.ndarray:
        """The action ``(action_dim,)`` float32 for axis values in [-1, 1] and button states."""
        lay = self.layout
        u = np.zeros(len(lay.axes))
        for i, (axis, sign) in enumerate(lay.axes):
            v = float(axes[axis]) if axis < len(axes) else 0.0
            if abs(v) < lay.deadzone:
                v = 0.0
            else:  # rescale so the output is continuous at the dead zone's edge
                v = np.sign(v) * (abs(v) - lay.deadzone) / (1.0 - lay.deadzone)
            u[i] = sign * v
        if lay.end_button < len(buttons) and buttons[lay.end_button]:
            self.end_episode = True
        return np.clip(lay.mix @ u, self.low, self.high).astype(np.float32)


class GamepadDevice:
    """The first joystick pygame finds, mapped by :func:`layout_for` (needs pygame)."""

    name = "gamepad"
    label = "gamepad"

    def __init__(self, env: gym.Env, layout: GamepadLayout | None = None,
                 joystick_index: int = 0) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on the installation
            raise ImportError(
                "the gamepad device needs pygame, an optional extra: pip install pygame "
                "(or use --device keyboard / scripted)."
            ) from exc
        self._pygame = pygame
        pygame.init()
        pygame.joystick.init()
        if pygame.joystick.get_count() <= joystick_index:
            raise RuntimeError(
                f"no gamepad number {joystick_index}: pygame sees "
                f"{pygame.joystick.get_count()} joystick(s). Plug one in or use --device keyboard."
            )
        self._joystick = pygame.joystick.Joystick(joystick_index)
        self._joystick.init()
        self.layout = layout if layout is not None else layout_for(env)
        space = env.action_space
        self.mapper = GamepadMapper(self.layout, space.low, space.high)
        print(f"Gamepad {self._joystick.get_name()!r}: layout {self.layout.name}", flush=True)

    @property
    def end_episode(self) -> bool:
        """Whether the end button was pressed during this episode."""
        return self.mapper.end_episode

    def reset(self) -> None:
        """A new episode."""
        self.mapper.reset()

    def action(self, obs: Any) -> np.ndarray:
        """Poll the pad and map its sticks (``obs`` is not used)."""
        self._pygame.event.pump()
        js = self._joystick
        axes = [js.get_axis(i) for i in range(js.get_numaxes())]
        buttons = [js.get_button(i) for i in range(js.get_numbuttons())]
        return self.mapper.update(axes, buttons)

    def close(self) -> None:
        """Release the joystick."""
        self._joystick.quit()
