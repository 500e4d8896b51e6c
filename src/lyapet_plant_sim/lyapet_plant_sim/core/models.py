"""Plant models of the paper and the user's own, as ``f(t, x, u, params)`` with named
components.

The ``linear`` model, x' = A x + B u with A and B from its parameters, and the ``python``
model, a plant from a Python module (:mod:`lyapet_plant_sim.core.user_system`), are
*families*: their sizes and names come with their parameters, so
:meth:`PlantModel.for_params` gives the model of one parameter set (every other model is
its own).

All right-hand sides broadcast over leading axes: ``x`` has shape ``(..., n)`` and ``u``
shape ``(..., m)``; the result has the shape of ``x``. Models that are affine in
``(x, u)`` for their parameters also give ``(A, B, c)`` with ``x' = A x + B u + c``, which
the propagator uses for exact matrix-exponential flows.

The module is ROS-free.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from lyapet_plant_sim.core.params import (
    ParameterError,
    from_mapping,
    param,
    real_array,
    validate,
)
from lyapet_plant_sim.core.user_system import PythonParams

__all__ = [
    "PlantModel",
    "AccParams",
    "AccLeadParams",
    "LinearParams",
    "NoParams",
    "MODELS",
    "get_model",
    "acc_tau",
    "MAX_LINEAR_SIZE",
]

Array = np.ndarray


@dataclass(frozen=True)
class NoParams:
    """Parameters of a model that has none."""


@dataclass(frozen=True)
class AccParams:
    """Parameters of the ACC vehicle, eq. (vehi).

    ``tau`` is the driveline lag tau(v) when ``tau_table_v`` is empty; otherwise
    tau(v) is the piecewise-linear interpolation of ``tau_table_tau`` over the
    increasing speeds ``tau_table_v`` (held constant outside the table).
    """

    v0: float = param(20.0, "platoon speed [m/s]", low=0.0)
    tau: float = param(0.3, "driveline lag tau(v) when no table is given [s]",
                       low=0.0, low_open=True)
    tau_table_v: tuple = param((), "speeds of the tau(v) table [m/s] (empty: constant tau)")
    tau_table_tau: tuple = param((), "driveline lags of the tau(v) table [s]",
                                 low=0.0, low_open=True)

    def __post_init__(self) -> None:
        validate(self)
        tv, tt = self.tau_table_v, self.tau_table_tau
        if len(tv) != len(tt):
            raise ParameterError("tau_table_tau", list(tt),
                                 f"the same length as tau_table_v ({len(tv)})")
        if len(tv) == 1 or np.any(np.diff(tv) <= 0):
            raise ParameterError("tau_table_v", list(tv),
                                 "empty, or at least two strictly increasing speeds")


def acc_tau(v: Array | float, p: AccParams) -> Array:
    """Driveline lag tau(v) of eq. (vehi) for the speed(s) ``v``."""
    if not p.tau_table_v:
        return np.full(np.shape(v), p.tau)
    return np.interp(v, p.tau_table_v, p.tau_table_tau)


def _acc_f(t: float, x: Array, u: Array, p: AccParams) -> Array:
    """ACC vehicle, eq. (vehi): d' = v0 - v, v' = a, tau(v) a' + a = u."""
    d, v, a = x[..., 0], x[..., 1], x[..., 2]
    del d
    tau = acc_tau(v, p)
    return np.stack([p.v0 - v, a, (u[..., 0] - a) / tau], axis=-1)


def _acc_affine(p: AccParams) -> tuple[Array, Array, Array] | None:
    if p.tau_table_v:
        return None
    A = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / p.tau]])
    B = np.array([[0.0], [0.0], [1.0 / p.tau]])
    c = np.array([p.v0, 0.0, 0.0])
    return A, B, c


@dataclass(frozen=True)
class AccLeadParams:
    """Parameters of the ACC vehicle behind a lead whose speed is measured (lyapet's
    own): a constant driveline lag."""

    tau: float = param(0.3, "driveline lag [s]", low=0.0, low_open=True)

    def __post_init__(self) -> None:
        validate(self)


def _acc_lead_f(t: float, x: Array, u: Array, p: AccLeadParams) -> Array:
    """The ACC vehicle of eq. (vehi) behind a lead of speed v_lead, measured (radar):
    d' = v_lead - v, v' = a, tau a' + a = u, v_lead' = 0 in the model (the lead's
    acceleration is the plant's disturbance)."""
    d, v, a, vl = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    del d
    return np.stack([vl - v, a, (u[..., 0] - a) / p.tau, np.zeros_like(vl)], axis=-1)


def _acc_lead_affine(p: AccLeadParams) -> tuple[Array, Array, Array]:
    A = np.zeros((4, 4))
    A[0, 1], A[0, 3], A[1, 2], A[2, 2] = -1.0, 1.0, 1.0, -1.0 / p.tau
    B = np.array([[0.0], [0.0], [1.0 / p.tau], [0.0]])
    return A, B, np.zeros(4)


def _anta_f(t: float, x: Array, u: Array, p: NoParams) -> Array:
    """Anta-Tabuada homogeneous system, eq. (syst-anta)."""
    x1, x2 = x[..., 0], x[..., 1]
    return np.stack([-x1**3 + x1 * x2**2, x1 * x2**2 + u[..., 0] - x1**2 * x2], axis=-1)


def _rotation_f(t: float, x: Array, u: Array, p: NoParams) -> Array:
    """Rotating planar system of Appendix B, eq. (system-polar)."""
    return np.stack([x[..., 1] + u[..., 0], -x[..., 0] + u[..., 1]], axis=-1)


def _rotation_affine(p: NoParams) -> tuple[Array, Array, Array]:
    return np.array([[0.0, 1.0], [-1.0, 0.0]]), np.eye(2), np.zeros(2)


def _integrator_f(t: float, x: Array, u: Array, p: NoParams) -> Array:
    """Scalar integrator x' = u (the relay remark after Remark 3)."""
    return np.broadcast_to(u, np.broadcast_shapes(np.shape(x), np.shape(u))).astype(float)


def _integrator_affine(p: NoParams) -> tuple[Array, Array, Array]:
    return np.zeros((1, 1)), np.ones((1, 1)), np.zeros(1)


#: the most states, and the most inputs, of a ``linear`` plant
MAX_LINEAR_SIZE = 50


@dataclass(frozen=True)
class LinearParams:
    """Parameters of the ``linear`` model x' = A x + B u (lyapet's own, not the paper's).

    ``A`` (n x n) and ``B`` (n x m) are row-major lists, as a ROS parameter holds them
    (rcl reads no nested lists). n is the number of ``state_names`` when they are given,
    else the square root of the length of ``A``; m is the length of ``B`` over n. Both are
    at most :data:`MAX_LINEAR_SIZE` (the exact dwell-time constants and the event scan
    grow as n^3: a 50-state plant takes seconds, n = 1000 took minutes).
    """

    A: tuple = param((), "the n x n matrix A of x' = A x + B u, row-major (n*n numbers)")
    B: tuple = param((), "the n x m matrix B, row-major (n*m numbers)")
    E: tuple = param((), "the n x q matrix E of a disturbance x' = A x + B u + E w "
                     "(plant_sim's disturbance), row-major (empty: I)")
    state_names: tuple = param((), "names of the n states (empty: x1 ... xn)", item="string")
    input_names: tuple = param((), "names of the m inputs (empty: u1 ... um)", item="string")

    def __post_init__(self) -> None:
        for name in ("A", "B"):
            value = getattr(self, name)
            if any(isinstance(v, (list, tuple)) for v in value or ()):
                raise ParameterError(name, [list(v) if isinstance(v, tuple) else v
                                            for v in value],
                                     "a row-major flat list of numbers (a ROS parameter "
                                     "holds no nested lists)")
        validate(self)
        n = self._n
        if n < 1 or len(self.A) != n * n:
            raise ParameterError("A", list(self.A), f"n*n numbers with n >= 1 (row-major; "
                                 f"n = {n} from " + ("state_names" if self.state_names
                                                     else "the length of A") + ")")
        if n > MAX_LINEAR_SIZE:
            raise ParameterError("A", list(self.A), f"at most {MAX_LINEAR_SIZE} states "
                                 f"(this A has n = {n})")
        if not self.B or len(self.B) % n:
            raise ParameterError("B", list(self.B), f"n*m numbers with n = {n}, m >= 1 "
                                 "(row-major)")
        m = len(self.B) // n
        if m > MAX_LINEAR_SIZE:
            raise ParameterError("B", list(self.B), f"at most {MAX_LINEAR_SIZE} inputs "
                                 f"(this B has m = {m})")
        if self.E and len(self.E) % n:
            raise ParameterError("E", list(self.E), f"empty (I) or n*q numbers with n = {n}, "
                                 "q >= 1 (row-major)")
        if self.input_names and len(self.input_names) != m:
            raise ParameterError("input_names", list(self.input_names),
                                 f"m = {m} names (B has {len(self.B)} = {n} x {m} entries)")

    @property
    def names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The state and input names (x1 ... xn and u1 ... um when none are given)."""
        n, m = self.A_matrix.shape[0], self.B_matrix.shape[1]
        return (self.state_names or tuple(f"x{i + 1}" for i in range(n)),
                self.input_names or tuple(f"u{j + 1}" for j in range(m)))

    @property
    def _n(self) -> int:
        """n: the number of state names, else the square root of the length of A."""
        return len(self.state_names) or math.isqrt(len(self.A))

    @cached_property
    def A_matrix(self) -> np.ndarray:
        """A as an n x n array."""
        return np.array(self.A, dtype=float).reshape(self._n, self._n)

    @cached_property
    def E_matrix(self) -> np.ndarray:
        """E as an n x q array (I when none is given)."""
        n = self.A_matrix.shape[0]
        return np.array(self.E, dtype=float).reshape(n, -1) if self.E else np.eye(n)

    @cached_property
    def B_matrix(self) -> np.ndarray:
        """B as an n x m array."""
        n = self.A_matrix.shape[0]
        return np.array(self.B, dtype=float).reshape(n, -1)


def _linear_f(t: float, x: Array, u: Array, p: LinearParams) -> Array:
    """x' = A x + B u."""
    return np.asarray(x, dtype=float) @ p.A_matrix.T + np.asarray(u, dtype=float) @ p.B_matrix.T


def _linear_affine(p: LinearParams) -> tuple[Array, Array, Array]:
    return p.A_matrix, p.B_matrix, np.zeros(p.A_matrix.shape[0])


def _python_f(t: float, x: Array, u: Array, p: PythonParams) -> Array:
    """The user's f(t, x, u, params)."""
    return p.system.f(t, x, u)


@dataclass(frozen=True)
class PlantModel:
    """A plant ``x' = f(t, x, u, params)`` with named state and input components.

    Attributes
    ----------
    name : str
        Registry key (the ``model`` parameter).
    state_names, input_names : tuple of str
        Component names, as published in ``sensor_msgs/JointState.name``.
    params_type : type
        Frozen dataclass of the model's parameters.
    f : callable
        Right-hand side ``f(t, x, u, params)``, broadcasting over leading axes.
    affine : callable or None
        ``affine(params) -> (A, B, c) or None``: the affine form when it exists.
    description : str
        One line, with the paper's equation label.
    u_bound : float
        The plant simulator's default actuator limit: each input within +-u_bound unless
        ``u_min`` / ``u_max`` say otherwise (a control beyond it acts saturated,
        docs/saturation.md).
    bind : callable or None
        ``bind(params) -> PlantModel`` for a family whose sizes and names come with its
        parameters (``linear``); None for a model that is its own.
    """

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    params_type: type
    f: Callable[[float, Array, Array, Any], Array]
    affine: Callable[[Any], tuple[Array, Array, Array] | None] | None
    description: str
    u_bound: float = 1e3
    bind: Callable[[Any], PlantModel] | None = None

    def for_params(self, params: Any) -> PlantModel:
        """The model of one parameter set: ``self``, or the family's member for ``params``."""
        return self if self.bind is None else self.bind(params)

    @property
    def n_states(self) -> int:
        """Number of state components."""
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        """Number of input components."""
        return len(self.input_names)

    def make_params(self, values: Mapping[str, Any] | None = None) -> Any:
        """Validated parameters from a mapping (errors name ``model_params.<field>``)."""
        return from_mapping(self.params_type, values or {}, where="model_params.")

    def check_state(self, x: Any, name: str = "x0") -> Array:
        """Return ``x`` as a finite float vector of the right length or raise (None, text,
        ragged or complex input too: :func:`~.params.real_array`)."""
        allowed = f"{self.n_states} finite numbers ({', '.join(self.state_names)})"
        arr = real_array(name, x, allowed)
        if arr.ndim > 1 or arr.size != self.n_states or not np.all(np.isfinite(arr)):
            raise ParameterError(name, arr.ravel().tolist() if arr.ndim <= 1 else x, allowed)
        return arr.reshape(-1)


MODELS: dict[str, PlantModel] = {
    m.name: m
    for m in (
        # a car's commanded acceleration within +-10 m/s^2 (about 1 g; the paper's runs
        # stay within 1.9)
        PlantModel("acc", ("d", "v", "a"), ("u",), AccParams, _acc_f, _acc_affine,
                   "ACC vehicle, eq. (vehi): gap d to the platoon, speed v, acceleration a",
                   u_bound=10.0),
        PlantModel("acc_lead", ("d", "v", "a", "v_lead"), ("u",), AccLeadParams,
                   _acc_lead_f, _acc_lead_affine,
                   "ACC vehicle of eq. (vehi) behind a lead whose speed v_lead is measured "
                   "(lyapet's own): the plant's disturbance is the lead's acceleration",
                   u_bound=10.0),
        PlantModel("anta_tabuada", ("x1", "x2"), ("u",), NoParams, _anta_f, None,
                   "homogeneous planar system, eq. (syst-anta)"),
        PlantModel("rotation", ("x1", "x2"), ("u1", "u2"), NoParams, _rotation_f,
                   _rotation_affine, "rotating planar system of Appendix B, eq. (system-polar)"),
        PlantModel("integrator", ("x",), ("u",), NoParams, _integrator_f, _integrator_affine,
                   "scalar integrator x' = u (relay remark after Remark 3)", u_bound=10.0),
        PlantModel("linear", (), (), LinearParams, _linear_f, _linear_affine,
                   "linear plant x' = A x + B u from model_params.A and B (lyapet's own)",
                   bind=lambda p: _bind_linear(p)),
        PlantModel("python", (), (), PythonParams, _python_f, None,
                   "a plant from a Python module, model_params.entry (lyapet's own)",
                   bind=lambda p: _bind_python(p)),
    )
}


def _bind_python(p: PythonParams) -> PlantModel:
    s = p.system
    return dataclasses.replace(MODELS["python"], state_names=s.state_names,
                               input_names=s.input_names, u_bound=s.u_bound, bind=None)


def _bind_linear(p: LinearParams) -> PlantModel:
    states, inputs = p.names
    return dataclasses.replace(MODELS["linear"], state_names=states, input_names=inputs,
                               bind=None)


def get_model(name: str) -> PlantModel:
    """Look a model up by name, raising :class:`ParameterError` for an unknown one."""
    try:
        return MODELS[name]
    except KeyError:
        raise ParameterError("model", name, "one of " + ", ".join(map(repr, MODELS))) from None
