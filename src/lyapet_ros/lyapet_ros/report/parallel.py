"""Calls in forked worker processes, at most ``workers`` at a time, one process per call
(``lyapet compare``'s rows). ROS-free.

Each call knows its label (a strategy's name), so a worker that dies (SIGKILL, the OOM
killer) is noticed at once -- the pipe of its result closes -- and named:
:class:`WorkerFailed`, the other workers ended. An exception raised in a worker comes back
as one line, its type and message, with the label (its traceback stays in the worker).
"""
from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from lyapet_plant_sim.core.process import child_setup

__all__ = ["Job", "WorkerFailed", "run_parallel"]


@dataclass(frozen=True)
class Job:
    """One call: ``fn(*args)`` in a worker, ``label`` naming it in errors."""

    label: str
    fn: Callable[..., Any]
    args: tuple = ()


class WorkerFailed(RuntimeError):
    """A worker died, or its call raised.

    Attributes
    ----------
    label : str
        The job's label.
    kind : str
        ``died`` (the worker ended without a result), or the name of the exception class
        the call raised.
    user : bool
        The exception is a user error (a :class:`ValueError`, which the parameter errors
        and refusals of the core derive from, or one of ``user_errors``).
    """

    def __init__(self, label: str, kind: str, detail: str, user: bool = False):
        self.label, self.kind, self.detail, self.user = label, kind, detail, user
        super().__init__(f"{label}: {detail}")


#: the signals blocked while a worker is forked
_STOPS = {signal.SIGINT, signal.SIGTERM}


def _serve(conn: Connection, init: Callable[[], None] | None, jobs: Sequence[Job],
           user_errors: tuple, orphan: Callable[[], None]) -> None:
    """A worker: run the jobs the parent names by index (the list came with the fork)
    until it sends None. It ends at SIGTERM (the parent's terminate), leaves SIGINT to the
    parent, and takes both only now: the parent forked it with them blocked, so none of
    the parent's handlers runs here. A parent that dies, however (SIGKILL), takes it along
    (``orphan``: the parent-death signal)."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    orphan()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOPS)
    if init is not None:
        init()
    while True:
        try:
            i = conn.recv()
        except EOFError:
            return
        if i is None:
            return
        try:
            out = ("ok", jobs[i].fn(*jobs[i].args))
        except Exception as e:  # noqa: BLE001 - every failure goes back to the parent
            text = " ".join(str(e).split()) or type(e).__name__
            out = ("error", type(e).__name__, text, isinstance(e, (ValueError, *user_errors)))
        conn.send(out)


def _death(proc) -> str:
    proc.join(5.0)
    code = proc.exitcode
    if code is None:
        return "the worker stopped answering"
    if code < 0:
        return f"the worker was killed by {signal.Signals(-code).name}"
    return f"the worker exited with code {code} before it answered"


def _talk(conn: Connection, job: int | None, proc, jobs: Sequence[Job], busy: dict,
          running: int = -1):
    """Send the worker its next ``job`` (marked in ``busy``), or receive the result of the
    job it is ``running``; a worker gone meanwhile (EOF, a reset or broken pipe) is
    :class:`WorkerFailed` naming that job."""
    i = running if job is None else job
    try:
        if job is None:
            return conn.recv()
        conn.send(job)
        busy[conn] = (job, proc)
    except (EOFError, OSError):
        raise WorkerFailed(jobs[i].label, "died", _death(proc)) from None
    return None


def run_parallel(jobs: Sequence[Job], workers: int, init: Callable[[], None] | None = None,
                 user_errors: tuple = ()) -> list:
    """``[job.fn(*job.args) for job in jobs]`` in at most ``workers`` forked processes
    (``init`` runs first in each; a worker keeps what it computed, caches too, from one
    job to the next).

    Raises
    ------
    WorkerFailed
        The first worker that died or raised, named by its job's label; the others are
        terminated (also on any other exception, ``KeyboardInterrupt`` included).
    """
    ctx = multiprocessing.get_context("fork")
    results: list = [None] * len(jobs)
    pending = list(range(len(jobs)))
    procs, busy = [], {}                     # busy: the parent's end -> (job, process)
    try:
        for _ in range(min(max(workers, 1), len(jobs))):
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(theirs, init, jobs, user_errors,
                                                    child_setup()), daemon=True)
            old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOPS)
            try:
                proc.start()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
            theirs.close()                   # the worker's end only: EOF when it is gone
            procs.append(proc)
            _talk(mine, pending.pop(0), proc, jobs, busy)
        while busy:
            for conn in wait(list(busy)):
                i, proc = busy.pop(conn)
                out = _talk(conn, None, proc, jobs, {}, i)
                if out[0] == "error":
                    raise WorkerFailed(jobs[i].label, out[1], f"{out[1]}: {out[2]}", out[3])
                results[i] = out[1]
                if pending:
                    _talk(conn, pending.pop(0), proc, jobs, busy)
                else:
                    conn.send(None)
                    conn.close()
    finally:
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
        for proc in procs:
            proc.join()
    return results
