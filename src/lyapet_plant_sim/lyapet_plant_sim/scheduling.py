"""Real-time scheduling for a simulation loop that must keep its pace on a busy machine.

Under the default scheduler a process that waits for a message every millisecond competes
with every busy process on the machine and wakes up late (measured here with two CPU
burners on two cores: a realtime plant at real-time factor 10 published 57 of 2001
samples late, lockstep throughput fell by 45 %). ``SCHED_RR`` at a modest priority -- what
``chrt -r`` does -- lets the loop preempt them; Linux keeps 5 % of every second for other
work (``sched_rt_runtime_us``). It needs root or ``CAP_SYS_NICE``. The module is ROS-free.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["round_robin", "use_round_robin"]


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
