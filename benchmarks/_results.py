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

The provenance itself (hashes, machine, :func:`stale`) is :mod:`sfm_toolkit.provenance`,
which demos use too; this module adds the benchmark's own file and saves.

``add_arguments(parser)`` gives every benchmark ``--smoke`` (tiny sizes, seconds: what
``tests/test_benchmarks_smoke.py`` runs) and ``--results-dir`` (default ``benchmarks/results``,
or ``$SFM_RESULTS_DIR``); a smoke run never writes to ``benchmarks/results`` unless told to.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from sfm_toolkit.provenance import ROOT, file_hash, machine, relative, stale  # noqa: F401
from sfm_toolkit.provenance import provenance as _provenance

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


def provenance(depends_on: Iterable[str | os.PathLike], smoke: bool = False) -> dict[str, Any]:
    """:func:`sfm_toolkit.provenance.provenance` with the running benchmark itself added to
    ``depends_on`` (also under ``python -m``)."""
    files = list(depends_on)
    if sys.argv and sys.argv[0].endswith(".py"):
        files.append(sys.argv[0])
    return _provenance(files, smoke=smoke)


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
    print(f"result saved to {relative(path)}")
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
