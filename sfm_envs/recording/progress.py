"""Progress of a recording or replay: a tqdm bar on a terminal, one line per episode otherwise.

A bar redrawn into a log file (``make demo > log``) is ~100 kB of carriage returns; a log gets
one plain line per finished episode instead.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


def is_tty(file: Any) -> bool:
    """Whether ``file`` is an open terminal."""
    try:
        return bool(file.isatty())
    except (AttributeError, ValueError, OSError):  # no isatty, or closed
        return False


class LineProgress:
    """The tqdm calls the recorder makes, printing one line per :meth:`update`."""

    def __init__(self, total: int, desc: str, unit: str, file: TextIO) -> None:
        self.total, self.desc, self.unit, self.file = int(total), desc, unit, file
        self.n = 0
        self.postfix: dict[str, Any] = {}
        self._t0 = time.perf_counter()

    def set_postfix(self, refresh: bool = True, **kwargs: Any) -> None:
        """Remember ``key=value`` figures for the next line."""
        self.postfix.update(kwargs)

    def refresh(self) -> None:
        """Nothing to redraw in a log."""

    def update(self, n: int = 1) -> None:
        """``n`` more units done: print one line."""
        self.n += int(n)
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        print(f"{self.desc}: {self.unit} {self.n}/{self.total} done{extra}, "
              f"{time.perf_counter() - self._t0:.1f} s", file=self.file, flush=True)

    def close(self) -> None:
        """Nothing to close."""


def progress(total: int, enabled: bool, desc: str, unit: str = "episode",
             file: TextIO | None = None) -> Any:
    """A progress reporter on ``file`` (default stderr), or ``None`` if not ``enabled``."""
    if not enabled:
        return None
    file = sys.stderr if file is None else file
    if not is_tty(file):
        return LineProgress(total, desc, unit, file)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=file, dynamic_ncols=True)
