"""Saved benchmark results with their provenance (issue 21).

Every benchmark that feeds a figure of the README or ``docs/`` saves its result with
:func:`save_result` to ``benchmarks/results/NAME.json``:

``{"name", "data", "provenance": {"commit", "dirty", "date", "command", "smoke", "machine":
{platform, python, cpu_model, cpus, numpy, blas}, "depends_on": {path: hash of its code}}}``

``depends_on`` lists the files whose code the result measures (the benchmark itself is always
added; a folder stands for its ``*.py`` files). A file's hash is that of its code: for Python
its syntax tree without docstrings, so comments, docstrings and layout do not count. A result is
*stale* when one of those files no longer hashes to what was recorded:
:func:`stale` returns them, and ``tests/test_doc_figures.py`` fails on a stale result, so a
commit that changes code a figure measures must re-run that benchmark (``make figures`` or the
long command in ``docs/figures.md``), while a commit that touches other files leaves every
result valid. The commit hash is recorded for the reader (``git show COMMIT``), not compared.

``add_arguments(parser)`` gives every benchmark ``--smoke`` (tiny sizes, seconds: what
``tests/test_benchmarks_smoke.py`` runs) and ``--results-dir`` (default ``benchmarks/results``,
or ``$SFM_RESULTS_DIR``); a smoke run never writes to ``benchmarks/results`` unless told to.
"""

from __future__ import annotations

import argparse
import ast
import datetime as _dt
import hashlib
import json
import os
import platform
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--smoke`` and ``--results-dir`` (see the module docstring)."""
    parser.add_argument("--smoke", action="store_true",
                        help="tiny sizes, seconds: checks the benchmark runs (make test)")
    parser.add_argument("--results-dir", default=None,
                        help="where the result JSON goes (default benchmarks/results, or "
                             "$SFM_RESULTS_DIR; a --smoke run without it saves nothing)")
    return parser


def results_dir(args: argparse.Namespace | None = None) -> Path | None:
    """Where to save: ``--results-dir``, else ``$SFM_RESULTS_DIR``, else ``benchmarks/results``
    (``None`` for a smoke run given neither: it must not overwrite a real result)."""
    given = getattr(args, "results_dir", None) or os.environ.get("SFM_RESULTS_DIR")
    if given:
        return Path(given)
    return None if getattr(args, "smoke", False) else RESULTS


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
    import numpy as np

    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpu_model": _cpu_model(), "cpus": os.cpu_count(), "numpy": np.__version__,
            "blas": _blas()}


def _relative(path: str | os.PathLike) -> str:
    p = Path(path).resolve()
    try:
        return p.relative_to(ROOT).as_posix()
    except ValueError:
        return str(path)


def provenance(depends_on: Iterable[str | os.PathLike], smoke: bool = False) -> dict[str, Any]:
    files = {_relative(p) for p in depends_on}
    if sys.argv and sys.argv[0].endswith(".py"):  # the benchmark itself (also under -m)
        files.add(_relative(sys.argv[0]))
    files = sorted(files)
    dirty = _git("status", "--porcelain", "--", *files)
    return {"commit": _git("rev-parse", "HEAD"),
            "dirty": bool(dirty),  # the depended-on files differ from the commit
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "smoke": bool(smoke), "machine": machine(),
            "depends_on": {f: file_hash(f) for f in files if (ROOT / f).exists()}}


def save_result(name: str, data: Any, depends_on: Iterable[str | os.PathLike] = (),
                args: argparse.Namespace | None = None, out: Path | None = None) -> Path | None:
    """Write ``data`` with its provenance to ``<results dir>/<name>.json``; returns the path
    (``None``: a smoke run with nowhere to write)."""
    folder = out if out is not None else results_dir(args)
    if folder is None:
        print(f"(smoke run: result {name} not saved; --results-dir DIR to keep it)")
        return None
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    doc = {"name": name, "data": data,
           "provenance": provenance(depends_on, smoke=getattr(args, "smoke", False))}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=_default) + "\n")
    tmp.replace(path)
    print(f"result saved to {_relative(path)}")
    return path


def _default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def load_result(name: str, folder: Path = RESULTS) -> dict[str, Any]:
    return json.loads((folder / f"{name}.json").read_text())


def stale(result: dict[str, Any]) -> list[str]:
    """The depended-on files whose current content differs from what the result was made
    with (missing files count as changed); empty: the result is current."""
    deps = result.get("provenance", {}).get("depends_on", {})
    out = []
    for f, h in deps.items():
        p = ROOT / f
        if not p.exists() or file_hash(p) != h:
            out.append(f)
    return out


def require(module: str, extra: str, what: str) -> None:
    """Exit at once, naming the extra to install, when an optional ``module`` is missing."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        sys.exit(f"{what} needs the '{extra}' extra ({module} is not installed): "
                 f"pip install -c constraints.txt -e '.[{extra}]'")


class Capture:
    """Tee of ``sys.stdout``: what a benchmark prints, kept for its saved result
    (``Capture.start()`` ... ``text = cap.stop()``)."""

    def __init__(self) -> None:
        self.parts: list[str] = []
        self._out = sys.stdout

    @classmethod
    def start(cls) -> Capture:
        cap = cls()
        sys.stdout = cap  # type: ignore[assignment]
        return cap

    def write(self, s: str) -> int:
        self.parts.append(s)
        return self._out.write(s)

    def flush(self) -> None:
        self._out.flush()

    def stop(self) -> str:
        sys.stdout = self._out
        return "".join(self.parts)
