"""Control Lyapunov function designs of the paper: V, grad_V, gamma, U and W.

A design works in its own coordinates ``x = to_design(p)`` of the plant's physical
state ``p`` (the identity for all but the ACC backstepping design). It provides

* ``V(x)`` and ``grad_V(x)`` (the CLF and V'(x));
* ``rate``, a :class:`~lyapet_ros.core.rate.Rate` with gamma, Gamma and Gamma^-1;
* ``U(x)``, the gamma-stabilizing feedback of eq. (inf-u-gamma);
* ``F(x, u)``, the plant in design coordinates, and ``W(x, u) = V'(x) F(x, u)``,
  eq. (w);
* capabilities other modules ask for instead of recognising a design by its class:
  ``alpha3`` (Seuret's rate), ``V_scale`` (V = V_scale |x|^2, so sublevel sets are balls)
  and :meth:`CLFDesign.affine_loop` (the matrices of a linear closed loop, when it is one).

Every method broadcasts over leading axes (``x`` of shape ``(..., d)``). The module is
ROS-free.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from lyapet_plant_sim.core.models import NoParams, PlantModel, acc_tau, get_model
from lyapet_plant_sim.core.params import param, validate
from lyapet_ros.core.point_forms import PointForms
from lyapet_ros.core.rate import LinearRate, PowerRate, Rate

__all__ = [
    "AffineLoop",
    "CLFDesign",
    "PointForms",
    "AccBackstepping",
    "AccBacksteppingParams",
    "AntaTabuada",
    "RotationCounterexample",
    "Relay",
    "PAPER_DESIGNS",
    "AccLeadBackstepping",
]

Array = np.ndarray


@dataclass(frozen=True)
class AffineLoop:
    """A linear closed loop in design coordinates: F(x, u) = A x + B u and U(x) = K x.

    Attributes
    ----------
    A : ndarray, shape (d, d)
    B : ndarray, shape (d, m)
    K : ndarray, shape (m, d)
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray

    @property
    def A_cl(self) -> np.ndarray:
        """The closed-loop matrix A + B K, F(x, U(x)) = A_cl x."""
        return self.A + self.B @ self.K


class CLFDesign(ABC):
    """A gamma-stabilizing CLF with its feedback, for one plant model.

    Parameters
    ----------
    model_params : object
        Validated parameters of the plant model this design is built for.
    params : object
        Validated design parameters (a frozen dataclass; ``NoParams`` if none).
    """

    #: registry key (the ``design`` parameter)
    name: str = ""
    #: the plant model the design is built for
    model_name: str = ""
    #: names of the design coordinates
    coord_names: tuple[str, ...] = ()
    params_type: type = NoParams
    #: V(x) = V_scale |x|^2 for every design here, so B(x*) is a ball
    V_scale: float = 0.5

    def __init__(self, model_params: Any, params: Any):
        self.model: PlantModel = get_model(self.model_name).for_params(model_params)
        self.model_params = model_params
        self.params = params
        self.rate: Rate = self._make_rate()

    def __reduce__(self):
        # rebuilt from its parameters in another process (what it computes and caches,
        # and a user's system with its closures, stay behind)
        return type(self), (self.model_params, self.params)

    # -- coordinates ---------------------------------------------------------------
    def to_design(self, p: Array) -> Array:
        """Design coordinates of the physical state ``p`` (identity by default)."""
        return np.asarray(p, dtype=float)

    # -- the CLF -----------------------------------------------------------------
    def V(self, x: Array) -> Array:
        """The CLF V(x) = |x|^2 / 2 (overridden where the paper differs)."""
        x = np.asarray(x, dtype=float)
        return 0.5 * (x * x).sum(axis=-1)

    def grad_V(self, x: Array) -> Array:
        """The gradient V'(x) (as a vector of the shape of ``x``)."""
        return np.asarray(x, dtype=float)

    def gamma(self, v: Array) -> Array:
        """The rate function gamma(V) of eq. (inf-u-gamma)."""
        return self.rate.gamma(v)

    @abstractmethod
    def _make_rate(self) -> Rate:
        """The design's rate function."""

    @abstractmethod
    def U(self, x: Array) -> Array:
        """The feedback U(x) satisfying eq. (inf-u-gamma); shape ``(..., m)``."""

    def F(self, x: Array, u: Array) -> Array:
        """Plant right-hand side in design coordinates (identity coordinates by default)."""
        return self.model.f(0.0, np.asarray(x, dtype=float), np.asarray(u, dtype=float),
                            self.model_params)

    def W(self, x: Array, u: Array) -> Array:
        """W(x, u) = V'(x) F(x, u), eq. (w)."""
        return (self.grad_V(x) * self.F(x, u)).sum(axis=-1)

    def alpha3(self, r: Array) -> Array:
        """alpha_3(|x|) with V'(x) F(x, U(x)) <= -alpha_3(|x|), eq. (iss1) (Seuret et al.).

        The default is gamma(lambda_min(P) r^2) for a quadratic V = x'Px (V >= that on the
        sphere of radius r, and gamma is increasing).
        """
        low = self._lambda_min_P
        if low is None:
            raise NotImplementedError(f"{self.name}: no alpha_3 without a quadratic V")
        return self.gamma(low * np.asarray(r, dtype=float) ** 2)

    @cached_property
    def _lambda_min_P(self) -> float | None:
        """lambda_min(P) of a quadratic V (None without one): once, not per sample."""
        P = self.quadratic_form()
        return None if P is None else float(np.min(np.linalg.eigvalsh(P)))

    def affine_loop(self) -> AffineLoop | None:
        """The loop's matrices when F(., u) is affine and U linear (None otherwise)."""
        return None

    def quadratic_form(self) -> np.ndarray | None:
        """P with V(x) = x' P x exactly (None when V is not such a form): V_scale I for
        every design here."""
        return self.V_scale * np.eye(len(self.coord_names))

    def coordinate_map(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(T, c) with to_design(p) = T p + c when the coordinates are affine (None when
        not): the identity here."""
        n = len(self.coord_names)
        return np.eye(n), np.zeros(n)

    # -- one sample: the monitor's and the sampled simulator's path -----------------
    def point(self, p) -> tuple[np.ndarray, float, float]:
        """x = to_design(p), V(x) and gamma(V(x)) for one physical state ``p`` (a
        sequence of floats): with affine coordinates and a quadratic V, from the closed
        forms of :class:`PointForms` on floats (no array work beyond x itself)."""
        x, _, V, gamma_V = self.point_lists(p)
        return x, V, gamma_V

    def point_lists(self, p) -> tuple[np.ndarray, list | None, float, float]:
        """:meth:`point` and x as a list of floats too (None without closed forms): what
        :meth:`W_point` takes on the per-sample path."""
        f = self.forms
        if f is None:
            x = self.to_design(p)
            V = float(self.V(x))
            return x, None, V, self.rate.gamma_of(V)
        xs, V = f.xV(p.tolist() if isinstance(p, np.ndarray) else p)
        return np.array(xs), xs, V, self.rate.gamma_of(V)

    def W_point(self, x: np.ndarray, u: np.ndarray, xs: list | None = None,
                us: list | None = None) -> float:
        """W(x, u) of eq. (w) for one design state: x'(2PA)x + x'(2PB)u on floats for an
        affine loop with a quadratic V, else :meth:`W`; ``xs`` and ``us`` are x and u as
        lists when the caller has them."""
        f = self.forms
        if f is None or f.W is None:
            return float(self.W(x, u))
        return f.W(x.tolist() if xs is None else xs, u.tolist() if us is None else us)

    @cached_property
    def forms(self) -> PointForms | None:
        """The design's :class:`PointForms` (built on first use), None without them."""
        P, cm = self.quadratic_form(), self.coordinate_map()
        return None if P is None or cm is None else PointForms(*cm, P, self.affine_loop())


@dataclass(frozen=True)
class AccBacksteppingParams:
    """Parameters of the ACC backstepping design of Section V-A."""

    k: float = param(1.01, "backstepping gain k (the decay rate is 2(k-1))", low=1.0,
                     low_open=True)
    d0: float = param(30.0, "desired gap to the platoon d0 [m]", low=0.0)

    def __post_init__(self) -> None:
        validate(self)


def _backstepping_AB(k: float, tau: float) -> tuple[Array, Array]:
    """A and B of the ACC's loop in the coordinates of eq. (vehi1), constant lag tau."""
    c = 1.0 / tau - 2.0 * k
    A = np.array([[-k, 1.0, 0.0], [0.0, -k, 1.0],
                  [-k ** 3 - c * k * k, k * k + 2 * k * c, -c]])
    return A, np.array([[0.0], [0.0], [-1.0 / tau]])


class AccBackstepping(CLFDesign):
    """Event-triggered backstepping for cruise control, Section V-A, eq. (vehi1).

    x1 = d - d0, x2 = (v0 - v) + k x1, x3 = -a + 2k(v0 - v) + k^2 x1;
    V = |x|^2 / 2, gamma(v) = 2(k - 1) v (an ES-CLF, eq. (es-clf)).
    """

    name = "acc_backstepping"
    model_name = "acc"
    coord_names = ("x1", "x2", "x3")
    params_type = AccBacksteppingParams

    def _make_rate(self) -> Rate:
        return LinearRate(2.0 * (self.params.k - 1.0))

    def __init__(self, model_params: Any, params: Any):
        super().__init__(model_params, params)
        k, d0, v0 = self.params.k, self.params.d0, self.model_params.v0
        # the coordinate change of eq. (vehi1) is affine: x = T p + c
        self._T = np.array([[1.0, 0.0, 0.0], [k, -1.0, 0.0], [k * k, -2.0 * k, -1.0]])
        self._c = np.array([-d0, v0 - k * d0, 2.0 * k * v0 - k * k * d0])
        self._loop = self.affine_loop()            # None with a tau(v) table

    def to_design(self, p: Array) -> Array:
        """x1 = d - d0, x2 = (v0 - v) + k x1, x3 = -a + 2k(v0 - v) + k^2 x1 (as x = T p + c)."""
        return np.asarray(p, dtype=float) @ self._T.T + self._c

    def coordinate_map(self) -> tuple[np.ndarray, np.ndarray]:
        return self._T, self._c

    def speed(self, x: Array) -> Array:
        """Vehicle speed v = v0 - (x2 - k x1), eq. (vehi1)."""
        return self.model_params.v0 - (x[..., 1] - self.params.k * x[..., 0])

    def U(self, x: Array) -> Array:
        x = np.asarray(x, dtype=float)
        k = self.params.k
        x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2]
        tau = acc_tau(self.speed(x), self.model_params)
        u = (tau * k * k * (x2 - k * x1) + (1 - 2 * k * tau) * (2 * k * x2 - k * k * x1 - x3)
             - tau * (x1 - k * x3))
        return u[..., None]

    def F(self, x: Array, u: Array) -> Array:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if self._loop is not None:                 # constant tau: F(x, u) = A x + B u
            return x @ self._loop.A.T + u @ self._loop.B.T
        k = self.params.k
        x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2]
        tau = acc_tau(self.speed(x), self.model_params)
        a = 2 * k * x2 - k * k * x1 - x3
        return np.stack([x2 - k * x1, x3 - k * x2,
                         k * k * (x2 - k * x1) + (1 / tau - 2 * k) * a - u[..., 0] / tau],
                        axis=-1)


    def affine_loop(self) -> AffineLoop | None:
        """F(x, u) = A x + B u and U(x) = K x in design coordinates (constant tau only)."""
        if self.model_params.tau_table_v:
            return None
        A, B = _backstepping_AB(self.params.k, self.model_params.tau)
        # U is linear for constant tau: its matrix from the design itself
        K = (self.U(np.eye(3)) - self.U(np.zeros(3))).T
        return AffineLoop(A, B, K)

    def alpha3(self, r: Array) -> Array:
        # V'F(x, U(x)) = -2(k-1)V - (sum of squares)/2 <= -(k-1)|x|^2, tight on x1=x2=x3
        return (self.params.k - 1.0) * np.asarray(r, dtype=float) ** 2


class AccLeadBackstepping(AccBackstepping):
    """The ACC backstepping design of Section V-A with the lead's speed measured (lyapet's
    own): eq. (vehi1) with the measured v_lead in place of the constant v0,

    x1 = d - d0, x2 = (v_lead - v) + k x1, x3 = -a + 2k(v_lead - v) + k^2 x1,

    so a lead that changes speed is a change of the state the controller sees and
    answers. With v_lead constant the coordinates follow eq. (vehi1) exactly; a lead's
    acceleration w enters them as (0, 1, 2k) w. Constant driveline lag only.
    """

    name = "acc_lead_backstepping"
    model_name = "acc_lead"

    def __init__(self, model_params: Any, params: Any):
        CLFDesign.__init__(self, model_params, params)
        k, d0 = self.params.k, self.params.d0
        self._T = np.array([[1.0, 0.0, 0.0, 0.0], [k, -1.0, 0.0, 1.0],
                            [k * k, -2.0 * k, -1.0, 2.0 * k]])
        self._c = np.array([-d0, -k * d0, -k * k * d0])
        self._loop = self.affine_loop()

    def to_design(self, p: Array) -> Array:
        """x1 = d - d0, x2 = (v_lead - v) + k x1, x3 = -a + 2k(v_lead - v) + k^2 x1."""
        return np.asarray(p, dtype=float) @ self._T.T + self._c

    def speed(self, x: Array) -> Array:
        raise NotImplementedError("acc_lead_backstepping: the speed is not a function of "
                                  "the design coordinates (v_lead is measured)")

    def U(self, x: Array) -> Array:
        return np.asarray(x, dtype=float) @ self._loop.K.T

    def affine_loop(self) -> AffineLoop:
        """F(x, u) = A x + B u and U(x) = K x in design coordinates, those of
        :class:`AccBackstepping` with a constant lag."""
        k, tau = self.params.k, self.model_params.tau
        A, B = _backstepping_AB(k, tau)
        # U of eq. (vehi1) with a constant lag, its coefficients of x1, x2, x3
        K = np.array([[-tau * k ** 3 - (1 - 2 * k * tau) * k * k - tau,
                       tau * k * k + 2 * k * (1 - 2 * k * tau), -(1 - 2 * k * tau) + tau * k]])
        return AffineLoop(A, B, K)


class AntaTabuada(CLFDesign):
    """Homogeneous planar example of Section V-B, eq. (syst-anta).

    V = |x|^2 / 2, U(x) = -x2^3 - x1 x2^2 and gamma(v) = v^2, the rate the paper
    simulates (V'F = -x1^4 - x2^4 <= -2 V^2, so gamma = v^2 is valid).
    """

    name = "anta_tabuada"
    model_name = "anta_tabuada"
    coord_names = ("x1", "x2")

    def _make_rate(self) -> Rate:
        return PowerRate(1.0, 2.0)

    def U(self, x: Array) -> Array:
        x = np.asarray(x, dtype=float)
        x1, x2 = x[..., 0], x[..., 1]
        return (-x2**3 - x1 * x2**2)[..., None]

    def alpha3(self, r: Array) -> Array:
        # V'F(x, U(x)) = -x1^4 - x2^4 <= -|x|^4 / 2
        return 0.5 * np.asarray(r, dtype=float) ** 4


class RotationCounterexample(CLFDesign):
    """The counterexample of Appendix B, eq. (system-polar): no uniform dwell time.

    V = |x|^2 / 2, gamma(v) = 2 v, U(x) = -x + (x2, -x1) / |x| and U(0) = 0. It is
    gamma-stabilizing but violates Assumption 4 (eq. non-degen), and the event
    strategy shows Zeno-like behaviour as |x| -> 0.
    """

    name = "rotation_counterexample"
    model_name = "rotation"
    coord_names = ("x1", "x2")

    def _make_rate(self) -> Rate:
        return LinearRate(2.0)

    def U(self, x: Array) -> Array:
        x = np.asarray(x, dtype=float)
        r = np.sqrt(np.sum(x * x, axis=-1))
        inv = np.divide(1.0, r, out=np.zeros_like(r), where=r > 0)
        return np.stack([-x[..., 0] + x[..., 1] * inv, -x[..., 1] - x[..., 0] * inv], axis=-1)


class Relay(CLFDesign):
    """Relay control of the integrator x' = u (the remark after Remark 3).

    V = x^2, gamma(v) = 2 sqrt(v) (finite-time convergence, Example 3 with a = 1/2)
    and U(x) = -sgn(x). The paper writes sgn x; with x' = u only the minus sign makes
    V decrease (W = 2 x u = -2|x| = -gamma(V)), so this is the sign implemented.
    """

    name = "relay"
    model_name = "integrator"
    coord_names = ("x",)

    V_scale = 1.0

    def _make_rate(self) -> Rate:
        return PowerRate(2.0, 0.5)

    def V(self, x: Array) -> Array:
        x = np.asarray(x, dtype=float)
        return (x * x).sum(axis=-1)

    def grad_V(self, x: Array) -> Array:
        return 2.0 * np.asarray(x, dtype=float)

    def U(self, x: Array) -> Array:
        return -np.sign(np.asarray(x, dtype=float)) + 0.0   # + 0.0: U(0) = +0, not -0


#: the paper's designs (:mod:`lyapet_ros.core.design_registry` has every design)
PAPER_DESIGNS: tuple[type[CLFDesign], ...] = (AccBackstepping, AntaTabuada,
                                              RotationCounterexample, Relay)
