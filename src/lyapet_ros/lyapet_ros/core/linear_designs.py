"""Quadratic CLF designs for the ``linear`` model x' = A x + B u (lyapet's own, not the
paper's): ``lqr`` (K and P from the continuous algebraic Riccati equation) and ``linear``
(a given K and P, checked).

Both use the feedback U(x) = -K x, the CLF V(x) = x' P x and the rate gamma(V) = lambda V of
an ES-CLF (eq. (es-clf)). With A_cl = A - B K,

    W(x, U(x)) = x' (A_cl' P + P A_cl) x <= -lambda* x' P x,

and the largest lambda* for which this holds for every x is minus the largest generalised
eigenvalue of the pencil (A_cl' P + P A_cl, P) (:func:`certified_rate`): computed, not
guessed. ``design_params.rate`` may ask for a smaller rate (0: lambda*). For LQR,
A_cl' P + P A_cl = -(Q + K' R K), so lambda* = lambda_min(P^-1 (Q + K' R K)) > 0.

The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import eigh, solve_continuous_are

from lyapet_plant_sim.core.models import LinearParams
from lyapet_plant_sim.core.params import ParameterError, param, validate
from lyapet_ros.core.designs import AffineLoop, CLFDesign
from lyapet_ros.core.rate import LinearRate, Rate

__all__ = ["LqrParams", "GivenLinearParams", "QuadraticDesign", "Lqr", "GivenLinear",
           "certified_rate", "lqr_gain", "check_stabilisable"]

Array = np.ndarray

_RATE_DOC = ("the decay rate lambda of gamma(V) = lambda V; 0: the largest rate the closed "
             "loop certifies (computed)")


@dataclass(frozen=True)
class LqrParams:
    """Parameters of the ``lqr`` design: the weights of the cost int x'Qx + u'Ru dt."""

    Q: tuple = param((), "state weight Q (n x n, row-major, symmetric positive "
                     "semi-definite; empty: the identity)")
    R: tuple = param((), "input weight R (m x m, row-major, symmetric positive definite; "
                     "empty: the identity)")
    rate: float = param(0.0, _RATE_DOC, low=0.0)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class GivenLinearParams:
    """Parameters of the ``linear`` design: a given gain and quadratic CLF."""

    K: tuple = param((), "the gain K of U(x) = -K x (m x n, row-major)")
    P: tuple = param((), "the CLF V(x) = x' P x (n x n, row-major, symmetric positive "
                     "definite)")
    rate: float = param(0.0, _RATE_DOC, low=0.0)

    def __post_init__(self) -> None:
        validate(self)


def _matrix(name: str, values: tuple, rows: int, cols: int, default: Array | None = None
            ) -> Array:
    """A row-major parameter as a rows x cols array (empty: ``default``), or refused."""
    if not values and default is not None:
        return default
    if len(values) != rows * cols:
        raise ParameterError(name, list(values), f"{rows}*{cols} = {rows * cols} numbers "
                             f"({rows} x {cols}, row-major)")
    return np.array(values, dtype=float).reshape(rows, cols)


def _symmetric(name: str, M: Array, definite: bool) -> Array:
    """``M`` symmetrised, refused unless symmetric and positive (semi-)definite."""
    scale = max(1.0, float(np.max(np.abs(M))))
    if np.max(np.abs(M - M.T)) > 1e-9 * scale:
        raise ParameterError(name, M.ravel().tolist(), "a symmetric matrix")
    M = 0.5 * (M + M.T)
    low = float(np.min(np.linalg.eigvalsh(M)))
    if low <= 0.0 if definite else low < -1e-12 * scale:
        raise ParameterError(name, M.ravel().tolist(), "a positive " + (
            "definite" if definite else "semi-definite") + f" matrix (smallest eigenvalue "
            f"{low:.6g})")
    return M


def certified_rate(A_cl: Array, P: Array) -> tuple[float, Array]:
    """lambda* = the largest lambda with x'(A_cl'P + P A_cl)x <= -lambda x'Px for all x,
    and the worst x (scaled to V(x) = x'Px = 1), where equality holds.

    lambda* is minus the largest eigenvalue of the symmetric-definite pencil
    (A_cl'P + P A_cl, P), x its eigenvector; lambda* > 0 exactly when V = x'Px decreases
    along every trajectory of x' = A_cl x.
    """
    S = A_cl.T @ P + P @ A_cl
    mu, vecs = eigh(0.5 * (S + S.T), P)
    x = vecs[:, -1]
    return -float(mu[-1]), x / np.sqrt(float(x @ P @ x))


def lqr_gain(A: Array, B: Array, Q: Array, R: Array) -> tuple[Array, Array]:
    """K = R^-1 B' P and P of the continuous algebraic Riccati equation
    A'P + PA - P B R^-1 B' P + Q = 0 (as ``control.lqr``).

    Raises
    ------
    ParameterError
        When the Riccati equation has no stabilising solution ((A, B) not stabilisable,
        or (Q, A) with an unobservable mode on the imaginary axis).
    """
    try:
        P = solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as e:
        raise ParameterError("design_params.Q", Q.ravel().tolist(),
                             f"weights for which the Riccati equation of (A, B) has a "
                             f"stabilising solution ({e})") from None
    P = 0.5 * (P + P.T)
    return np.linalg.solve(R, B.T @ P), P


def check_stabilisable(A: Array, B: Array) -> None:
    """Refuse an (A, B) that no gain stabilises (the PBH test: a mode of A with
    Re(lambda) >= 0 that no input reaches, rank [A - lambda I, B] < n).

    Raises
    ------
    ParameterError
        Naming ``model_params.B``.
    """
    n = A.shape[0]
    scale = max(1.0, float(np.max(np.abs(A))), float(np.max(np.abs(B), initial=0.0)))
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-12 * scale:
            continue
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] <= 1e-9 * scale:
            raise ParameterError("model_params.B", B.ravel().tolist(), "an input matrix "
                                 "that can stabilise the plant: (A, B) is not stabilisable "
                                 f"(the mode lambda = {lam:.4g} of A does not decay and no "
                                 "input reaches it), so no feedback stabilises it and "
                                 "design lqr has no solution")


class QuadraticDesign(CLFDesign):
    """V(x) = x' P x, U(x) = -K x and gamma(V) = lambda V for x' = A x + B u.

    Subclasses give K and P (:meth:`_gains`); the design checks that A - B K is Hurwitz,
    that P is symmetric positive definite and that V decreases at a certified rate.
    """

    model_name = "linear"

    def __init__(self, model_params: LinearParams, params: Any):
        A, B = model_params.A_matrix, model_params.B_matrix
        K, P = self._gains(A, B, params)
        self.P = _symmetric("design_params.P", P, definite=True)
        self.K = K
        A_cl = A - B @ K
        eig = np.linalg.eigvals(A_cl)
        if not np.max(eig.real) < 0.0:
            raise ParameterError("design_params.K", K.ravel().tolist(),
                                 "a gain with A - B K Hurwitz (its eigenvalues: "
                                 + ", ".join(f"{z:.4g}" for z in eig) + ")")
        self.lambda_star, worst = certified_rate(A_cl, self.P)
        if not self.lambda_star > 0.0:
            at = ", ".join(f"{k}={v:.6g}" for k, v in zip(model_params.names[0], worst))
            raise ParameterError("design_params.P", self.P.ravel().tolist(),
                                 "a P with V = x'Px decreasing along x' = (A - B K) x; it "
                                 f"is not gamma-stabilising for any rate: at x = ({at}), "
                                 f"V(x) = 1 and W(x, U(x)) = {-self.lambda_star:.6g} >= 0")
        if params.rate > self.lambda_star * (1.0 + 1e-12):
            raise ParameterError("design_params.rate", params.rate, f"0 <= rate <= "
                                 f"{self.lambda_star:.10g}, the rate the loop certifies")
        self._A, self._B = A, B
        super().__init__(model_params, params)
        self.coord_names = self.model.state_names

    def _gains(self, A: Array, B: Array, params: Any) -> tuple[Array, Array]:
        raise NotImplementedError

    def _make_rate(self) -> Rate:
        return LinearRate(self.params.rate or self.lambda_star)

    def V(self, x: Array) -> Array:
        """V(x) = x' P x."""
        x = np.asarray(x, dtype=float)
        return np.einsum("...i,ij,...j->...", x, self.P, x)

    def grad_V(self, x: Array) -> Array:
        """V'(x) = 2 P x."""
        return 2.0 * np.asarray(x, dtype=float) @ self.P

    def U(self, x: Array) -> Array:
        """U(x) = -K x."""
        return -np.asarray(x, dtype=float) @ self.K.T

    def F(self, x: Array, u: Array) -> Array:
        """F(x, u) = A x + B u."""
        return np.asarray(x, dtype=float) @ self._A.T + np.asarray(u, dtype=float) @ self._B.T

    def affine_loop(self) -> AffineLoop:
        return AffineLoop(self._A, self._B, -self.K)

    def quadratic_form(self) -> Array:
        return self.P


class Lqr(QuadraticDesign):
    """``lqr``: K = R^-1 B'P and V = x'Px from the continuous algebraic Riccati equation
    A'P + PA - P B R^-1 B' P + Q = 0; gamma(V) = lambda* V with
    lambda* = lambda_min(P^-1 (Q + K'RK)) (module notes)."""

    name = "lqr"
    params_type = LqrParams

    def _gains(self, A: Array, B: Array, params: LqrParams) -> tuple[Array, Array]:
        n, m = B.shape
        check_stabilisable(A, B)
        Q = _symmetric("design_params.Q", _matrix("design_params.Q", params.Q, n, n,
                                                  np.eye(n)), definite=False)
        R = _symmetric("design_params.R", _matrix("design_params.R", params.R, m, m,
                                                  np.eye(m)), definite=True)
        K, P = lqr_gain(A, B, Q, R)
        low = float(np.min(np.linalg.eigvalsh(P)))
        if not low > 1e-12 * max(1.0, float(np.max(np.abs(P)))):
            raise ParameterError("design_params.Q", Q.ravel().tolist(), "a state weight "
                                 "that makes V = x'Px positive definite: with this Q the "
                                 f"Riccati solution P is singular (smallest eigenvalue "
                                 f"{low:.3g}); Q must see every mode of A ((Q, A) "
                                 "observable), e.g. a positive definite Q")
        return K, P


class GivenLinear(QuadraticDesign):
    """``linear``: a given K (U(x) = -K x) and P (V = x'Px), checked: A - B K Hurwitz, P
    symmetric positive definite, and the decay rate lambda* they certify positive."""

    name = "linear"
    params_type = GivenLinearParams

    def _gains(self, A: Array, B: Array, params: GivenLinearParams) -> tuple[Array, Array]:
        n, m = B.shape
        return (_matrix("design_params.K", params.K, m, n),
                _matrix("design_params.P", params.P, n, n))
