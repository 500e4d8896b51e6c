"""The paper's assumptions, checked before a run, not taken on trust.

On the sublevel set B(x0) = {x : V(x) <= V(x0)} (eq. (b), the set the dwell machinery
works on), a dense sample -- a scrambled Sobol design mapped into the set, plus Sobol
directions on its boundary (:func:`lyapet_ros.core.sublevel.sobol_sample`: the sample the
dwell-time estimates of a system without a quadratic V start from), plus x0 itself -- is
checked for

* V positive definite: V(x) > 0 at every sampled x != 0 (and V(0) = 0);
* the gamma-stabilising condition of eq. (inf-u-gamma) for the design's feedback:
  W(x, U(x)) <= -gamma(V(x)), eq. (w), to a relative tolerance ``rtol`` of rounding.

:func:`check_assumptions` returns what it found, the worst point included (the largest
W(x, U(x)) + gamma(V(x)) relative to gamma(V(x))); :func:`require_assumptions` raises
:class:`AssumptionError`, one line giving x, W and -gamma(V), when a condition fails.
A sample is evidence, not a proof: a violation is certain, a pass is a pass on these
points.

The paper's feedback maps into the plant's input set (eq. (syst): u in U). With actuator
limits, :func:`check_limits` checks U(x) within ``[u_min, u_max]`` at x0 and on B(x0)
(in closed form for U(x) = U(0) + K x and V = x'Px: U_i ranges over U_i(0) +- sqrt(V(x0)
k_i P^-1 k_i')); :func:`limits_warning` says, with the numbers, where U leaves them: there
a control acts saturated (docs/saturation.md). The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lyapet_plant_sim.core.actuator import ActuatorLimits
from lyapet_plant_sim.core.params import ParameterError
from lyapet_ros.core import sublevel
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.linear_designs import certified_rate
from lyapet_ros.core.rate import LinearRate

__all__ = ["AssumptionCheck", "AssumptionError", "check_assumptions", "require_assumptions",
           "LimitCheck", "check_limits", "limits_warning"]


class AssumptionError(ParameterError):
    """The design fails an assumption of the theory on B(x0): one line naming it, the
    worst point, W and -gamma(V) (a :class:`ParameterError`, so every command and node
    exits 2 with the line)."""

    def __init__(self, message: str):
        ValueError.__init__(self, message)
        self.name, self.value, self.allowed = "x0", None, message

    def __reduce__(self):
        return type(self), (str(self),)


@dataclass(frozen=True)
class AssumptionCheck:
    """What :func:`check_assumptions` found on B(x0).

    Attributes
    ----------
    points : int
        Points checked (x0, the interior design and the boundary).
    V_star : float
        V(x0), the level of B(x0).
    x : ndarray
        The worst point, in design coordinates.
    W : float
        W(x, U(x)) there.
    minus_gamma_V : float
        -gamma(V(x)) there.
    excess : float
        (W + gamma(V)) / gamma(V) there: <= 0 where eq. (inf-u-gamma) holds.
    V_positive : bool
        V(x) > 0 at every sampled x != 0.
    V_min_x : ndarray
        The sampled x != 0 with the smallest V(x) / |x|^2.
    ok : bool
        Both conditions hold on the sample (to ``rtol``).
    skipped : str
        Why nothing was checked (V(x0) not finite: no set to sample), else ``""``.
    exact : bool
        Decided in closed form (a linear loop, V = x'Px, gamma = kappa V), not on a sample.
    """

    points: int
    V_star: float
    x: np.ndarray
    W: float
    minus_gamma_V: float
    excess: float
    V_positive: bool
    V_min_x: np.ndarray
    ok: bool
    skipped: str = ""
    exact: bool = False


def check_assumptions(design: CLFDesign, p0: np.ndarray, interior: int = 4096,
                      boundary: int = 1024, seed: int = 0, rtol: float = 1e-9,
                      closed_form: bool = True) -> AssumptionCheck:
    """Check V > 0 and W(x, U(x)) <= -gamma(V(x)) (eq. (inf-u-gamma)) on B(x0).

    Parameters
    ----------
    design : CLFDesign
    p0 : array_like
        The initial state, in physical coordinates.
    interior, boundary : int
        Sample sizes (rounded up to powers of two).
    seed : int
        Scrambling seed of the Sobol designs.
    rtol : float
        W + gamma(V) up to ``rtol`` max(|W|, gamma(V)) counts as rounding, not a violation.
    closed_form : bool
        Decide a linear loop with V = x'Px and gamma = kappa V exactly, by an eigenvalue
        (:func:`_closed_form`; no sample); False samples it like any other design.
    """
    x0 = np.asarray(design.to_design(np.asarray(p0, dtype=float)), dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):    # a far-out x0: V = inf, said
        V_star = float(design.V(x0))
    if not np.isfinite(V_star):
        return AssumptionCheck(0, V_star, x0, np.nan, np.nan, np.nan, True, x0, True,
                               skipped=f"V(x0) = {V_star:g} is not finite")
    exact = _closed_form(design, x0, V_star, rtol) if closed_form else None
    if exact is not None:
        return exact
    if V_star <= 0.0:                 # x0 at the equilibrium: B(x0) = {0}, nothing to check
        return AssumptionCheck(0, V_star, x0, np.nan, np.nan, np.nan, True, x0, True,
                               skipped=f"V(x0) = {V_star:g}: x0 is the equilibrium")
    X = np.vstack([x0[None, :], sublevel.sobol_sample(design, V_star, interior, boundary,
                                                     seed)])
    X = X[np.linalg.norm(X, axis=1) > 0]
    V = np.asarray(design.V(X), dtype=float)
    g = np.asarray(design.gamma(np.maximum(V, 0.0)), dtype=float)
    W = np.asarray(design.W(X, design.U(X)), dtype=float)
    scale = np.maximum(np.maximum(np.abs(W), g), np.finfo(float).tiny)
    excess = np.where(np.isfinite(W + g), (W + g) / scale, np.inf)
    i = int(np.argmax(excess))
    r2 = (X * X).sum(axis=1)
    j = int(np.argmin(np.where(r2 > 0, V / r2, np.inf)))
    V_pos = bool(np.all(V > 0)) and float(design.V(np.zeros_like(x0))) == 0.0
    return AssumptionCheck(points=len(X), V_star=V_star, x=X[i], W=float(W[i]),
                           minus_gamma_V=-float(g[i]), excess=float(excess[i]),
                           V_positive=V_pos, V_min_x=X[j],
                           ok=V_pos and bool(excess[i] <= rtol))


def _closed_form(design: CLFDesign, x0: np.ndarray, V_star: float, rtol: float
                 ) -> AssumptionCheck | None:
    """The check in closed form for a linear loop F(x, U(x)) = A_cl x with V = x'Px and
    gamma(V) = kappa V: W + gamma(V) = x'(A_cl'P + P A_cl + kappa P)x is homogeneous, so it
    holds on B(x0) iff the largest eigenvalue mu of the pencil (A_cl'P + P A_cl + kappa P,
    P) is <= 0; its eigenvector, scaled onto the boundary of B(x0), is the worst point."""
    loop, P = design.affine_loop(), design.quadratic_form()
    if loop is None or P is None or not isinstance(design.rate, LinearRate):
        return None
    kappa = design.rate.kappa
    low = float(np.min(np.linalg.eigvalsh(P)))
    if not low > 0:
        v = np.linalg.eigh(P)[1][:, 0]
        return AssumptionCheck(0, V_star, v, np.nan, np.nan, np.nan, False, v, False,
                               exact=True)
    # the pencil's top eigenvalue is kappa - lambda*, with lambda* the certified rate
    lam, unit = certified_rate(loop.A_cl, P)
    x = unit * np.sqrt(max(V_star, 0.0))                 # V(unit) = 1: onto the boundary
    W, g = -lam * V_star, kappa * V_star
    # on the worst ray (W + gamma) / max(|W|, gamma) = (kappa - lambda*) / max(lambda*,
    # kappa), whatever the scale
    excess = (kappa - lam) / max(abs(lam), kappa)
    return AssumptionCheck(0, V_star, x, W, -g, excess, True, np.linalg.eigh(P)[1][:, 0],
                           excess <= rtol, exact=True)


def require_assumptions(design: CLFDesign, p0: np.ndarray, hint: str = "",
                        **options) -> AssumptionCheck:
    """:func:`check_assumptions`, raising :class:`AssumptionError` when one fails
    (``hint``, e.g. ``"--no-check runs anyway"``, ends the line).

    Raises
    ------
    AssumptionError
        One line: which condition, the worst point x (design coordinates), W(x, U(x)) and
        -gamma(V(x)) there, and how many points were checked.
    """
    c = check_assumptions(design, p0, **options)
    names = design.coord_names
    how = "in closed form" if c.exact else f"of {c.points} points checked"
    if not c.V_positive:
        x = _point(names, c.V_min_x)
        raise AssumptionError(f"design '{design.name}': V is not positive definite on B(x0): "
                              f"V(x) = {float(design.V(c.V_min_x)):.6g} at x = {x} ({how})"
                              + (f"; {hint}" if hint else ""))
    if not c.ok:
        raise AssumptionError(
            f"design '{design.name}' is not gamma-stabilising on B(x0) (eq. (inf-u-gamma)): "
            f"W(x, U(x)) = {c.W:.6g} > -gamma(V(x)) = {c.minus_gamma_V:.6g} at x = "
            f"{_point(names, c.x)}, the worst " + ("direction, in closed form" if c.exact
                                                   else f"of {c.points} points checked")
            + (f"; {hint}" if hint else ""))
    return c


def _point(names, x: np.ndarray) -> str:
    return "(" + ", ".join(f"{k}={v:.6g}" for k, v in zip(names, x)) + ")"


@dataclass(frozen=True)
class LimitCheck:
    """What :func:`check_limits` found: U(x) against the actuator's limits on B(x0).

    Attributes
    ----------
    U_x0 : ndarray
        U(x0), the first control.
    x0_inside : bool
        U(x0) is within the limits.
    x : ndarray
        The point of B(x0) where U leaves the limits by the most (design coordinates).
    U : ndarray
        U(x) there.
    excess : float
        By how much, in the inputs' units (<= 0: inside, everywhere checked).
    points : int
        Points checked (0: in closed form).
    exact : bool
        Decided in closed form.
    """

    U_x0: np.ndarray
    x0_inside: bool
    x: np.ndarray
    U: np.ndarray
    excess: float
    points: int
    exact: bool

    @property
    def inside(self) -> bool:
        """U stays within the limits at x0 and on every point of B(x0) checked."""
        return self.x0_inside and self.excess <= 0.0


def _excess(limits: ActuatorLimits, U: np.ndarray) -> np.ndarray:
    """How far each row of U lies outside the limits (<= 0 inside)."""
    lo, hi = np.array(limits.u_min), np.array(limits.u_max)
    return np.max(np.maximum(U - hi, lo - U), axis=-1)


def check_limits(design: CLFDesign, p0: np.ndarray, limits: ActuatorLimits,
                 interior: int = 4096, boundary: int = 1024, seed: int = 0) -> LimitCheck:
    """U(x) within the actuator's limits at x0 and on B(x0) = {V <= V(x0)}: in closed form
    for a linear feedback with V = x'Px, else on the sample :func:`check_assumptions` uses
    (x0, a Sobol design of the set and its boundary)."""
    x0 = np.asarray(design.to_design(np.asarray(p0, dtype=float)), dtype=float)
    U0 = np.asarray(design.U(x0), dtype=float).reshape(-1)
    inside0 = not limits.saturates(U0)
    with np.errstate(over="ignore", invalid="ignore"):
        V_star = float(design.V(x0))
    loop, P = design.affine_loop(), design.quadratic_form()
    if loop is not None and P is not None and np.isfinite(V_star):
        c = np.asarray(design.U(np.zeros_like(x0)), dtype=float).reshape(-1)
        Pinv_k = np.linalg.solve(P, loop.K.T)                # columns P^-1 k_i'
        r = np.sqrt(np.maximum(V_star * np.einsum("ij,ji->i", loop.K, Pinv_k), 0.0))
        lo, hi = np.array(limits.u_min), np.array(limits.u_max)
        over = np.stack([c + r - hi, lo - (c - r)])          # (2, m): above, below
        side, i = np.unravel_index(int(np.argmax(over)), over.shape)
        # k_i x is largest on B(x0) at x = V(x0) P^-1 k_i' / r_i (smallest at -x)
        x = ((1.0 if side == 0 else -1.0) * V_star * Pinv_k[:, i] / r[i] if r[i] > 0
             else np.zeros_like(x0))
        U = np.asarray(design.U(x), dtype=float).reshape(-1)
        return LimitCheck(U0, inside0, x, U, float(over[side, i]), 0, True)
    X = x0[None, :]
    if np.isfinite(V_star):
        X = np.vstack([X, sublevel.sobol_sample(design, V_star, interior, boundary, seed)])
    U = np.asarray(design.U(X), dtype=float).reshape(len(X), -1)
    ex = np.where(np.all(np.isfinite(U), axis=1), _excess(limits, U), -np.inf)
    j = int(np.argmax(ex))
    return LimitCheck(U0, inside0, X[j], U[j], float(ex[j]), len(X), False)


def limits_warning(design: CLFDesign, p0: np.ndarray, limits: ActuatorLimits
                   ) -> str | None:
    """One line, with the numbers, when U leaves the actuator's limits at x0 or on B(x0)
    (:func:`check_limits`); None when it stays within them."""
    c = check_limits(design, p0, limits)
    if c.inside:
        return None
    names = design.model.input_names
    where = ("the worst direction, in closed form" if c.exact
             else f"the worst of {c.points} points checked")
    on_set = (f"on B(x0) = {{V <= V(x0)}} U reaches {_point(names, c.U)} at x = "
              f"{_point(design.coord_names, c.x)}, {where}")
    if not c.x0_inside:
        return (f"actuator limits {limits.describe()}: U(x0) = {_point(names, c.U_x0)} "
                f"leaves them, so u0 acts saturated and the decay bound is not guaranteed "
                f"(docs/saturation.md); {on_set}")
    return (f"actuator limits {limits.describe()}: U(x0) = {_point(names, c.U_x0)} is "
            f"within them, but the theory does not keep U there: {on_set}; a control "
            f"outside them acts saturated, and the run then says the decay bound is not "
            f"guaranteed (docs/saturation.md)")
