"""Provenance of a saved result (issue 21): which code, commit, machine and command made it.

A result that a README or ``docs/`` figure quotes carries ``provenance(depends_on)``:

``{"commit", "dirty", "date", "command", "smoke", "machine": {platform, python, cpu_model, cpus,
numpy, blas}, "depends_on": {path: hash of its code}}``

``depends_on`` lists the files (relative to the repository root; a folder stands for its
``*.py`` files) whose code the result measures. A file's hash is that of its code: for Python
its syntax tree without docstrings, so comments, docstrings and layout do not count. A result
is *stale* when one of those files no longer hashes to what was recorded (:func:`stale`). The
commit is recorded for the reader (``git show COMMIT``), not compared; outside a git checkout it
is empty.

Used by ``benchmarks/_results.py`` (``save_result``) and by ``demos/calibrate_wrist.py`` (its
``report.json``, the source of the README's Table 1). Standard library only (numpy and
threadpoolctl, when present, for the machine's description).
"""

from __future__ import annotations

import ast
import datetime as _dt
import hashlib
import os
import platform
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

#: the repository root (of a source checkout; the paths in ``depends_on`` are relative to it)
ROOT = Path(__file__).resolve().parents[1]
#: when this process imported the module (a benchmark imports it before its work starts): a
#: depended-on file modified after it may differ from the code the process ran
STARTED = time.time()


def file_hash(path: str | os.PathLike) -> str:
    """sha256 (16 hex digits) of a file, or of a folder's ``*.py`` files (names and bytes)."""
    p = Path(path)
    p = p if p.is_absolute() else ROOT / p
    h = hashlib.sha256()
    for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
        h.update(f.relative_to(p).as_posix().encode() + b"\0" if p.is_dir() else b"")
        h.update(_code(f))
    return h.hexdigest()[:16]


def _code(path: Path) -> bytes:
    """A Python file's code without comments, docstrings or layout (its AST), so that editing
    a comment does not make a result stale; other files byte for byte."""
    data = path.read_bytes()
    if path.suffix != ".py":
        return data
    try:
        tree = ast.parse(data)
    except SyntaxError:
        return data
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        first = body[0] if isinstance(body, list) and body else None
        if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                and isinstance(first.value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree).encode()


def _git(*cmd: str) -> str:
    try:
        return subprocess.run(["git", *cmd], cwd=ROOT, capture_output=True, text=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _blas() -> str:
    try:
        from threadpoolctl import threadpool_info

        info = [i for i in threadpool_info() if i.get("user_api") == "blas"]
        if info:
            i = info[0]
            return f"{i.get('internal_api')} {i.get('version')} ({i.get('architecture')})"
    except Exception:  # noqa: BLE001 - optional, informative only
        pass
    try:
        import numpy as np

        cfg = np.show_config(mode="dicts")
        b = cfg["Build Dependencies"]["blas"]
        return f"{b.get('name')} {b.get('version')}"
    except Exception:  # noqa: BLE001
        return "unknown"


def machine() -> dict[str, Any]:
    """Platform, Python, CPU model and count, numpy and its BLAS."""
    try:
        import numpy as np

        numpy_version = np.__version__
    except ImportError:
        numpy_version = ""
    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpu_model": _cpu_model(), "cpus": os.cpu_count(), "numpy": numpy_version,
            "blas": _blas()}


def relative(path: str | os.PathLike) -> str:
    """``path`` relative to the repository root (as given when outside it)."""
    p = Path(path).resolve()
    try:
        return p.relative_to(ROOT).as_posix()
    except ValueError:
        return str(path)


def modified_since(path: str | os.PathLike, t: float) -> bool:
    """Whether a file (or one of a folder's ``*.py`` files) was modified after time ``t``."""
    p = Path(path)
    p = p if p.is_absolute() else ROOT / p
    files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
    return any(f.exists() and f.stat().st_mtime > t for f in files)


def provenance(depends_on: Iterable[str | os.PathLike], smoke: bool = False) -> dict[str, Any]:
    """The provenance of a result made now by this process from the code in ``depends_on``
    (see the module docstring); ``smoke``: a tiny run whose figures must not be quoted.

    The hashes are taken now, at the end of the run; ``changed_during_run`` lists the files
    modified since the process started (:data:`STARTED`): their hash may not be that of the
    code that ran, so such a result must be re-run (``tests/test_doc_figures.py`` says so)."""
    files = sorted({relative(p) for p in depends_on})
    changed = [f for f in files if (ROOT / f).exists() and modified_since(f, STARTED)]
    if changed:
        print(f"provenance: {', '.join(changed)} changed during the run: re-run it on a quiet "
              "checkout", file=sys.stderr)
    dirty = _git("status", "--porcelain", "--", *files)
    return {"commit": _git("rev-parse", "HEAD"),
            "dirty": bool(dirty),  # the depended-on files differ from the commit
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "smoke": bool(smoke), "machine": machine(),
            "started": _dt.datetime.fromtimestamp(STARTED, _dt.UTC).isoformat(timespec="seconds"),
            "changed_during_run": changed,
            "depends_on": {f: file_hash(f) for f in files if (ROOT / f).exists()}}


def stale(result: dict[str, Any]) -> list[str]:
    """The depended-on files of ``result`` (a dict with a ``provenance``) whose current code
    differs from what the result was made with (missing files count as changed); empty: the
    result is current."""
    deps = result.get("provenance", {}).get("depends_on", {})
    return [f for f, h in deps.items() if not (ROOT / f).exists() or file_hash(ROOT / f) != h]
