"""OS process settings of lyapet's processes: real-time scheduling for a simulation loop
that must keep its pace on a busy machine, and children that die with their parent.

Under the default scheduler a process that waits for a message every millisecond competes
with every busy process on the machine and wakes up late (measured here with two CPU
burners on two cores: a realtime plant at real-time factor 10 published 57 of 2001
samples late, lockstep throughput fell by 45 %). ``SCHED_RR`` at a modest priority -- what
``chrt -r`` does -- lets the loop preempt them; Linux keeps 5 % of every second for other
work (``sched_rt_runtime_us``). It needs root or ``CAP_SYS_NICE``.

A child started with :func:`child_setup` receives SIGTERM when the process that started it
dies, however it dies (``prctl(PR_SET_PDEATHSIG)``, kept across ``exec``, also through
``ip netns exec``): a SIGKILL of ``lyapet run --processes`` or ``lyapet net`` leaves no node
or capture running.

:func:`private_dir` makes a run's working directory (its key, its nodes' output), named
after the process that owns it; :func:`remove_stale_dirs` removes those whose owner is
gone -- a SIGKILL leaves no ``finally`` to remove them, and a key file would stay behind
in the temp directory. Every lyapet command that makes one sweeps first.

:func:`return_large_buffers` makes glibc give every buffer of 128 KiB or more back to the
system when it is freed. By default glibc raises its mmap threshold to the largest buffer
freed so far (up to 32 MiB), so after one 10 MB message from a flooding writer every later
one comes from the heap, whose top pages stay resident: measured here under a flood of
10 MB frame ids (issue 17), the plant's peak RSS was 224 MB with the default and 116 MB
with the fixed threshold (unattacked: 116 MB). The module is ROS-free.
"""
from __future__ import annotations

import ctypes
import os
import re
import shutil
import signal
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["round_robin", "use_round_robin", "child_setup", "return_large_buffers",
           "private_prefix", "private_dir", "remove_stale_dirs"]

_PRIVATE = re.compile(r"lyapet-([a-z]+)-(\d+)-[^/]+")

_PR_SET_PDEATHSIG = 1
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
LARGE_BUFFER = 128 * 1024


def return_large_buffers() -> bool:
    """Fix glibc's mmap and trim thresholds at :data:`LARGE_BUFFER` for this process
    (``mallopt``; what ``MALLOC_MMAP_THRESHOLD_`` does before start-up), so that a freed
    large message leaves no resident pages behind. Returns False where the C library has
    no ``mallopt`` (not glibc): nothing changes there."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except AttributeError:
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, LARGE_BUFFER)
                and mallopt(_M_TRIM_THRESHOLD, LARGE_BUFFER))


def child_setup(priority: int = 0) -> Callable[[], None]:
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets SIGTERM when its parent
    dies (and exits at once if the parent is already gone), and runs in ``SCHED_RR`` at
    ``priority`` when that is > 0."""
    parent = os.getpid()

    def setup() -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:           # the parent died before the prctl
            os._exit(1)
        if priority > 0:
            use_round_robin(priority)
    return setup


def use_round_robin(priority: int) -> None:
    """Put the calling thread, and the threads it starts from now on, in ``SCHED_RR`` at
    ``priority`` (1-99).

    Raises
    ------
    PermissionError
        Without root or ``CAP_SYS_NICE``.
    """
    os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))


@contextmanager
def round_robin(priority: int) -> Iterator[str | None]:
    """``SCHED_RR`` at ``priority`` for the block, then the previous policy again; yields
    None, or the reason it could not be set (the block runs either way). Priority 0 does
    nothing."""
    if priority <= 0:
        yield None
        return
    old = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        use_round_robin(priority)
    except PermissionError as e:
        yield f"real-time priority {priority} refused ({e.strerror}): needs root or CAP_SYS_NICE"
        return
    try:
        yield None
    finally:
        os.sched_setscheduler(0, *old)


def private_prefix(kind: str) -> str:
    """``lyapet-KIND-PID-``: the prefix of this process's :func:`private_dir` directories
    (for ``tempfile.TemporaryDirectory`` too)."""
    return f"lyapet-{kind}-{os.getpid()}-"


def private_dir(kind: str) -> str:
    """A new directory of mode 0700 in the temp directory, ``lyapet-KIND-PID-XXXXXXXX``
    (PID: this process, its owner; see :func:`remove_stale_dirs`)."""
    return tempfile.mkdtemp(prefix=private_prefix(kind))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:             # someone else's: alive
        return True
    return True


def remove_stale_dirs(root: str | os.PathLike | None = None) -> list[str]:
    """Remove this user's :func:`private_dir` directories in ``root`` (the temp directory)
    whose owner process is gone; returns their names. (A directory whose owner's PID was
    taken again by another process stays until that one is gone too.)"""
    base = Path(root or tempfile.gettempdir())
    gone = []
    try:
        entries = list(base.iterdir())
    except OSError:
        return gone
    for d in entries:
        m = _PRIVATE.fullmatch(d.name)
        if m is None or _alive(int(m.group(2))):
            continue
        try:
            if not d.is_dir() or d.is_symlink() or d.stat().st_uid != os.getuid():
                continue
        except OSError:
            continue
        shutil.rmtree(d, ignore_errors=True)
        gone.append(d.name)
    return sorted(gone)
