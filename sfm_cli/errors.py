"""The one error convention of the ``sfm-*`` commands: bad input is one line on stderr, exit 2."""

from __future__ import annotations

import sys
from collections.abc import Callable


def run_reporting_errors(prog: str, command: Callable[[], int | None]) -> int:
    """Run ``command`` and return its exit code (``None`` is 0).

    Bad input ends as ``"<prog>: error: <message>"`` on one line of stderr and exit code 2: a
    ``ValueError`` (the CLI's own errors and every error of ``calibration`` and ``primordial``
    derive from it), a missing or malformed dataset (``DatasetError``) or an unreadable or
    unwritable file (``OSError``).
    """
    from sfm_envs.recording import DatasetError

    try:
        code = command()
    except (ValueError, DatasetError, OSError) as exc:
        message = " ".join(str(exc).split())
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2
    return 0 if code is None else int(code)
