"""A recording run's staging directory: every completed episode on disk, durably, at once.

``<datasets root>/.sfm-staging/<run id>/`` holds

``run.json``
    What the run records (dataset id, env id and spec, device, seeds, the dataset metadata),
    written before the first step.
``episode_000000.npz`` ...
    One file per completed episode (NumPy ``.npz``, no pickles): its observations, actions,
    rewards, flags and infos, seed and reset options. Written to a temporary name, fsync-ed,
    then renamed, so a file with this name is always a whole episode.
``progress.json``
    The episode in progress and its step count, rewritten about once a second (not fsync-ed):
    after a crash it says what was lost.
``lock``
    Locked (``flock``) while the run's process lives; the kernel drops the lock when the
    process ends, however it ends, so a run whose lock can be taken is an interrupted one.

A run id (start time, pid, random suffix) names each directory, so two runs never mix.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from sfm_envs.recording.common import STAGING_DIR

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: liveness by pid instead
    fcntl = None  # type: ignore[assignment]

FORMAT = 1
RUN_FILE = "run.json"
PROGRESS_FILE = "progress.json"
HEARTBEAT_S = 1.0


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{v!r} ({type(v).__name__}) is not JSON-serialisable")


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):  # not every filesystem lets a directory be fsync-ed
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_durably(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write ``path`` whole or not at all: a temporary file, fsync, rename, fsync the dir."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


# -- an episode buffer as flat arrays ------------------------------------------------------------
def _flatten(tree: Any, leaves: list[np.ndarray]) -> Any:
    """A JSON skeleton of ``tree`` (dicts, tuples, per-step lists) with its leaves appended."""
    if isinstance(tree, dict):
        return {"dict": [[str(k), _flatten(v, leaves)] for k, v in tree.items()]}
    if isinstance(tree, tuple):
        return {"tuple": [_flatten(v, leaves) for v in tree]}
    arr = np.asarray(tree)
    if arr.dtype == object:
        raise ValueError(f"cannot stage a per-step value of mixed types: {tree!r:.200}")
    leaves.append(arr)
    return {"str" if arr.dtype.kind in "US" else "array": len(leaves) - 1}


def _unflatten(skel: Any, arrays: Any) -> Any:
    if "dict" in skel:
        return {k: _unflatten(v, arrays) for k, v in skel["dict"]}
    if "tuple" in skel:
        return tuple(_unflatten(v, arrays) for v in skel["tuple"])
    if "str" in skel:
        return [str(s) for s in arrays[f"leaf_{skel['str']}"]]
    return arrays[f"leaf_{skel['array']}"]


def save_episode(path: Path, buf: Any, meta: dict[str, Any]) -> None:
    """Write a Minari ``EpisodeBuffer`` and ``meta`` (JSON-ready) durably to ``path``."""
    leaves: list[np.ndarray] = []
    skel = {name: _flatten(getattr(buf, name), leaves)
            for name in ("observations", "actions", "infos")}
    for name in ("rewards", "terminations", "truncations"):
        skel[name] = _flatten(list(getattr(buf, name)), leaves)
    head = {**meta, "seed": buf.seed, "options": buf.options, "steps": len(buf.rewards),
            "skeleton": skel}
    arrays = {f"leaf_{i}": a for i, a in enumerate(leaves)}
    arrays["meta"] = np.array(json.dumps(head, default=_jsonable))
    write_durably(path, lambda f: np.savez(f, **arrays))


def load_episode(path: Path, episode_id: int) -> tuple[Any, dict[str, Any]]:
    """The ``EpisodeBuffer`` (with id ``episode_id``) and meta of a staged episode file."""
    from minari.data_collector import EpisodeBuffer

    with np.load(path, allow_pickle=False) as z:
        head = json.loads(str(z["meta"]))
        skel = head.pop("skeleton")
        parts = {name: _unflatten(s, z) for name, s in skel.items()}
    buf = EpisodeBuffer(id=int(episode_id), seed=head["seed"], options=head["options"],
                        observations=parts["observations"], actions=parts["actions"],
                        rewards=list(parts["rewards"]), terminations=list(parts["terminations"]),
                        truncations=list(parts["truncations"]), infos=parts["infos"])
    return buf, head


def staged_steps(path: Path) -> int:
    """The number of steps in a staged episode file (0 if it cannot be read)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return int(json.loads(str(z["meta"]))["steps"])
    except (OSError, ValueError, KeyError):
        return 0


# -- the run directory ---------------------------------------------------------------------------
def staging_root(root: Path) -> Path:
    """Where the runs of a datasets root are staged."""
    return Path(root) / STAGING_DIR


def _try_lock(path: Path) -> Any:
    """An open file holding an exclusive lock on ``path``, or ``None`` if another holds it."""
    f = open(path, "a")  # noqa: SIM115 - kept open: the lock lives as long as the file
    if fcntl is None:  # pragma: no cover
        return f
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    return f


@dataclass
class Journal:
    """One run's staging directory (module docstring), open for writing or for recovery."""

    path: Path
    info: dict[str, Any]
    _lock: Any = None
    _beat: float = 0.0

    @property
    def run_id(self) -> str:
        """The run's id (its directory name)."""
        return self.path.name

    @classmethod
    def create(cls, root: Path, info: dict[str, Any]) -> Journal:
        """A new run directory under ``root``'s staging dir, locked, with ``run.json``."""
        base = staging_root(root)
        base.mkdir(parents=True, exist_ok=True)
        now = time.time()  # sortable: runs are recovered in the order they started
        run_id = (f"{time.strftime('%Y%m%dT%H%M%S', time.localtime(now))}."
                  f"{int(now * 1000) % 1000:03d}-{os.getpid()}-{secrets.token_hex(3)}")
        # set up under a hidden name, locked, then renamed: a recovery never sees a run
        # directory that is not locked by its living process or complete with run.json
        tmp = base / f".new-{run_id}"
        tmp.mkdir()
        lock = _try_lock(tmp / "lock")
        info = {"format": FORMAT, "run_id": run_id, "pid": os.getpid(),
                "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                **info}
        info["meta"] = {**info.get("meta", {}), "run_id": run_id}
        data = json.dumps(info, indent=1, default=_jsonable).encode()
        write_durably(tmp / RUN_FILE, lambda f: f.write(data))
        path = base / run_id
        os.rename(tmp, path)  # the lock is on the file, not the name: still held
        _fsync_dir(base)
        return cls(path, info, lock)

    def episode_files(self) -> list[Path]:
        """The completed (whole) episode files, in recording order."""
        return sorted(self.path.glob("episode_*.npz"))

    def add_episode(self, buf: Any, partial: bool = False) -> Path:
        """Stage a finished (or, with ``partial``, cut-short) episode durably."""
        k = len(self.episode_files())
        path = self.path / f"episode_{k:06d}.npz"
        save_episode(path, buf, {"episode": k, "partial": bool(partial)})
        return path

    def heartbeat(self, episode: int, steps: int, force: bool = False) -> None:
        """Note the episode in progress (at most about once a second; survives a crash)."""
        now = time.monotonic()
        if not force and now - self._beat < HEARTBEAT_S:
            return
        self._beat = now
        tmp = self.path / f".{PROGRESS_FILE}.tmp"
        tmp.write_text(json.dumps({"episode": int(episode), "steps": int(steps)}))
        os.replace(tmp, self.path / PROGRESS_FILE)

    def progress(self) -> dict[str, int] | None:
        """The last heartbeat (``episode``, ``steps``), if any."""
        try:
            return json.loads((self.path / PROGRESS_FILE).read_text())
        except (OSError, ValueError):
            return None

    def release(self) -> None:
        """Let go of the lock (the directory stays)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def remove(self) -> None:
        """Delete the run directory (its episodes are in a dataset, or there were none)."""
        self.release()
        shutil.rmtree(self.path, ignore_errors=True)


def interrupted_runs(root: Path) -> Iterator[Journal]:
    """The runs under ``root`` whose process has ended (each yielded locked, for recovery).

    A directory without a readable ``run.json`` (a crash before it was written) is yielded with
    an empty ``info``.
    """
    base = staging_root(root)
    if not base.is_dir():
        return
    for path in sorted(p for p in base.iterdir() if p.is_dir() and not p.name.startswith(".")):
        lock = _try_lock(path / "lock")
        if lock is None:
            continue  # its process still records
        try:
            info = json.loads((path / RUN_FILE).read_text())
        except (OSError, ValueError):
            info = {}
        if fcntl is None and _alive(info.get("pid")):  # pragma: no cover
            lock.close()
            continue
        yield Journal(path, info, lock)


def _alive(pid: Any) -> bool:  # pragma: no cover - only without flock
    try:
        os.kill(int(pid), 0)
    except (TypeError, ValueError, OSError):
        return False
    return True
