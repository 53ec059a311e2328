"""One way to run independent tasks (episodes, arenas, datasets) in parallel: :func:`run_tasks`.

``run_tasks(fn, tasks, workers=N)`` returns ``[fn(t) for t in tasks]``, in the order of
``tasks``, whatever ran where:

* ``workers=1`` (and no Ray): that very loop, in this process (today's serial path);
* ``workers=N``: ``N`` local worker processes of the standard library's ``multiprocessing``
  started with ``spawn`` (each imports what ``fn`` needs and builds its own PyBullet world; a
  forked PyBullet client is not safe). Each worker is handed one task at a time, so a worker
  that dies (SIGKILL, out of memory) fails only the task it was running; the other workers go
  on with the rest;
* ``ray=ADDRESS`` (``"local"`` for a Ray started here, ``"auto"``, ``"host:port"`` or
  ``"ray://host:port"``): each task a Ray task of one CPU, spread over the cluster's nodes.
  An address that cannot be reached fails at once, before any task starts.

``fn`` and the tasks must be picklable (a module-level function, a ``functools.partial`` of one,
plain data): with ``spawn`` they are sent to another interpreter. A task that raises fails the
call with :class:`TaskError`, which names the task (its index and ``repr``) and carries the
worker's traceback; with ``return_exceptions=True`` the failed entries are those errors instead
and the others' results come back. ``where``, if a list, receives where each task ran
(``"pid N on HOST"`` locally, the Ray node id on Ray); ``on_result(index, result)``, if given, is
called in this process as each task's result arrives (in completion order), e.g. to store a
recorded episode durably at once.

This module imports nothing of the toolkit, only the standard library (and Ray when asked).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import pickle
import socket
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

__all__ = ["run_tasks", "TaskError", "WorkerDied", "RayUnavailable", "check_engine",
           "connect_ray", "add_engine_arguments", "RAY_INSTALL"]

#: how to get the Ray engine
RAY_INSTALL = "pip install -c constraints.txt -e '.[ray]'"
#: seconds to wait for a Ray address's TCP port before calling it unreachable
CONNECT_TIMEOUT_S = 5.0


class TaskError(RuntimeError):
    """Task ``index`` (``task``) failed; ``remote_traceback`` is the worker's traceback text."""

    def __init__(self, index: int, task: Any, message: str, remote_traceback: str = "") -> None:
        super().__init__(f"task {index} ({_short(task)}) failed: {message}"
                         + (f"\n--- in the worker:\n{remote_traceback}" if remote_traceback
                            else ""))
        self.index = index
        self.task = task
        self.remote_traceback = remote_traceback


class WorkerDied(TaskError):
    """The worker process running task ``index`` ended without a result (killed, crashed)."""


class RayUnavailable(RuntimeError, ValueError):
    """Ray is not installed, or the cluster's address cannot be reached (a ``ValueError`` too,
    so the ``sfm-*`` commands report it as bad input: one line, exit 2)."""


def _short(task: Any) -> str:
    text = repr(task)
    return text if len(text) <= 200 else text[:197] + "..."


def _where() -> str:
    return f"pid {os.getpid()} on {socket.gethostname()}"


def check_engine(workers: int, ray: str | None) -> None:
    """Raise ``ValueError`` for a worker count below 1 (the engine's one argument check)."""
    if int(workers) < 1:
        raise ValueError(f"workers={workers!r}: use 1 (serial) or more worker processes.")
    if ray is not None and not isinstance(ray, str):
        raise ValueError(f"ray={ray!r}: an address ('auto', 'host:port', 'ray://host:port') or "
                         "'local' for a Ray started in this process.")


def add_engine_arguments(parser: argparse.ArgumentParser, what: str = "episodes") -> None:
    """The command lines' ``--workers N`` and ``--ray [ADDRESS]`` (``a.workers``, ``a.ray``)."""
    parser.add_argument("--workers", type=int, default=1, metavar="N",
                        help=f"run the {what} on N local worker processes (default 1: one "
                             "after another in this process); the results do not depend on N")
    parser.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                        help=f"run the {what} as Ray tasks: on the cluster at ADDRESS ('auto', "
                             "'host:port', 'ray://host:port'), or on a Ray started here when "
                             f"no ADDRESS is given (needs the extra: {RAY_INSTALL})")


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], workers: int = 1,
              ray: str | None = None, *, return_exceptions: bool = False,
              where: list[str] | None = None,
              on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``[fn(t) for t in tasks]`` on ``workers`` local processes or on Ray (module docstring)."""
    check_engine(workers, ray)
    tasks = list(tasks)
    if where is not None:
        where[:] = [""] * len(tasks)
    if ray is not None:
        return _run_ray(fn, tasks, ray, return_exceptions, where, on_result or _ignore)
    if int(workers) == 1 or len(tasks) <= 1:
        return _run_serial(fn, tasks, return_exceptions, where, on_result or _ignore)
    _check_picklable(fn, tasks)
    return _run_local(fn, tasks, min(int(workers), len(tasks)), return_exceptions, where,
                      on_result or _ignore)


def _ignore(index: int, result: Any) -> None:
    """The default ``on_result``: nothing."""


def _fail(err: TaskError, out: list[Any], return_exceptions: bool) -> None:
    """Raise ``err``, or keep it as its task's result (``return_exceptions``)."""
    if not return_exceptions:
        raise err
    out[err.index] = err


def _run_serial(fn: Callable[[Any], Any], tasks: list[Any], return_exceptions: bool,
                where: list[str] | None, on_result: Callable[[int, Any], None]) -> list[Any]:
    """The tasks one after another in this process (``workers=1``)."""
    out: list[Any] = [None] * len(tasks)
    for i, t in enumerate(tasks):
        if where is not None:
            where[i] = _where()
        try:
            out[i] = fn(t)
        except Exception as exc:  # the task's error, named by its task
            err = TaskError(i, t, f"{type(exc).__name__}: {exc}")
            if not return_exceptions:
                raise err from exc
            err.__cause__ = exc
            out[i] = err
            continue
        on_result(i, out[i])
    return out


def _check_picklable(fn: Callable[[Any], Any], tasks: list[Any]) -> None:
    try:
        pickle.dumps(fn)
    except Exception as exc:
        raise ValueError(f"{fn!r} cannot be sent to a worker process ({exc}): pass a "
                         "module-level function or a functools.partial of one (not a lambda "
                         "or a local function), or run with workers=1.") from exc
    for i, t in enumerate(tasks):
        try:
            pickle.dumps(t)
        except Exception as exc:
            raise ValueError(f"task {i} ({_short(t)}) cannot be sent to a worker process "
                             f"({exc}): tasks must be plain picklable data, or run with "
                             "workers=1.") from exc


# -- local processes -----------------------------------------------------------------------------
def _worker_main(conn: Connection, fn: Callable[[Any], Any]) -> None:
    """A worker: receive ``(index, task)``, send ``(index, ok, result or error, where)``; stop
    on ``None``."""
    here = _where()
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        index, task = msg
        try:
            reply = (index, True, fn(task), here)
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, by its task
            reply = (index, False, (f"{type(exc).__name__}: {exc}", traceback.format_exc()),
                     here)
        try:
            conn.send(reply)
        except Exception as exc:  # the result does not pickle
            conn.send((index, False, (f"its result cannot be sent back ({exc})", ""), here))


def _run_local(fn: Callable[[Any], Any], tasks: list[Any], n: int, return_exceptions: bool,
               where: list[str] | None, on_result: Callable[[int, Any], None]) -> list[Any]:
    """``n`` spawned workers, each handed the next task as it returns one; a worker that dies
    fails its task (:class:`WorkerDied`) and the others take the rest."""
    ctx = mp.get_context("spawn")
    out: list[Any] = [None] * len(tasks)
    procs, conns, running = [], [], {}
    try:
        for _ in range(n):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker_main, args=(child, fn), daemon=True)
            p.start()
            child.close()
            procs.append(p)
            conns.append(parent)
        queue = list(range(len(tasks)))[::-1]
        alive = set(range(n))

        def hand(w: int) -> None:
            if queue:
                i = queue.pop()
                running[w] = i
                conns[w].send((i, tasks[i]))
            else:
                running.pop(w, None)

        for w in range(n):
            hand(w)
        while running:
            ready = wait([conns[w] for w in running] + [procs[w].sentinel for w in running])
            for w in [w for w in list(running) if conns[w] in ready or procs[w].sentinel in ready]:
                i = running[w]
                try:
                    index, ok, value, here = conns[w].recv()
                except (EOFError, OSError):
                    procs[w].join(1.0)
                    running.pop(w)
                    alive.discard(w)
                    _fail(WorkerDied(i, tasks[i], f"its worker process (pid {procs[w].pid}) "
                                     f"ended with exit code {procs[w].exitcode} before "
                                     "finishing it"), out, return_exceptions)
                    continue
                if where is not None:
                    where[index] = here
                if ok:
                    out[index] = value
                    on_result(index, value)
                else:
                    _fail(TaskError(index, tasks[index], *value), out, return_exceptions)
                hand(w)
            if not alive and queue:
                for i in queue:
                    _fail(WorkerDied(i, tasks[i], "every worker process had died"), out,
                          return_exceptions)
                queue.clear()
    finally:
        _stop(procs, conns)
    return out


def _stop(procs: list[Any], conns: list[Connection]) -> None:
    """Ask every worker to stop, then end the ones that do not (after an error or Ctrl-C)."""
    for c in conns:
        try:
            c.send(None)
        except (OSError, ValueError):
            pass
    for p in procs:
        p.join(2.0)
        if p.is_alive():
            p.terminate()
            p.join(2.0)
    for c in conns:
        c.close()


# -- Ray -----------------------------------------------------------------------------------------
def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailable(f"--ray needs Ray, which is not installed here ({exc}); install "
                             f"the extra: {RAY_INSTALL}") from exc
    return ray


def _check_reachable(address: str) -> None:
    """Fail at once if ``host:port`` (or ``ray://host:port``) does not accept a connection."""
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise RayUnavailable(f"Ray address {address!r}: expected 'auto', 'local', 'host:port' "
                             "or 'ray://host:port'.")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise RayUnavailable(f"cannot reach the Ray cluster at {address!r} ({exc}): start it "
                             "with `ray start --head` there (and check the port and firewall), "
                             "or run without --ray.") from exc


def connect_ray(address: str) -> Any:
    """The ``ray`` module, connected to ``address`` (module docstring), or
    :class:`RayUnavailable` saying why not; nothing runs on the cluster before this."""
    ray = _import_ray()
    if ray.is_initialized():
        return ray
    if address not in ("local", "auto"):
        _check_reachable(address)
    try:
        ray.init(address=None if address == "local" else address, log_to_driver=False,
                 configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise RayUnavailable(f"cannot connect to the Ray cluster at {address!r}: {exc} (for "
                             "'auto' a cluster must run on this machine: `ray start --head`; "
                             "else give its address, or 'local').") from exc
    return ray


def _ray_task(fn: Callable[[Any], Any], task: Any) -> tuple[Any, str]:
    """A Ray task: ``fn(task)`` and the id of the node it ran on."""
    import ray

    return fn(task), ray.get_runtime_context().get_node_id()


def _run_ray(fn: Callable[[Any], Any], tasks: list[Any], address: str, return_exceptions: bool,
             where: list[str] | None, on_result: Callable[[int, Any], None]) -> list[Any]:
    """Every task submitted at once as a Ray task of one CPU (no retries, spread over the
    nodes), the results taken as they complete; Ctrl-C or a failure cancels the others."""
    ray = connect_ray(address)
    remote = ray.remote(num_cpus=1, max_retries=0, scheduling_strategy="SPREAD")(_ray_task)
    refs = [remote.remote(fn, t) for t in tasks]
    index = {ref: i for i, ref in enumerate(refs)}
    out: list[Any] = [None] * len(tasks)
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            i = index[done[0]]
            try:
                out[i], node = ray.get(done[0])
            except Exception as exc:  # the task's error, named by its task
                kind = WorkerDied if isinstance(exc, ray.exceptions.WorkerCrashedError) \
                    else TaskError
                err = kind(i, tasks[i], f"{type(exc).__name__}: {exc}")
                if not return_exceptions:
                    raise err from exc
                out[i] = err
                continue
            if where is not None:
                where[i] = node
            on_result(i, out[i])
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    return out
