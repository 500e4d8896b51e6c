"""Closed forms of one sample on floats: x = T p + c, V(x) = x' P x, W(x, u) and U(x) = K x
(ROS-free).

A monitor evaluates V, gamma(V) and W once per sample on vectors of a handful of entries,
where every numpy call costs more than the arithmetic it does. :class:`PointForms` turns
the matrices of a design into straight-line Python -- each product written out, the
matrices' entries as literals -- compiled once per design
(:mod:`lyapet_plant_sim.core.straight_line`): one call per form, no loop, no array. Above
:data:`UNROLL_MAX` states the same sums run as loops over lists.

The forms are exact transcriptions: every term is kept (a zero entry times an infinite
coordinate is NaN here as in numpy), and the sums run in the order of the loops, so the
monitor, the offline simulator and the predictor, which all call them, agree to the last
bit.
"""
from __future__ import annotations

from operator import mul as _mul

import numpy as np

from lyapet_plant_sim.core.straight_line import (
    UNROLL_MAX,
    compile_function,
    matvec,
    row,
    terms_sum,
    unpack,
)

__all__ = ["PointForms", "UNROLL_MAX"]


class PointForms:
    """Closed forms of one sample for affine coordinates x = T p + c and V = x' P x: V(x),
    and for an affine loop F(x, u) = A x + B u also W(x, u) = x' M x + x' N u with
    M = 2 P A and N = 2 P B (eq. (w) with V'(x) = 2 P x). Lists of floats in and out.

    Parameters
    ----------
    T, c : ndarray
        The coordinate map.
    P : ndarray
        The quadratic form of V.
    loop : AffineLoop or None
        The loop's matrices (None: no closed form of W).

    Attributes
    ----------
    x : callable
        ``x(p)``: x = T p + c as a list (``p`` itself for the identity map).
    V : callable
        ``V(x)`` = x' P x.
    xV : callable
        ``xV(p)``: ``(x(p), V(x(p)))`` in one call.
    W : callable or None
        ``W(x, u)`` = x' M x + x' N u (None without an affine loop).
    U : callable or None
        ``U(x)`` = K x as a list, the loop's linear feedback (None without an affine
        loop); the design's own U to rounding (its K is the design's U at the unit
        vectors).
    M : list or None
        2 P A (None without an affine loop).
    """

    def __init__(self, T: np.ndarray, c: np.ndarray, P: np.ndarray, loop) -> None:
        n = len(c)
        T, c = np.asarray(T, dtype=float), np.asarray(c, dtype=float)
        P = np.asarray(P, dtype=float)
        identity = bool(T.shape == (n, n) and np.array_equal(T, np.eye(n)) and not np.any(c))
        scale = float(P[0, 0]) if np.array_equal(P, P[0, 0] * np.eye(n)) else None
        M = None if loop is None else 2.0 * P @ loop.A
        N = None if loop is None else 2.0 * P @ loop.B
        self.M = None if M is None else M.tolist()
        self.n = n
        self.U = None if loop is None else matvec(loop.K)
        if n <= UNROLL_MAX:
            self._unrolled(n, T, c, P, M, N, identity, scale)
        else:
            self._looped(T, c, P, M, N, identity, scale)

    def _unrolled(self, n, T, c, P, M, N, identity, scale) -> None:
        ps = [f"p{i}" for i in range(T.shape[1])]       # (more physical states than
        xs = [f"x{i}" for i in range(n)]                 # coordinates: a measured input)
        unpack_p, unpack_x = unpack(ps, "p"), unpack(xs, "x")
        if identity:
            x_lines = ["return p if type(p) is list else list(p)"]
            xv_pre = [unpack_p, *(f"{a} = {b}" for a, b in zip(xs, ps))]
            x_list = "p if type(p) is list else list(p)"
        else:
            rows = [f"{row(T[i], ps)} + {float(c[i])!r}" for i in range(n)]
            x_lines = [unpack_p, f"return [{', '.join(rows)}]"]
            xv_pre = [unpack_p, *(f"{a} = {r}" for a, r in zip(xs, rows))]
            x_list = f"[{', '.join(xs)}]"
        if scale is not None:
            v_expr = f"{scale!r}*({terms_sum([f'{a}*{a}' for a in xs])})"
        else:
            v_expr = terms_sum([f"{a}*({row(P[i], xs)})" for i, a in enumerate(xs)])
        self.x = compile_function("x", "p", x_lines)
        self.V = compile_function("V", "x", [unpack_x, f"return {v_expr}"])
        self.xV = compile_function("xV", "p", [*xv_pre, f"return {x_list}, {v_expr}"])
        if M is None:
            self.W = None
            return
        us = [f"u{k}" for k in range(N.shape[1])]
        unpack_u = unpack(us, "u")
        w_expr = terms_sum([f"{a}*(({row(M[i], xs)}) + ({row(N[i], us)}))"
                       for i, a in enumerate(xs)])
        self.W = compile_function("W", "x, u", [unpack_x, unpack_u, f"return {w_expr}"])

    def _looped(self, T, c, P, M, N, identity, scale) -> None:
        Tl, cl, Pl = T.tolist(), c.tolist(), P.tolist()

        def x(p):
            if identity:
                return p if type(p) is list else list(p)
            return [sum(map(_mul, row, p)) + ci for row, ci in zip(Tl, cl)]

        def V(x):
            if scale is not None:
                return scale * sum(map(_mul, x, x))
            return sum(xi * sum(map(_mul, row, x)) for xi, row in zip(x, Pl))

        self.x, self.V = x, V
        self.xV = lambda p: (lambda xs: (xs, V(xs)))(x(p))
        if M is None:
            self.W = None
            return
        Ml, Nl = M.tolist(), N.tolist()

        def W(x, u):
            return sum(xi * (sum(map(_mul, m, x)) + sum(map(_mul, nrow, u)))
                       for xi, m, nrow in zip(x, Ml, Nl))
        self.W = W
