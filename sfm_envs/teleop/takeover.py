"""Taking over from a policy: the policy drives, an operator takes over to correct it.

Human-gated corrections (HG-DAgger, Kelly et al. 2019): a *policy* (anything with SB3's
``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``, e.g. a
``primordial`` library's gate policy, which the recorder is handed and never imports) proposes
an action at every step; an *operator* watches and takes over when it goes wrong. A takeover
device is an ordinary device (``action(obs)``) that also says who acted:

``actor``
    :data:`POLICY` or :data:`OPERATOR`, for the action just returned (the recorder stores it in
    ``info["actor"]`` of the step, :data:`ACTOR_KEY`);
``policy_action``
    the policy's proposed action for that step, whoever acted (``info["policy_action"]``,
    :data:`POLICY_ACTION_KEY`);
``takeovers``, ``operator_steps``, ``steps``
    counts over the device's life (handovers from policy to operator, steps each acted).

The policy is asked at every step (its own state, e.g. traces, follows the whole episode) and
so is the operator (a scripted teacher's dead reckoning, delay line and mode follow it too;
a person's keys are read). Who acts is decided per device:

:class:`ScriptedTakeover`
    the scripted teacher (``--device scripted``), by its own rules: it takes over when it would
    escape (its public ``mode`` is ``"back"`` or ``"turn"``: a stall, a bump or a jam it saw) or
    when a collision is imminent (the bumper, or the nearest range in the front +-45 degrees
    closer than ``take_distance``), and hands back once clear (its mode is ``"cruise"`` and the
    front +-45 degrees farther than ``clear_distance``, without a bump, for ``clear_steps``
    steps in a row). Wander-v0 only (ranges, bumper).
:class:`KeyboardTakeover`
    the keyboard (``--device keyboard``): the operator acts while a drive key (or Space: stop)
    is held down, the policy otherwise.
:class:`GamepadTakeover`
    the gamepad (``--device gamepad``): the operator acts while ``button`` (default 1; button 0
    ends the episode) is held.

:func:`make_takeover` builds the one for a device name. :func:`load_policy` resolves
``sfm-record --policy FILE`` through a loader given as ``"module:function"`` (the CLI's
``--policy-loader``; the toolkit's is ``sfm_toolkit.corrections:load_policy``), imported only
when asked for, so this package imports no learning code.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.envs.wander.rays import sector
from sfm_envs.teleop.base import ScriptedDevice
from sfm_envs.teleop.keyboard import KEY_IS_DOWN, SPACE, KeyboardDevice

__all__ = ["ACTOR_KEY", "POLICY_ACTION_KEY", "POLICY", "OPERATOR", "Takeover",
           "ScriptedTakeover", "KeyboardTakeover", "GamepadTakeover", "make_takeover",
           "load_policy", "DEFAULT_POLICY_LOADER"]

ACTOR_KEY = "actor"
POLICY_ACTION_KEY = "policy_action"
POLICY = "policy"
OPERATOR = "operator"
#: the toolkit's loader of ``sfm-record --policy skills.json`` (a primordial library)
DEFAULT_POLICY_LOADER = "sfm_toolkit.corrections:load_policy"

PolicySpec = Any  # an object with predict(), or a callable env -> such an object


def _build_policy(policy: PolicySpec, env: gym.Env) -> Any:
    if callable(getattr(policy, "predict", None)):
        return policy
    if callable(policy):
        policy = policy(env)
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"policy {policy!r} has no predict(obs, ..., deterministic) method.")
    return policy


class Takeover:
    """The policy drives; the operator device ``operator`` takes over while
    :meth:`operator_acts` says so (module docstring). Subclasses implement that rule.

    ``label`` is the operator's label at every step (a scripted teacher's mode: what it is
    doing, or would be doing had it the controls), so a recorded label means the same with or
    without a policy.
    """

    name = "takeover"

    def __init__(self, env: gym.Env, policy: PolicySpec, operator: Any) -> None:
        self.policy = _build_policy(policy, env)
        self.operator = operator
        space = env.action_space
        self._shape, self._dtype = space.shape, space.dtype
        self.actor = POLICY
        self.policy_action = np.zeros(self._shape, dtype=self._dtype)
        self.takeovers = self.operator_steps = self.steps = 0
        self._start = True

    def operator_acts(self, obs: Any) -> bool:
        """Whether the operator acts on ``obs`` (called after both were asked)."""
        raise NotImplementedError

    def reset(self) -> None:
        """A new episode: the policy restarts (``episode_start``), the operator resets, the
        policy has the controls."""
        self._start = True
        self.actor = POLICY
        reset = getattr(self.operator, "reset", None)
        if callable(reset):
            reset()

    def action(self, obs: Any) -> np.ndarray:
        """The operator's action if it takes over, else the policy's (both are computed)."""
        proposed, _ = self.policy.predict(obs, state=None,
                                          episode_start=np.array([self._start]),
                                          deterministic=True)
        self._start = False
        self.policy_action = np.asarray(proposed, dtype=self._dtype).reshape(self._shape)
        by_operator = np.asarray(self.operator.action(obs), dtype=self._dtype)
        takes = bool(self.operator_acts(obs))
        if takes and self.actor == POLICY:
            self.takeovers += 1
        self.actor = OPERATOR if takes else POLICY
        self.steps += 1
        self.operator_steps += int(takes)
        return by_operator.reshape(self._shape) if takes else self.policy_action.copy()

    @property
    def label(self) -> str:
        return str(getattr(self.operator, "label", "") or "")

    @property
    def end_episode(self) -> bool:
        return bool(getattr(self.operator, "end_episode", False))

    def close(self) -> None:
        for part in (self.operator, self.policy):
            close = getattr(part, "close", None)
            if callable(close):
                close()


class ScriptedTakeover(Takeover):
    """The scripted Wander-v0 teacher takes over by its own rules (module docstring).

    ``device`` is the teacher as a :class:`~sfm_envs.teleop.base.ScriptedDevice` (its operator
    has a public ``mode``); distances in m, ``clear_steps`` steps. The defaults: take over at
    0.3 m, well inside the teacher's own avoidance (``avoid_distance`` 0.4 m, where it steers
    harder the closer it gets), and hand back beyond 0.5 m, once it has stopped steering away.
    Taking over only at 0.1 m (the first default) taught the skill what to do once nearly
    touching, not how to keep away. Chosen on styles 20-29's demonstrations in validation
    arenas 100-105 (``docs/recording.md``): after two rounds, 0.1 / 0.3 m left 1.05
    collisions per minute (median) and no demonstration meeting every target, 0.25 / 0.4 m
    0.68 and none, 0.3 / 0.5 m 0.73 and two.
    """

    name = "takeover:scripted"
    ESCAPE_MODES = ("back", "turn")

    def __init__(self, env: gym.Env, policy: PolicySpec, device: ScriptedDevice,
                 take_distance: float = 0.3, clear_distance: float = 0.5,
                 clear_steps: int = 10) -> None:
        base = env.unwrapped
        if not hasattr(getattr(device, "operator", None), "mode") or \
                not hasattr(base, "n_rays"):
            raise ValueError("the scripted takeover needs the Wander-v0 teacher (an operator "
                             f"with a mode) on a Wander-v0 environment; got {base!r}.")
        super().__init__(env, policy, device)
        if not 0 < take_distance < clear_distance:
            raise ValueError(f"take_distance={take_distance} must be in (0, clear_distance="
                             f"{clear_distance}).")
        self._front = sector(int(base.n_rays), np.pi / 4)
        self._max_range = float(base.max_range)
        self.take_distance, self.clear_distance = float(take_distance), float(clear_distance)
        self.clear_steps = int(clear_steps)
        self._clear = 0

    @property
    def mode(self) -> str:
        """The teacher's mode now (``cruise``, ``back``, ``turn``)."""
        return str(self.operator.operator.mode)

    def front_distance(self, obs: Mapping[str, Any]) -> float:
        """The nearest range in the front +-45 degrees, m."""
        return float(np.asarray(obs["ranges"])[self._front].min()) * self._max_range

    def reset(self) -> None:
        super().reset()
        self._clear = 0

    def operator_acts(self, obs: Mapping[str, Any]) -> bool:
        bump = float(np.asarray(obs["bump"]).reshape(-1)[0]) > 0.5
        front = self.front_distance(obs)
        escaping = self.mode in self.ESCAPE_MODES
        if self.actor == POLICY:
            self._clear = 0
            return escaping or bump or front < self.take_distance
        clear = not escaping and not bump and front > self.clear_distance
        self._clear = self._clear + 1 if clear else 0
        return self._clear < self.clear_steps


class KeyboardTakeover(Takeover):
    """The keyboard takes over while a drive key (or Space) is held (module docstring).

    ``events`` as for :class:`~sfm_envs.teleop.keyboard.KeyboardDevice` (default: the GUI's).
    """

    name = "takeover:keyboard"

    def __init__(self, env: gym.Env, policy: PolicySpec,
                 events: Callable[[], Mapping[int, int]] | None = None, **kwargs: Any) -> None:
        source = events if events is not None else KeyboardDevice._gui_events(env)
        self._events: Mapping[int, int] = {}

        def read() -> Mapping[int, int]:
            self._events = dict(source())
            return self._events

        device = KeyboardDevice(env, events=read, **kwargs)
        super().__init__(env, policy, device)
        self.takeover_keys = frozenset(
            [k for b in device.keymap.bindings for k in b.keys] + [SPACE])

    def operator_acts(self, obs: Any) -> bool:
        return any(self._events.get(k, 0) & KEY_IS_DOWN for k in self.takeover_keys)


class GamepadTakeover(Takeover):
    """The gamepad takes over while ``button`` is held (module docstring; needs pygame).

    ``device``: a built :class:`~sfm_envs.teleop.gamepad.GamepadDevice` (default: the first
    joystick). The buttons are those its mapper was last given.
    """

    name = "takeover:gamepad"

    def __init__(self, env: gym.Env, policy: PolicySpec, device: Any = None,
                 button: int = 1) -> None:
        if device is None:
            from sfm_envs.teleop.gamepad import GamepadDevice

            device = GamepadDevice(env)
        if int(button) == device.layout.end_button:
            raise ValueError(f"button {button} ends the episode; take over with another one.")
        super().__init__(env, policy, device)
        self.button = int(button)
        self._buttons: Sequence[int] = ()
        update = device.mapper.update

        def seen(axes: Sequence[float], buttons: Sequence[int] = ()) -> np.ndarray:
            self._buttons = list(buttons)
            return update(axes, buttons)

        device.mapper.update = seen

    def operator_acts(self, obs: Any) -> bool:
        return self.button < len(self._buttons) and bool(self._buttons[self.button])


def make_takeover(device: str, env: gym.Env, policy: PolicySpec, task: str | None = None,
                  seed: int | None = 0, deterministic: bool = True, **kwargs: Any) -> Takeover:
    """The takeover device for ``device`` (``scripted``, ``keyboard``, ``gamepad``) with
    ``policy``; ``task``, ``seed`` and ``deterministic`` go to the scripted teacher, ``kwargs``
    to the takeover class."""
    if device == "scripted":
        teacher = ScriptedDevice(env, task=task, seed=seed, deterministic=deterministic)
        return ScriptedTakeover(env, policy, teacher, **kwargs)
    if device == "keyboard":
        return KeyboardTakeover(env, policy, **kwargs)
    if device == "gamepad":
        return GamepadTakeover(env, policy, **kwargs)
    raise ValueError(f"device={device!r}: taking over needs 'scripted', 'keyboard' or "
                     "'gamepad'.")


def load_policy(path: str, loader: str = DEFAULT_POLICY_LOADER) -> Callable[[gym.Env], Any]:
    """``env -> policy`` for ``sfm-record --policy PATH``: ``loader`` (``"module:function"``,
    ``function(path, env) -> policy``) imported now, called once the environment exists."""
    module, sep, attr = loader.partition(":")
    if not (module and sep and attr):
        raise ValueError(f"policy loader {loader!r}: give it as module:function.")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ImportError(f"cannot load the policy loader {loader!r} ({exc}); the library "
                          "loader is in the toolkit (sfm_toolkit.corrections).") from exc
    return lambda env: fn(path, env)
