"""Dwell-time machinery of Appendix A: kappa, nu, M, mu, rho, tau(x), tau_min, tau^0.

On the sublevel set B(x*) = {x : V(x) <= V(x*)} (eq. b):

* kappa(x*): Lipschitz constant of F(., U(x*)) on B(x*), eq. (kappa);
* nu(x*): Lipschitz constant of V' on B(x*), eq. (nu);
* M(x*): sup over B(x*) \\ {0} of (|V'| |Fbar| + |Fbar|^2) / |V' Fbar| with
  Fbar(x) = F(x, U(x)), eq. (non-degen1). Taking the sup over B(x*) makes M valid at
  every point of B(x*) and non-decreasing in V(x*), as the predicate P of eq.
  (trigger-periodic) needs;
* mu(x*) = sqrt(e) max{kappa, nu (1 + kappa sqrt(e))}, eq. (def-mu);
* rho(x*) = max over 0 <= v <= V(x*) of max{0, -gamma'(v)}, eq. (tau1). The paper prints
  min{0, -gamma'(v)}, which is never positive and would make the C^1 branch vacuous; its
  proof uses -gamma' <= rho, i.e. the max. For non-decreasing gamma, rho = 0.

For a design with a linear closed loop (:meth:`CLFDesign.affine_loop`) and a quadratic
V = x'Px the values are exact: F(., u) is affine, so kappa is the spectral norm of A;
nu = 2 lambda_max(P); and M, the sup of a degree-0 homogeneous ratio, is taken over the unit
sphere. Otherwise they are estimated over B(x*) (a ball, an ellipsoid or any star-shaped
sublevel set: :mod:`lyapet_ros.core.sublevel`) by sampling plus local optimisation and
labelled ``"estimate"`` -- a number, not a bound -- everywhere they are shown.

:class:`TauTable` tabulates them over the sublevel sets of B(x0) once, before a run, for
the scheduled and periodic strategies. The module is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from lyapet_ros.core import sublevel
from lyapet_ros.core.designs import CLFDesign

__all__ = ["DwellConstants", "dwell_constants", "exact_constants", "estimate_constants",
           "mu_of", "tau", "tau_tilde", "tau_hat", "tau_min", "tau0", "TauTable", "SQRT_E"]

SQRT_E = math.sqrt(math.e)


@dataclass(frozen=True)
class DwellConstants:
    """kappa, nu, M and rho on B(x*), and whether they are bounds or estimates."""

    kappa: float
    nu: float
    M: float
    rho: float
    kind: str          # "bound" (exact or proven) or "estimate" (numerical)

    @property
    def mu(self) -> float:
        """mu(x*) of eq. (def-mu)."""
        return mu_of(self.kappa, self.nu)


def mu_of(kappa: float, nu: float) -> float:
    """mu = sqrt(e) max{kappa, nu (1 + kappa sqrt(e))}, eq. (def-mu)."""
    return SQRT_E * max(kappa, nu * (1.0 + kappa * SQRT_E))


def m_ratio(design: CLFDesign, x: np.ndarray) -> np.ndarray:
    """(|V'| |Fbar| + |Fbar|^2) / |V' Fbar| at each x != 0 (the integrand of eq. non-degen1)."""
    x = np.atleast_2d(x)
    g = design.grad_V(x)
    F = design.F(x, design.U(x))
    ng, nF = np.linalg.norm(g, axis=-1), np.linalg.norm(F, axis=-1)
    w = np.abs((g * F).sum(axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(w > 0, (ng * nF + nF * nF) / w, np.inf)


def _jacobian(fun, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobians of ``fun`` at each row of ``x``: shape (N, m, n)."""
    N, n = x.shape
    cols = []
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps * max(1.0, float(np.max(np.abs(x))) if x.size else 1.0)
        cols.append((fun(x + e) - fun(x - e)) / (2 * e[j]))
    return np.stack(cols, axis=-1)


def _sup_over_set(f, radius, n: int, rng: np.random.Generator, samples: int,
                  exclude_zero: bool = False, inside=None, pts=None) -> float:
    """sup of a scalar function over a star-shaped set given by its ``radius(d)`` along
    unit directions (rows of d): sampling (random, or the points ``pts``), then
    Nelder-Mead, which projects its points onto the set along their rays, or, given
    ``inside(y)`` (where the radius costs a bisection), rejects the points outside."""
    if pts is None:
        d = rng.normal(size=(samples, n))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        R = radius(d)[:, None]
        r = R * rng.uniform(0, 1, size=(samples, 1)) ** (1.0 / n)
        pts = np.vstack([d * r, d[: samples // 4] * R[: samples // 4]])   # inside, edge
    else:
        R = np.linalg.norm(pts, axis=1)
    if exclude_zero:
        pts = pts[np.linalg.norm(pts, axis=1) > 1e-9 * max(float(np.max(R)), 1e-300)]
    vals = np.asarray(f(pts), dtype=float)
    best = float(np.max(vals))
    if best >= UNBOUNDED:
        return best
    scale = float(np.max(R))
    for i in np.argsort(vals)[-3:]:
        def neg(y):
            ny = np.linalg.norm(y)
            if inside is not None:
                if not inside(y):
                    return 1e300                         # outside: the worst value
            elif ny > 0:                                 # project onto the set
                ry = float(radius((y / ny)[None, :])[0])
                y = y if ny <= ry else y * (ry / ny)
            if exclude_zero and np.linalg.norm(y) == 0:
                return 0.0
            v = float(np.asarray(f(y[None, :]))[0])
            if v >= UNBOUNDED:
                raise _Unbounded(v)
            return -v
        try:
            res = minimize(neg, pts[i], method="Nelder-Mead", options={
                "xatol": 1e-9 * max(scale, 1e-12), "fatol": 1e-12, "maxiter": 400})
        except _Unbounded as e:
            return e.value
        best = max(best, -float(res.fun))
    return best


def _unit_ball(d: np.ndarray) -> np.ndarray:
    return np.ones(len(d))


#: a sup estimate that reaches this is taken as unbounded on the ball and not refined
#: further (the relay's M grows like 1 / |x| at the origin: Assumption 4 fails there)
UNBOUNDED = 1e12


class _Unbounded(Exception):
    def __init__(self, value: float):
        self.value = value


def estimate_constants(design: CLFDesign, x_star: np.ndarray, samples: int = 4000,
                       seed: int = 0) -> DwellConstants:
    """Numerical estimates of kappa, nu, M, rho over B(x*) (labelled ``"estimate"``).

    B(x*) is sampled through its radius along each direction
    (:func:`lyapet_ros.core.sublevel.level_radius`): a ball for V = c |x|^2, an ellipsoid
    for V = x'Px, any star-shaped sublevel set otherwise. Without a quadratic V (a user's
    system) the sample is the scrambled Sobol design of the assumption check
    (:func:`lyapet_ros.core.sublevel.sobol_sample`), the same points on B(x0).
    """
    x_star = np.asarray(x_star, dtype=float)
    Vs = float(design.V(x_star))
    n = x_star.size
    rng = np.random.default_rng(seed)
    u_star = design.U(x_star)
    if Vs == 0.0:
        return DwellConstants(0.0, 0.0, 0.0, 0.0, "estimate")

    def radius(d):
        return sublevel.level_radius(design, Vs, d)
    quadratic = design.quadratic_form() is not None
    inside = None if quadratic else (lambda y: float(design.V(y)) <= Vs)
    pts = None if quadratic else sublevel.sobol_sample(design, Vs, samples, samples // 4)
    kappa = _sup_over_set(lambda x: np.linalg.norm(
        _jacobian(lambda y: design.F(y, np.broadcast_to(u_star, y.shape[:-1] + u_star.shape)),
                  x), ord=2, axis=(1, 2)), radius, n, rng, samples, inside=inside, pts=pts)
    nu = _sup_over_set(lambda x: np.linalg.norm(_jacobian(design.grad_V, x), ord=2,
                                                axis=(1, 2)), radius, n, rng, samples // 4,
                       inside=inside, pts=pts)
    M = _sup_over_set(lambda x: m_ratio(design, x), radius, n, rng, samples, exclude_zero=True,
                      inside=inside, pts=pts)
    return DwellConstants(kappa, nu, M, rho_of(design, Vs), "estimate")


def rho_of(design: CLFDesign, V_star: float, grid: int = 2001) -> float:
    """rho(x*) = max over [0, V(x*)] of max{0, -gamma'(v)}, eq. (tau1) (see module notes)."""
    if design.rate.is_nondecreasing:
        return 0.0
    v = np.linspace(0.0, V_star, grid)
    return float(np.max(np.maximum(0.0, -np.asarray(design.rate.gamma_prime(v)))))


_M_SPHERE: dict = {}     # memo of the pure sup over the unit sphere, per design and params


def exact_constants(design: CLFDesign) -> DwellConstants | None:
    """Exact kappa, nu, M (valid on every B(x*)) for a linear closed loop with a quadratic
    V = x'Px, else None.

    kappa = |A|_2 (F(., u) = A x + B u), nu = 2 lambda_max(P) (V' = 2 P x), and M is the
    sup over the unit sphere of the degree-0 homogeneous ratio of eq. (non-degen1) with
    Fbar = A_cl x (dense sampling plus local refinement).
    """
    loop, P = design.affine_loop(), design.quadratic_form()
    if loop is None or P is None:
        return None
    key = (type(design).__name__, design.params, design.model_params)
    if key not in _M_SPHERE:
        _M_SPHERE[key] = _sup_over_set(lambda x: m_ratio(design, x), _unit_ball,
                                       loop.A.shape[0], np.random.default_rng(0), 20000,
                                       exclude_zero=True)
    return DwellConstants(float(np.linalg.norm(loop.A, 2)),
                          2.0 * float(np.max(np.linalg.eigvalsh(P))), _M_SPHERE[key], 0.0,
                          "bound")


def dwell_constants(design: CLFDesign, x_star: np.ndarray) -> DwellConstants:
    """The design's exact constants if it has them, else numerical estimates on B(x*)."""
    exact = exact_constants(design)
    return exact if exact is not None else estimate_constants(design, x_star)


def tau_tilde(c: DwellConstants, sigma: float) -> float:
    """tau~_sigma(x*) = min{(1 - sigma)^2 / (mu^2 M^2), 1 / (1 + 2 kappa)}, eq. (tau)."""
    if c.M == 0.0 or c.mu == 0.0:
        return 1.0 / (1.0 + 2.0 * c.kappa)
    if not math.isfinite(c.M):
        return 0.0
    return min((1.0 - sigma) ** 2 / (c.mu ** 2 * c.M ** 2), 1.0 / (1.0 + 2.0 * c.kappa))


def tau_hat(c: DwellConstants, sigma: float) -> float:
    """tau^_sigma = min(tau~_{sigma_0}, (sigma_0 - sigma) / (sigma (2 - sigma_0) rho)).

    Eq. (tau1), with sigma_0 = (1 + sigma) / 2.
    """
    s0 = 0.5 * (1.0 + sigma)
    second = math.inf if c.rho == 0 else (s0 - sigma) / (sigma * (2.0 - s0) * c.rho)
    return min(tau_tilde(c, s0), second)


def tau(design: CLFDesign, x_star: np.ndarray, sigma: float,
        constants: DwellConstants | None = None) -> float:
    """tau(x*) of eq. (tau-final): tau~ for non-decreasing gamma, tau^ otherwise."""
    x_star = np.asarray(x_star, dtype=float)
    if float(design.V(x_star)) == 0.0:
        return math.inf
    c = constants or dwell_constants(design, x_star)
    return tau_tilde(c, sigma) if design.rate.is_nondecreasing else tau_hat(c, sigma)


def tau_min(design: CLFDesign, x0: np.ndarray, sigma: float, samples: int = 64,
            seed: int = 1) -> float:
    """tau_min(x0) = inf over B(x0) of tau(x), eq. (tau-min).

    The constants are sups over B(x*), so nu, M and rho depend on V(x*) alone and grow
    with it; kappa also depends on u* = U(x*), unless the input enters F additively
    through a constant matrix (F(x, u1) - F(x, u2) the same at every x), as in every
    design here. Then tau(x) is a non-increasing function of V(x) and the infimum is
    tau(x0) itself; otherwise it is taken over x0 and points of B(x0), on its boundary
    and inside.
    """
    x0 = np.asarray(x0, dtype=float)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(samples, x0.size))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    R = sublevel.level_radius(design, float(design.V(x0)), d)[:, None]
    pts = np.vstack([x0, d * R, d * R * rng.uniform(0.05, 1, size=(samples, 1))])
    if _level_only(design, x0, pts):
        return tau(design, x0, sigma)
    return min(tau(design, p, sigma) for p in pts)


def _level_only(design: CLFDesign, x0: np.ndarray, pts: np.ndarray) -> bool:
    """Whether the constants on B(x*) depend on V(x*) alone: exact ones do; estimated
    ones when F(x, U(x0)) - F(x, 0) is the same at the points ``pts`` (to rounding), so
    that the Jacobian of F(., u*) in kappa does not depend on u*."""
    if exact_constants(design) is not None:
        return True
    u1 = np.asarray(design.U(x0), dtype=float)
    D = design.F(pts, np.broadcast_to(u1, pts.shape[:-1] + u1.shape)) - design.F(
        pts, np.zeros(pts.shape[:-1] + u1.shape))
    return bool(np.all(np.abs(D - D[0]) <= 1e-9 * max(1.0, float(np.max(np.abs(D))))))


def tau0(design: CLFDesign, x_star: np.ndarray, sigma: float, sigma_t: float, K: float,
         constants: DwellConstants | None = None) -> float:
    """tau^0(x*) of Lemma 3: eq. (tau2) for non-decreasing gamma, eq. (tau2+) otherwise.

    Parameters
    ----------
    sigma_t : float
        sigma~ in (sigma, 1) of the predicate P, eq. (trigger-periodic).
    K : float
        K > 1 of the predicate P.
    """
    x_star = np.asarray(x_star, dtype=float)
    if float(design.V(x_star)) == 0.0:
        return math.inf
    c = constants or dwell_constants(design, x_star)

    def bar(s: float) -> float:
        first = (math.inf if c.M == 0 or c.mu == 0 else
                 (0.0 if not math.isfinite(c.M) else
                  (sigma_t - s) ** 2 / (K ** 2 * c.mu ** 2 * c.M ** 2 * sigma_t ** 2)))
        return min(first, 1.0 / (1.0 + 2.0 * c.kappa))

    if design.rate.is_nondecreasing:
        return bar(sigma)
    s1 = 0.5 * (sigma_t + sigma)
    second = math.inf if c.rho == 0 else (s1 - sigma) / (sigma * (2 * sigma_t - s1) * c.rho)
    return min(bar(s1), second)


class TauTable:
    """tau(x) and M(x) as functions of V(x), tabulated on a grid of sublevel sets.

    Valid when F(x, u) = f(x) + B u with a constant B (the Lipschitz constant of
    F(., u*) then does not depend on u*), as in every design here with constant tau:
    kappa, nu, M, rho over B(x*) depend on V(x*) only and grow with it, so the value
    on the next larger grid level is a conservative stand-in for any V in between.
    Built once before a run (estimates cost seconds); V above the top level ``V_max``
    is outside B(x0) and takes the top level's constants.
    """

    def __init__(self, design: CLFDesign, V_max: float, levels: int = 25,
                 decades: float = 12.0):
        self.design = design
        self.V = V_max * np.logspace(0.0, -decades, levels)          # decreasing
        self.constants = [dwell_constants(design, sublevel.level_point(design, v))
                          for v in self.V]
        self.kind = "bound" if all(c.kind == "bound" for c in self.constants) else "estimate"

    def _index(self, V: float) -> int:
        # the smallest grid level >= V (conservative); V above the top is extrapolated
        i = int(np.searchsorted(-self.V, -V, side="right")) - 1
        return max(i, 0)

    def constants_for(self, V: float) -> DwellConstants:
        """Constants valid on B(x) for any x with V(x) = V."""
        return self.constants[self._index(V)]

    def tau(self, V: float, sigma: float) -> float:
        """tau(x) of eq. (tau-final) for V(x) = V."""
        if V <= 0:
            return math.inf
        c = self.constants_for(V)
        return (tau_tilde(c, sigma) if self.design.rate.is_nondecreasing
                else tau_hat(c, sigma))

    def tau0(self, V: float, sigma: float, sigma_t: float, K: float) -> float:
        """tau^0(x) of eqs. (tau2)/(tau2+) for V(x) = V."""
        return tau0(self.design, sublevel.level_point(self.design, V), sigma, sigma_t, K,
                    self.constants_for(V))
