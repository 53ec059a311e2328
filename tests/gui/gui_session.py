"""GUI test helpers: wait on a condition; a command on an X display with a terminal; the
keyboard recorder with each action it takes reported on stdout."""

from __future__ import annotations

import fcntl
import os
import pty
import struct
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

ACTION_TAG = b"gui-test action:"
# ``sfm-record`` (the console script calls record_main, as here), with KeyboardDevice.action
# wrapped to print each action it returns before the recorder steps with it. Device, GUI and
# recorder are the real ones; the print only lets the harness see on which step PyBullet
# reported a key down or up (nothing else tells while the recorder runs).
SPY = f"""
import sys
from sfm_envs.recording.cli import record_main
from sfm_envs.teleop.keyboard import KeyboardDevice

_action = KeyboardDevice.action


def action(self, obs):
    a = _action(self, obs)
    print({ACTION_TAG.decode()!r}, *(repr(float(v)) for v in a), flush=True)
    return a


KeyboardDevice.action = action
sys.argv[0] = "sfm-record"
sys.exit(record_main())
"""


def spied_record(args: Sequence[str]) -> list[str]:
    """The command line of ``sfm-record *args`` with the keyboard's actions on stdout."""
    return [sys.executable, "-c", SPY, *args]


def wait_for(condition: Callable[[], object], timeout: float, what: str,
             proc: subprocess.Popen | None = None, log: Callable[[], str] | None = None) -> object:
    """Poll ``condition`` until it is truthy; fail naming ``what`` (and the output) on timeout.

    Fails at once if ``proc`` exited meanwhile.
    """
    t0 = time.monotonic()
    while True:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the process exited (code {proc.returncode}) while waiting for {what}:\n"
                        + (log() if log else ""))
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"timed out after {timeout} s waiting for {what}:\n"
                        + (log() if log else ""))
        time.sleep(0.05)


def free_display() -> int:
    for n in range(120, 400):
        if not (Path(f"/tmp/.X{n}-lock").exists() or Path(f"/tmp/.X11-unix/X{n}").exists()):
            return n
    raise RuntimeError("no free X display number between :120 and :399.")


class GuiProcess:
    """A command run on ``display`` with its stderr on a pseudo-terminal, as in a person's shell
    (the recorder draws its progress bar there).

    Lines of stdout that start with :data:`ACTION_TAG` (see :data:`SPY`) are kept apart, as
    the actions the keyboard device returned, in order: with one episode, entry ``k`` is the
    action of its step ``k``.
    """

    def __init__(self, cmd: Sequence[str], display: str) -> None:
        self.display = display
        master, slave = pty.openpty()
        # a terminal 200 columns wide: tqdm draws nothing on a 0 x 0 one (openpty's default)
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 200, 0, 0))
        env = dict(os.environ, DISPLAY=display)
        self.proc = subprocess.Popen(list(cmd), stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=slave, env=env)
        os.close(slave)
        self._master = master
        self._out: list[bytes] = []
        self._err: list[bytes] = []
        self._actions: list[list[float]] = []
        self._threads = [threading.Thread(target=self._read_pty, daemon=True),
                         threading.Thread(target=self._read_stdout, daemon=True)]
        for t in self._threads:
            t.start()

    def _read_pty(self) -> None:
        while True:
            try:
                chunk = os.read(self._master, 4096)
            except OSError:  # EIO: the child closed the terminal
                return
            if not chunk:
                return
            self._err.append(chunk)

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in iter(self.proc.stdout.readline, b""):
            if line.startswith(ACTION_TAG):
                self._actions.append([float(v) for v in line[len(ACTION_TAG):].split()])
            else:
                self._out.append(line)

    @property
    def stdout(self) -> str:
        return b"".join(self._out).decode(errors="replace")

    @property
    def stderr(self) -> str:
        return b"".join(self._err).decode(errors="replace")

    def log(self) -> str:
        return (f"--- {len(self._actions)} actions seen ---\n--- stdout ---\n"
                f"{self.stdout[-4000:]}\n--- stderr ---\n{self.stderr[-4000:]}")

    def actions(self) -> np.ndarray:
        """The actions the keyboard device returned so far, ``(steps, action_dim)`` float32."""
        rows = list(self._actions)  # a snapshot: the reader thread appends
        return np.array(rows, dtype=np.float32).reshape(len(rows), len(rows[0]) if rows else 0)

    def xdotool(self, *args: str) -> str:
        out = subprocess.run(["xdotool", *args], env=dict(os.environ, DISPLAY=self.display),
                             capture_output=True, text=True, timeout=30)
        if out.returncode != 0:
            pytest.fail(f"xdotool {' '.join(args)} failed: {out.stderr}\n{self.log()}")
        return out.stdout

    def windows(self, name: str) -> list[str]:
        """Ids of the windows whose title contains ``name`` (empty while there are none)."""
        out = subprocess.run(["xdotool", "search", "--name", name],
                             env=dict(os.environ, DISPLAY=self.display), capture_output=True,
                             text=True, timeout=30)
        return out.stdout.split()

    def wait(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"the process did not end within {timeout} s:\n{self.log()}")
        for t in self._threads:
            t.join(timeout=5)
        return rc

    def kill(self) -> None:
        """Stop the process if it still runs (a failed test must not leave a window open)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
