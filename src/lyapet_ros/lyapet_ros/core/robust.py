"""The robust event rule: a known rate down to an ultimate level under declared bounds on
measurement noise, disturbance and model mismatch (lyapet's own extension, argued in
docs/robustness.md, section 3; not in the paper).

For a design with an affine loop in design coordinates (x' = A x + B u, U(x) = K x),
V(x) = x'Px and gamma(V) = kappa V, and declared bounds (the physical noise bound b per
state component, the disturbance bound wbar per component of w, the mismatch bound mu on
abs(f - f_model)), :func:`robust_constants` computes, in the P-norm abs(x)_P = sqrt(V):

* eps_P, delta_P: what the noise does to x and what disturbance and mismatch add to x',
  eq. (rob-eps);
* r_1: how far the true state is from the model's prediction from the measurement over one
  sample interval, eq. (rob-r);
* s_reg: below abs(x_hat)_P = s_reg the rule does not fire for the rate (space
  regularisation); above it a fresh control keeps the tightened margin negative for J
  samples, so events fired there are at least J h apart, eq. (rob-sreg);
* V_ult: the ultimate level of the practical certificate
  V(x(t)) <= max(Gamma^-1(Gamma(V(x(s))) - sigma (t - s)), V_ult), eq. (rob-ult).

:func:`tightening` is what the rule adds to the event margin at the predicted window's
points, eq. (rob-R); :func:`robust_fires` is its decision, eq. (rob-fire). With every bound
0 the rule is not used: the sample-aware rule is the robust rule at zero bounds. The module
is ROS-free.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm

from lyapet_plant_sim.core.models import get_model
from lyapet_plant_sim.core.params import ParameterError, param, validate
from lyapet_plant_sim.core.perturbation import disturbance_matrix
from lyapet_plant_sim.core.playout import playout_delay
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.rate import LinearRate

__all__ = ["DeclaredBounds", "RobustConstants", "robust_constants", "tightening",
           "robust_fires", "declared", "robust_for", "exceeded", "with_robust",
           "TAU_POINTS"]

#: grid points per sample period of the closed-form bounds over [0, J h]
TAU_POINTS = 16


@dataclass(frozen=True)
class DeclaredBounds:
    """The bounds the monitor is told: what the real plant may add to its model."""

    noise_bound: tuple = param((), "the robust rule (docs/robustness.md): the declared bound "
                               "of the measurement noise on each state component, in its "
                               "units (empty: none)", low=0.0)
    disturbance_bound: float = param(0.0, "the robust rule: the declared bound of each "
                                     "component of the disturbance w in x' = f(x, u) + E w "
                                     "(the ACC's: the lead's speed less v0 [m/s])", low=0.0)
    mismatch_bound: float = param(0.0, "the robust rule: the declared bound of |f - "
                                  "f_model| (Euclidean, physical units per second) on the "
                                  "run's sublevel set", low=0.0)
    robust_dwell: int = param(2, "the robust rule: J, the samples a control fired above the "
                              "regularisation level s_reg is kept at least (its guaranteed "
                              "inter-event time is J h)", low=1, high=1000)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def active(self) -> bool:
        """Whether any bound is declared (else the sample-aware rule runs)."""
        return any(b > 0 for b in self.noise_bound) or (self.disturbance_bound > 0
                                                         or self.mismatch_bound > 0)


@dataclass(frozen=True)
class RobustConstants:
    """The robust rule's constants for one design, sample period and sigma (module
    docstring); ``useful`` is False with ``why`` when the bounds leave no guarantee."""

    h: float
    J: int
    eps_P: float
    delta_P: float
    r1: float
    s_reg: float
    V_ult: float
    eta_p: float
    H: np.ndarray
    PB: np.ndarray
    Pih: np.ndarray
    useful: bool = True
    why: str = ""

    @property
    def V_reg(self) -> float:
        """s_reg^2: the level of V(x_hat) below which no event fires for the rate."""
        return self.s_reg ** 2

    @property
    def dwell(self) -> float:
        """J h: the guaranteed inter-event time of events fired above s_reg."""
        return self.J * self.h

    def describe(self) -> dict:
        """The constants a report gives (JSON-ready)."""
        return {"V_ult": _finite(self.V_ult), "V_reg": _finite(self.V_reg),
                "eps_P": self.eps_P, "delta_P": self.delta_P, "r1": self.r1,
                "dwell_s": self.dwell, "useful": self.useful, "why": self.why or None}


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def _lmax(M: np.ndarray) -> float:
    return float(np.max(np.linalg.eigvalsh(_sym(M))))


def _norm(M: np.ndarray) -> float:
    return float(np.linalg.norm(M, 2))


def robust_constants(design: CLFDesign, h: float, sigma: float, bounds: DeclaredBounds,
                     V0: float = math.inf, D: int = 0) -> RobustConstants:
    """The constants of eqs. (rob-eps)-(rob-ult) for ``design`` sampled at ``h``; with the
    delay-aware rule's D > 0 (a control acts D h after its stamp) the rule runs on the
    state predicted D h ahead, whose error eps_D = e^(lambda+ D h)(eps_P + D h delta_P)
    takes the measurement's place, eq. (rob-delay).

    Raises
    ------
    ParameterError
        Naming the first declared bound when the design has no affine loop, quadratic V
        or exponential rate (the closed forms need all three), or the noise bound has the
        wrong length.
    """
    loop, P, rate = design.affine_loop(), design.quadratic_form(), design.rate
    name = "noise_bound" if bounds.noise_bound else (
        "disturbance_bound" if bounds.disturbance_bound else "mismatch_bound")
    if loop is None or P is None or not isinstance(rate, LinearRate):
        raise ParameterError(name, getattr(bounds, name), f"no declared bounds with design "
                             f"'{design.name}': the robust rule needs an affine loop, a "
                             "quadratic V and gamma(V) = kappa V (docs/robustness.md)")
    b = _noise(design.model, bounds)
    T, _ = design.coordinate_map()
    A = loop.A
    w, U = np.linalg.eigh(P)
    Ph, Pih = (U * np.sqrt(w)) @ U.T, (U / np.sqrt(w)) @ U.T
    E = disturbance_matrix(design.model, design.model_params)
    eps_P = float(np.sum(b * np.linalg.norm(Ph @ T, axis=0)))                 # (rob-eps)
    delta_P = (bounds.disturbance_bound * float(np.sum(np.linalg.norm(Ph @ T @ E, axis=0)))
               + bounds.mismatch_bound * _norm(Ph @ T))
    lam_p = max(_lmax(Ph @ A @ Pih), 0.0)
    eps_P = math.exp(lam_p * D * h) * (eps_P + D * h * delta_P)              # (rob-delay)
    J = bounds.robust_dwell
    r1 = math.exp(lam_p * h) * (eps_P + h * delta_P)                           # (rob-r)
    rJ = math.exp(lam_p * J * h) * (eps_P + J * h * delta_P)
    rho = math.exp(lam_p * J * h) * (2.0 * eps_P + J * h * delta_P)
    H = P @ A + A.T @ P + sigma * rate.kappa * P
    Ht = Pih @ H @ Pih
    eta_p, Hn = max(_lmax(Ht), 0.0), _norm(Ht)
    q, c, psi, phi_h, gam_h = _window_bounds(loop, P, Ph, Pih, H, J, h)
    a, R = -q, r1 + rho
    consts = dict(h=h, J=J, eps_P=eps_P, delta_P=delta_P, r1=r1, eta_p=eta_p, H=H,
                  PB=P @ loop.B, Pih=Pih)
    if not a > 0:
        return RobustConstants(s_reg=math.inf, V_ult=math.inf, useful=False, why=(
            f"a fresh control does not keep the margin negative for J = {J} samples of "
            f"h = {h:g} s at sigma = {sigma:g}: a smaller robust_dwell, h or sigma"),
            **consts)
    bb = 2.0 * c * R + 2.0 * psi * delta_P
    c0 = eta_p * rho ** 2 + 2.0 * Hn * rho * r1 + eta_p * r1 ** 2 + 2.0 * (rho + r1) * delta_P
    s_reg = (bb + math.sqrt(bb * bb + 4.0 * a * c0)) / (2.0 * a)               # (rob-sreg)
    s_ult = max(phi_h * (s_reg + eps_P) + gam_h * s_reg
                + h * math.exp(lam_p * h) * delta_P, psi * s_reg + rJ)          # (rob-ult)
    V_ult = s_ult ** 2
    why = "" if V_ult < V0 else (f"V_ult = {V_ult:.3g} is not below V(x0) = {V0:.3g}: "
                                 "smaller bounds, a faster design (kappa) or a smaller "
                                 "sigma or h")
    return RobustConstants(s_reg=s_reg, V_ult=V_ult, useful=not why, why=why, **consts)


def _noise(model, bounds: DeclaredBounds) -> np.ndarray:
    """The declared noise bound, one per physical state (zeros when none is declared)."""
    n = model.n_states
    b = np.asarray(bounds.noise_bound or [0.0] * n, dtype=float)
    if b.size != n:
        raise ParameterError("noise_bound", list(bounds.noise_bound), f"empty or {n} bounds "
                             f">= 0, one per state ({', '.join(model.state_names)})")
    return b


def _window_bounds(loop, P, Ph, Pih, H, J: int, h: float) -> tuple[float, ...]:
    """Over tau in [0, J h] (on a grid), for a fresh control u = K x_hat held from x_hat,
    x(tau) = Psi(tau) x_hat: the largest q(tau) of the margin's quadratic form, c(tau) of
    its gradient and psi(tau) of abs(x(tau))_P, each per abs(x_hat)_P^2 or abs(x_hat)_P,
    and over [0, h] the norms of Phi(tau) and Gamma(tau) B K (all in the P-norm)."""
    A, B, K = loop.A, loop.B, loop.K
    n, m = B.shape
    q, c, psi, phi_h, gam_h = -math.inf, 0.0, 0.0, 0.0, 0.0
    G = np.zeros((n + m, n + m))
    G[:n, :n], G[:n, n:] = A, B
    PBK = P @ B @ K
    for tau in np.linspace(0.0, J * h, J * TAU_POINTS + 1):
        X = expm(G * tau)
        Phi, GamK = X[:n, :n], X[:n, n:] @ K
        Psi = Phi + GamK
        Q = Psi.T @ H @ Psi + Psi.T @ PBK + PBK.T @ Psi
        q = max(q, _lmax(Pih @ Q @ Pih))
        c = max(c, _norm(Pih @ (H @ Psi + PBK) @ Pih))
        psi = max(psi, _norm(Ph @ Psi @ Pih))
        if tau <= h * (1 + 1e-12):
            phi_h = max(phi_h, _norm(Ph @ Phi @ Pih))
            gam_h = max(gam_h, _norm(Ph @ GamK @ Pih))
    return q, c, psi, phi_h, gam_h


def tightening(c: RobustConstants, Z: np.ndarray, u_n: np.ndarray, V: np.ndarray
               ) -> np.ndarray:
    """What the robust rule adds to the event margin at design states ``Z`` (the predicted
    window) with ``u_n`` held, eq. (rob-R): the worst the margin, plus the disturbance's
    2 abs(x)_P delta_P, can be at a true state within r_1 of each point."""
    grad = 2.0 * (Z @ c.H + c.PB @ u_n)                       # d/dx of the event margin
    g = np.linalg.norm(grad @ c.Pih, axis=-1)
    return g * c.r1 + c.eta_p * c.r1 ** 2 + 2.0 * (np.sqrt(np.maximum(V, 0.0)) + c.r1) * (
        c.delta_P)


def robust_fires(c: RobustConstants, R_max: float, V_k: float, V_n: float, t: float,
                 t_n: float) -> bool:
    """The robust rule's decision at a sample, eq. (rob-fire): the tightened margin reached
    0 in the window (``R_max`` >= 0), and either the measured state is above s_reg (unless
    within J h of a control fired at or below it) or the held control was computed above
    s_reg (one refresh on entering the ultimate region)."""
    if R_max < 0.0:
        return False
    if V_k > c.V_reg:
        return not (V_n <= c.V_reg and t - t_n < c.dwell - 1e-9)
    return V_n > c.V_reg


def declared(config) -> DeclaredBounds:
    """The declared bounds among a configuration's fields (a monitor's or an offline
    run's: ``noise_bound``, ``disturbance_bound``, ``mismatch_bound``, ``robust_dwell``)."""
    return DeclaredBounds(tuple(config.noise_bound), config.disturbance_bound,
                          config.mismatch_bound, config.robust_dwell)


def robust_for(design: CLFDesign, bounds: DeclaredBounds, strategy: str, sampling: str,
               sigma: float, h: float, delay_bound: float = 0.0, x0=None
               ) -> RobustConstants | None:
    """The robust rule's constants for a run (None: no bound declared, the sample-aware
    rule runs); ``x0`` (physical) says whether the guarantee is useful.

    Raises
    ------
    ParameterError
        Declared bounds with another strategy than ``event``, with ``sampling: plain``,
        or with a design the closed forms do not cover.
    """
    if not bounds.active:
        return None
    why = ("the strategy 'event'" if strategy != "event" else
           "sampling 'aware' (the rule predicts the sample interval)"
           if sampling != "aware" else "")
    if why:
        name = "noise_bound" if any(bounds.noise_bound) else (
            "disturbance_bound" if bounds.disturbance_bound else "mismatch_bound")
        value = list(bounds.noise_bound) if name == "noise_bound" else getattr(bounds, name)
        raise ParameterError(name, value, f"0 unless with {why}")
    V0 = math.inf if x0 is None or not len(x0) else float(
        design.V(design.to_design(np.asarray(x0, dtype=float))))
    c = robust_constants(design, h, sigma, bounds, V0,
                         round(playout_delay(delay_bound, h) / h) if delay_bound > 0 else 0)
    if c.useful or not math.isfinite(V0):
        return c
    return replace(c, why=c.why + "; " + advice(design, h, sigma, bounds, V0))


#: the fraction of V(x0) the advice aims V_ult at
ADVICE_LEVEL = 0.1


def advice(design: CLFDesign, h: float, sigma: float, bounds: DeclaredBounds, V0: float
           ) -> str:
    """What would give a useful guarantee (V_ult <= ADVICE_LEVEL V(x0)): the largest
    factor on every declared bound, and the sigmas of a short list that do."""
    def v_ult(scale: float, sig: float) -> float:
        b = replace(bounds, noise_bound=tuple(scale * v for v in bounds.noise_bound),
                    disturbance_bound=scale * bounds.disturbance_bound,
                    mismatch_bound=scale * bounds.mismatch_bound)
        return robust_constants(design, h, sig, b).V_ult
    lo, hi = 0.0, 1.0
    for _ in range(40):                         # V_ult grows with the bounds
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if v_ult(mid, sigma) <= ADVICE_LEVEL * V0 else (lo, mid)
    out = [f"bounds {lo:.3g} times the declared ones give V_ult = {ADVICE_LEVEL:g} V(x0)"
           if lo > 0 else "no bounds give one at this sigma"]
    sigmas = [sg for sg in (0.75, 0.5, 0.25, 0.1) if sg < sigma
              and v_ult(1.0, sg) <= ADVICE_LEVEL * V0]
    if sigmas:
        out.append(f"sigma {sigmas[0]:g} gives V_ult = {v_ult(1.0, sigmas[0]) / V0:.3g} "
                   "V(x0)")
    else:
        out.append("no sigma down to 0.1 does; a faster design (larger kappa) may")
    return "; ".join(out)


def exceeded(bounds: DeclaredBounds, perturbation, result) -> list[str]:
    """What the plant added beyond the declared bounds (empty: within them): the noise
    bound per component, the disturbance's bound, and the mismatch abs(f - f_model) met
    at the run's events (a lower estimate of its sup) -- from the plant's
    :class:`~lyapet_plant_sim.core.perturbation.Perturbation` (None: the model)."""
    if perturbation is None or not perturbation.active:
        return []
    out = []
    if perturbation.noise is not None:
        decl = np.asarray(bounds.noise_bound or [0.0] * perturbation.noise.size)
        if np.any(perturbation.noise > decl * (1 + 1e-12)):
            out.append(f"noise {perturbation.noise.tolist()} > noise_bound {decl.tolist()}")
    d = perturbation.disturbance
    if d is not None and d.bound > bounds.disturbance_bound * (1 + 1e-12):
        out.append(f"disturbance |w| <= {d.bound:g} > disturbance_bound "
                   f"{bounds.disturbance_bound:g}")
    if perturbation.mismatch:
        mu = _mismatch_met(perturbation, result)
        if mu > bounds.mismatch_bound * (1 + 1e-12):
            out.append(f"mismatch |f - f_model| reached {mu:.3g} > mismatch_bound "
                       f"{bounds.mismatch_bound:g}")
    return out


def _mismatch_met(perturbation, result) -> float:
    """max abs(f_plant - f_model) at the true states of the run's events, with their
    controls (the model's f with the plant's parameters against the model's own)."""
    model = get_model(result.model)
    plant_params = perturbation.plant_params
    h = result.sample_period or 0.0
    if not h or not result.n_events:
        return math.inf
    k = np.clip(np.rint(result.event_times / h).astype(int), 0, len(result.p) - 1)
    x, u = result.p[k], result.controls
    base = perturbation.model_params
    f_plant = model.for_params(plant_params).f(0.0, x, u, plant_params)
    f_model = model.for_params(base).f(0.0, x, u, base)
    return float(np.max(np.linalg.norm(f_plant - f_model, axis=-1)))


def with_robust(result, c: RobustConstants, bounds: DeclaredBounds, perturbation=None):
    """``result`` with the robust rule's report: the declared bounds, its constants and
    what the plant added beyond them; guaranteed only when the guarantee is useful and
    the plant stayed within the bounds."""
    over = exceeded(bounds, perturbation, result)
    report = {"declared": {"noise_bound": list(bounds.noise_bound),
                           "disturbance_bound": bounds.disturbance_bound,
                           "mismatch_bound": bounds.mismatch_bound,
                           "robust_dwell": bounds.robust_dwell},
              **c.describe(), "exceeded": over}
    return result.with_(robust=report, guaranteed=result.guaranteed and c.useful and not over)
