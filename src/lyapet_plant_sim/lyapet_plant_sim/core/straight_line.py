"""Small fixed matrices as straight-line Python (ROS-free).

On the vectors of one sample -- a handful of entries -- a numpy call costs more than the
arithmetic it does. :func:`matvec` turns a fixed matrix into a function whose every product
is written out, the matrix's entries as exact literals, compiled once: one call, no loop, no
array. Every term is kept (a zero entry times an infinite entry is NaN, as in numpy) and
each sum runs left to right, so that every caller of one compiled form gets the same bits.
Used by the sampled plant (its transition matrix) and the design's closed forms
(:mod:`lyapet_ros.core.point_forms`).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["UNROLL_MAX", "terms_sum", "row", "unpack", "compile_function", "matvec"]

#: the largest dimension written out (a matrix of UNROLL_MAX^2 literals at most)
UNROLL_MAX = 12


def terms_sum(terms: Sequence[str]) -> str:
    """``t0 + t1 + ...`` (``0.0`` for none)."""
    return " + ".join(terms) if terms else "0.0"


def row(coeffs, names: Sequence[str]) -> str:
    """``c0*a0 + c1*a1 + ...`` with the coefficients as exact float literals."""
    return terms_sum([f"({float(c)!r})*{a}" for c, a in zip(coeffs, names)])


def unpack(names: Sequence[str], arg: str) -> str:
    """The line that unpacks the sequence ``arg`` into ``names``."""
    return f"{', '.join(names)}, = {arg}" if names else "pass"


def compile_function(name: str, args: str, lines: Sequence[str]) -> Callable:
    """The function ``name(args)`` with body ``lines`` (source generated here from
    numbers only); its text is kept as ``.source``."""
    src = f"def {name}({args}):\n" + "".join(f"    {line}\n" for line in lines)
    scope: dict = {"inf": float("inf"), "nan": float("nan")}
    exec(compile(src, f"<straight-line {name}>", "exec"), scope)   # noqa: S102
    fn = scope[name]
    fn.source = src
    return fn


def matvec(A: np.ndarray) -> Callable[[Sequence[float]], list]:
    """``f(z)`` = A z as a list of floats, for a fixed matrix ``A`` (written out up to
    :data:`UNROLL_MAX` columns, else a loop over its rows)."""
    A = np.asarray(A, dtype=float)
    rows, cols = A.shape
    if cols > UNROLL_MAX:
        Al = A.tolist()
        return lambda z: [sum(a * b for a, b in zip(r, z)) for r in Al]
    zs = [f"z{j}" for j in range(cols)]
    return compile_function("matvec", "z", [unpack(zs, "z"),
                                            f"return [{', '.join(row(r, zs) for r in A)}]"])
