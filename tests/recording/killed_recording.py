"""Run ``sfm-record`` in a subprocess and SIGKILL it once enough episodes are staged: the
harness of the crash-safety tests (plain and takeover recordings)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from sfm_envs.recording.journal import staging_root


def record_until_killed(argv: list[str], root: Path, k: int, log_path: Path,
                        timeout: float = 120.0, env: dict[str, str] | None = None
                        ) -> list[Path]:
    """Start ``argv`` (an ``sfm-record`` command writing under ``root``); SIGKILL it once ``k``
    episodes are staged by runs it started. Returns those runs' staging folders."""
    before = set(staging_root(root).glob("*")) if staging_root(root).exists() else set()
    log = open(log_path, "w+")  # noqa: SIM115 - read after the kill
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + timeout
        while True:
            runs = set(staging_root(root).glob("*")) - before if staging_root(root).exists() \
                else set()
            if sum(len(list(r.glob("episode_*.npz"))) for r in runs) >= k:
                break
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f"sfm-record ended (code {proc.returncode}) before {k} episodes "
                            f"were staged:\n{log.read()}")
            assert time.monotonic() < deadline, f"no {k} staged episodes within {timeout:g} s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    return sorted(runs)
