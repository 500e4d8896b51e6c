"""Keep numpy / scipy on one thread in the control loop; the summary statistics every
report shares (:func:`percentiles`).

NumPy and SciPy wheels bundle OpenBLAS, which starts a thread per core for a matrix
function as small as a 4x4 ``expm``. Inside a loop that handles one small sample at a time,
those threads only contend with the ROS executor, the other nodes and any other load for
the two cores: measured here, a 4x4 ``scipy.linalg.expm`` took 17 ms on a busy machine
with OpenBLAS threads and 12 us without. The console scripts, ``lyapet run`` and the
workers of ``lyapet compare`` call :func:`one_thread` (threadpoolctl, the standard tool for
this); setting ``OPENBLAS_NUM_THREADS=1`` before Python starts has the same effect. The
module is ROS-free.
"""
from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits

__all__ = ["one_thread", "quiet_overflow", "percentiles"]


def percentiles(values) -> dict:
    """``{n, p50, p99, max}`` of the finite values of a sample (``None`` entries when
    there are none)."""
    v = np.asarray(values, dtype=float).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    return {"n": int(v.size), "p50": float(np.percentile(v, 50)),
            "p99": float(np.percentile(v, 99)), "max": float(v.max())}


def one_thread() -> threadpool_limits:
    """Limit every BLAS / OpenMP pool loaded so far to one thread; returns the limiter
    (use it as a context manager to restore the previous limits on exit)."""
    return threadpool_limits(limits=1)


def quiet_overflow() -> None:
    """No numpy warnings for overflow and invalid values in this process: the core checks
    every result it uses for finiteness and refuses the rest by name (a process-wide
    setting, made by the console scripts and the command line, not by the library)."""
    np.seterr(over="ignore", invalid="ignore", divide="ignore")
