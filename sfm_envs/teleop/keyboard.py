"""Keyboard teleoperation in the PyBullet GUI (``getKeyboardEvents``), with a key map per env.

The mapping is pure: :class:`KeyMapper` turns a ``{key code: state}`` dictionary (PyBullet's
``getKeyboardEvents`` format, states ``KEY_IS_DOWN`` = 1, ``KEY_WAS_TRIGGERED`` = 2,
``KEY_WAS_RELEASED`` = 4, OR-ed) into an action, so it is unit-tested with injected events; only
:class:`KeyboardDevice` reads the GUI.

Model: held keys give a *command* ``u`` (one entry per command axis, each ``-1, 0`` or ``+1``);
the action is ``clip(M @ c, -1, 1)`` with a mixing matrix ``M`` (identity except for the
differential drive, where ``u = (forward, turn)`` and ``M`` gives the two wheels). On a *rate*
axis (speeds, forces) ``c = gain * u`` while the key is held and 0 when released; on a *target*
axis (an absolute set-point such as a wrist angle) the key moves the set-point,
``c <- clip(c + TARGET_RATE * gain * u, -1, 1)`` per step, and it stays when released (reset to
0 at each episode). ``gain`` is a fraction of the full-scale action, changed with ``+``/``-``
(by a factor 1.25, within ``[0.05, 1]``). Space held: all zero (rate axes; targets hold).
Enter: end the episode (kept, marked truncated).

Key maps (:func:`keymap_for`)
    ``PumaWrist-v0`` (twist control): the TCP twist in the tool frame, ``w/s`` +-x, ``a/d`` +-y,
    ``r/f`` +-z (the tool's +z points away from the flange: down at the home pose, into a
    table), ``i/k`` +-roll (about x), ``j/l`` +-pitch (about y), ``u/o`` +-yaw (about z).
    ``Wander-v0``: arrow keys (or ``w/s/a/d``), forward/back and turn left/right; both wheels get
    ``forward -+ turn``.
    ``FingerPress-v0``: ``w/s`` press / pull (rate: force while held), ``a/d`` and ``r/f`` move
    the press direction's azimuth and elevation, ``i/k`` ``j/l`` finger a's wrist yaw/pitch,
    ``u/o`` ``y/h`` finger b's (targets).
    Any other Box action space (e.g. joint-velocity control, or an environment added later):
    axis ``k`` is ``+`` on the k-th key of ``1234567890`` and ``-`` on the k-th key of
    ``qwertyuiop`` (at most 10 axes).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

import gymnasium as gym
import numpy as np

__all__ = [
    "KEY_IS_DOWN", "KEY_WAS_TRIGGERED", "KEY_WAS_RELEASED", "KeyBinding", "KeyMap", "KeyMapper",
    "KeyboardDevice", "keymap_for", "twist_keymap", "drive_keymap", "finger_keymap",
    "generic_keymap", "TARGET_RATE",
]

# PyBullet's key states and special key codes (values of pybullet.KEY_* / B3G_*; kept here so
# the pure mapping does not need a physics client)
KEY_IS_DOWN = 1
KEY_WAS_TRIGGERED = 2
KEY_WAS_RELEASED = 4
B3G_LEFT_ARROW = 65295
B3G_RIGHT_ARROW = 65296
B3G_UP_ARROW = 65297
B3G_DOWN_ARROW = 65298
B3G_RETURN = 65309
SPACE = ord(" ")
PLUS_KEYS = (ord("+"), ord("="))
MINUS_KEYS = (ord("-"),)
GAIN_STEP = 1.25
GAIN_MIN, GAIN_MAX = 0.05, 1.0
TARGET_RATE = 0.04  # target axes: fraction of full scale per step at gain 1
_SPECIAL_NAMES = {B3G_LEFT_ARROW: "Left", B3G_RIGHT_ARROW: "Right", B3G_UP_ARROW: "Up",
                  B3G_DOWN_ARROW: "Down", B3G_RETURN: "Enter", SPACE: "Space"}


def key_name(code: int) -> str:
    """A printable name of a PyBullet key code."""
    return _SPECIAL_NAMES.get(code, chr(code) if 32 < code < 127 else f"<{code}>")


@dataclass(frozen=True)
class KeyBinding:
    """Holding any of ``keys`` adds ``sign`` (+1 or -1) to command axis ``axis``."""

    keys: tuple[int, ...]
    axis: int
    sign: float
    meaning: str = ""


@dataclass(frozen=True)
class KeyMap:
    """Key bindings of one environment.

    ``mix (action_dim, n_commands)`` maps the command to the action; ``gain`` is the
    initial fraction of full scale; ``targets`` lists the command axes that are set-points
    (module docstring), the others are rates.
    """

    name: str
    bindings: tuple[KeyBinding, ...]
    mix: np.ndarray
    gain: float = 0.5
    notes: tuple[str, ...] = field(default_factory=tuple)
    targets: tuple[int, ...] = ()

    @property
    def n_commands(self) -> int:
        """Number of command axes (columns of ``mix``)."""
        return int(self.mix.shape[1])

    @property
    def action_dim(self) -> int:
        """Number of action entries (rows of ``mix``)."""
        return int(self.mix.shape[0])

    def describe(self) -> str:
        """The key map as text, printed when a keyboard device starts."""
        lines = [f"Keyboard key map: {self.name}"]
        for b in self.bindings:
            keys = "/".join(key_name(k) for k in b.keys)
            lines.append(f"  {keys:<12} {b.meaning}")
        lines.append(f"  {'+ / -':<12} speed x{GAIN_STEP} / x1/{GAIN_STEP} "
                     f"(now {self.gain:.2f} of full scale)")
        lines.append(f"  {'Space':<12} hold: stop (zero action)")
        lines.append(f"  {'Enter':<12} end the episode (kept, marked truncated)")
        lines.extend(f"  {n}" for n in self.notes)
        return "\n".join(lines)


def twist_keymap() -> KeyMap:
    """PumaWrist-v0 in twist control: TCP twist ``[v; omega]`` in the tool frame (6 axes)."""
    pairs = [("w", "s", "x"), ("a", "d", "y"), ("r", "f", "z"),
             ("i", "k", "roll (about x)"), ("j", "l", "pitch (about y)"),
             ("u", "o", "yaw (about z)")]
    bindings = []
    for axis, (pos, neg, what) in enumerate(pairs):
        kind = "move" if axis < 3 else "rotate"
        bindings.append(KeyBinding((ord(pos),), axis, +1.0, f"{kind} +{what} (tool frame)"))
        bindings.append(KeyBinding((ord(neg),), axis, -1.0, f"{kind} -{what} (tool frame)"))
    return KeyMap("PumaWrist-v0, TCP twist", tuple(bindings), np.eye(6), gain=0.5,
                  notes=("tool +z points away from the flange (down at the home pose)",))


def drive_keymap() -> KeyMap:
    """Differential drive (Wander-v0): ``u = (forward, turn)``, wheels ``forward -+ turn``."""
    bindings = (
        KeyBinding((B3G_UP_ARROW, ord("w")), 0, +1.0, "forward"),
        KeyBinding((B3G_DOWN_ARROW, ord("s")), 0, -1.0, "backward"),
        KeyBinding((B3G_LEFT_ARROW, ord("a")), 1, +1.0, "turn left"),
        KeyBinding((B3G_RIGHT_ARROW, ord("d")), 1, -1.0, "turn right"),
    )
    mix = np.array([[1.0, -1.0], [1.0, 1.0]])  # left = v - w, right = v + w
    return KeyMap("Wander-v0, wheel speeds (left, right)", bindings, mix, gain=0.6)


def finger_keymap() -> KeyMap:
    """FingerPress-v0: ``[f, az, el, yaw_a, pitch_a, yaw_b, pitch_b]``; f a rate, the rest
    set-points."""
    pairs = [("w", "s", "press force (push / pull)"), ("a", "d", "press azimuth"),
             ("r", "f", "press elevation"), ("i", "k", "finger a wrist yaw"),
             ("j", "l", "finger a wrist pitch"), ("u", "o", "finger b wrist yaw"),
             ("y", "h", "finger b wrist pitch")]
    bindings = []
    for axis, (pos, neg, what) in enumerate(pairs):
        bindings.append(KeyBinding((ord(pos),), axis, +1.0, f"{what} +"))
        bindings.append(KeyBinding((ord(neg),), axis, -1.0, f"{what} -"))
    return KeyMap("FingerPress-v0, force and press direction", tuple(bindings), np.eye(7),
                  gain=0.5, targets=(1, 2, 3, 4, 5, 6),
                  notes=("force acts while its key is held; the angles stay where you leave "
                         "them",))


def generic_keymap(action_dim: int, name: str = "generic") -> KeyMap:
    """One key pair per action entry: ``1..0`` for +, ``q..p`` for - (at most 10 entries)."""
    if not 1 <= action_dim <= 10:
        raise ValueError(f"action_dim={action_dim}: the generic key map covers 1 to 10 axes.")
    plus, minus = "1234567890", "qwertyuiop"
    bindings = []
    for k in range(action_dim):
        bindings.append(KeyBinding((ord(plus[k]),), k, +1.0, f"action[{k}] +"))
        bindings.append(KeyBinding((ord(minus[k]),), k, -1.0, f"action[{k}] -"))
    return KeyMap(f"{name}, action entries", tuple(bindings), np.eye(action_dim), gain=0.5)


def keymap_for(env: gym.Env) -> KeyMap:
    """The key map of ``env`` (module docstring), chosen from its id and control mode."""
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"keyboard control needs a 1-D Box action space; got {space}.")
    dim = int(space.shape[0])
    base = env.unwrapped
    spec_id = getattr(getattr(env, "spec", None), "id", None) or type(base).__name__
    if "PumaWrist" in spec_id and getattr(base, "control", "twist") == "twist" and dim == 6:
        return twist_keymap()
    if "Wander" in spec_id and dim == 2:
        return drive_keymap()
    if "FingerPress" in spec_id and dim == 7:
        return finger_keymap()
    return generic_keymap(dim, name=spec_id)


class KeyMapper:
    """Pure key-events-to-action logic (module docstring).

    Parameters
    ----------
    keymap:
        The bindings.
    low, high:
        Action bounds ``(action_dim,)``; the action is clipped to them (default [-1, 1]).
    """

    def __init__(
        self,
        keymap: KeyMap,
        low: Sequence[float] | np.ndarray | None = None,
        high: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        self.keymap = keymap
        dim = keymap.action_dim
        self.low = -np.ones(dim) if low is None else np.asarray(low, dtype=float)
        self.high = np.ones(dim) if high is None else np.asarray(high, dtype=float)
        self.gain = float(keymap.gain)
        self.end_episode = False
        self._targets = np.zeros(keymap.n_commands, dtype=bool)
        self._targets[list(keymap.targets)] = True
        #: the command ``c`` of the last update (n_commands,)
        self.command = np.zeros(keymap.n_commands)
        self._down: set[int] = set()  # keys down at the last update (see _presses)

    def reset(self) -> None:
        """A new episode: clear the end request and the set-points (the gain is kept)."""
        self.end_episode = False
        self.command = np.zeros(self.keymap.n_commands)

    def _presses(self, events: Mapping[int, int]) -> set[int]:
        """Keys pressed since the last update, even when PyBullet lost the press flag.

        The GUI hands its key states over once per rendered frame and a newer state replaces
        the older one, so between two polls a tap can arrive as ``KEY_WAS_RELEASED`` alone (its
        ``KEY_WAS_TRIGGERED`` overwritten) and a press as ``KEY_IS_DOWN`` alone. Measured under
        Xvfb with 20 Hz polling: Enter came as 4 (released) and the episode did not end. So a
        press is ``KEY_WAS_TRIGGERED``, or any state of a key that was not down at the last poll;
        a key stays "down" while PyBullet reports it with ``KEY_IS_DOWN`` (it drops released
        keys from the next poll), and that survives :meth:`reset`, so an Enter released after
        the episode it ended does not end the next one.
        """
        pressed = {code for code, state in events.items()
                   if state & KEY_WAS_TRIGGERED
                   or (code not in self._down and state & (KEY_IS_DOWN | KEY_WAS_RELEASED))}
        self._down = {code for code, state in events.items() if state & KEY_IS_DOWN}
        return pressed

    def update(self, events: Mapping[int, int]) -> np.ndarray:
        """The action ``(action_dim,)`` float32 for one ``getKeyboardEvents()`` dictionary."""
        def down(code: int) -> bool:
            return bool(events.get(code, 0) & KEY_IS_DOWN)

        pressed = self._presses(events)

        def triggered(code: int) -> bool:
            return code in pressed

        if any(triggered(k) for k in PLUS_KEYS):
            self.gain = min(GAIN_MAX, self.gain * GAIN_STEP)
        if any(triggered(k) for k in MINUS_KEYS):
            self.gain = max(GAIN_MIN, self.gain / GAIN_STEP)
        if triggered(B3G_RETURN):
            self.end_episode = True
        u = np.zeros(self.keymap.n_commands)
        for b in self.keymap.bindings:
            if any(down(k) for k in b.keys):
                u[b.axis] += b.sign
        u = np.clip(u, -1.0, 1.0)  # two keys of one axis held: one unit (or cancel)
        rate = self.gain * u
        if down(SPACE):
            rate[:] = 0.0
        c = np.where(self._targets,
                     np.clip(self.command + TARGET_RATE * self.gain * u, -1.0, 1.0), rate)
        self.command = c
        action = np.clip(self.keymap.mix @ c, self.low, self.high)
        return action.astype(np.float32)


class KeyboardDevice:
    """Teleoperation with the keyboard of the PyBullet GUI.

    Parameters
    ----------
    env:
        The environment; unless ``events`` is given it must run the GUI
        (``render_mode="human"``) so that ``getKeyboardEvents`` has a window to read.
    keymap:
        Default :func:`keymap_for(env) <keymap_for>`.
    events:
        A callable returning the ``{key code: state}`` dictionary; default the GUI client's
        ``getKeyboardEvents``. Tests inject events here.
    print_keymap, stream:
        Print the key map on start (to ``stream``, default stdout).
    """

    name = "keyboard"
    label = "keyboard"

    def __init__(
        self,
        env: gym.Env,
        keymap: KeyMap | None = None,
        events: Callable[[], Mapping[int, int]] | None = None,
        print_keymap: bool = True,
        stream: TextIO | None = None,
    ) -> None:
        self.keymap = keymap if keymap is not None else keymap_for(env)
        space = env.action_space
        self.mapper = KeyMapper(self.keymap, space.low, space.high)
        if events is None:
            events = self._gui_events(env)
        self._events = events
        if print_keymap:
            print(self.keymap.describe(), file=stream or sys.stdout, flush=True)

    @staticmethod
    def _gui_events(env: gym.Env) -> Callable[[], Mapping[int, int]]:
        base = env.unwrapped
        sim = getattr(base, "sim", None)
        client = getattr(sim, "client", None)
        if client is None or not getattr(sim, "gui", False):
            raise ValueError(
                "the keyboard device reads keys from the PyBullet GUI: create the environment "
                "with render_mode='human' (sfm-record does this for --device keyboard)."
            )
        import pybullet

        # PyBullet's own single-key shortcuts (w: wireframe, s: shadows, ...) would fire too
        client.configureDebugVisualizer(pybullet.COV_ENABLE_KEYBOARD_SHORTCUTS, 0)
        return client.getKeyboardEvents

    @property
    def end_episode(self) -> bool:
        """Whether Enter was pressed during this episode."""
        return self.mapper.end_episode

    def reset(self) -> None:
        """A new episode."""
        self.mapper.reset()

    def action(self, obs: Any) -> np.ndarray:
        """Read the keys now and map them to an action (``obs`` is not used)."""
        return self.mapper.update(self._events())
