"""The CLF design of a system from a Python module (``model: python``, ``design: python``;
lyapet's own): V, grad_V, U and gamma are the user's
(:class:`~lyapet_plant_sim.core.user_system.UserSystem`), Gamma and its inverse their
closed forms when given, else quadrature (:class:`~lyapet_ros.core.rate.NumericRate`).

Nothing is known in closed form beyond what the user gives: the dwell-time constants are
estimates on B(x*), the sublevel sets are found by bisection along rays, and the paper's
assumptions are checked on a dense sample before a run (:mod:`lyapet_ros.core.assumptions`).
The module is ROS-free.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from lyapet_plant_sim.core.user_system import PythonParams, UserSystem
from lyapet_ros.core.designs import CLFDesign
from lyapet_ros.core.rate import NumericRate, Rate

__all__ = ["PythonDesign", "ClosedFormRate"]

Array = np.ndarray


class ClosedFormRate(Rate):
    """A user's gamma with Gamma and Gamma^-1 in closed form (eq. (Gamma)).

    Parameters
    ----------
    system : UserSystem
        Gives ``gamma``, ``Gamma``, ``Gamma_inv`` and the limits ``Gamma_low`` /
        ``Gamma_high``.
    """

    def __init__(self, system: UserSystem):
        self._s = system
        self.Gamma_low, self.Gamma_high = system.Gamma_low, system.Gamma_high

    @property
    def is_nondecreasing(self) -> bool:
        return self._s.gamma_nondecreasing

    def gamma(self, v):
        return self._s.gamma(v)

    def Gamma(self, s):
        s = np.asarray(s, dtype=float)
        return np.vectorize(lambda a: float(self._s.Gamma(float(a))), otypes=[float])(s)

    def _Gamma_inv_inner(self, r):
        r = np.asarray(r, dtype=float)
        return np.vectorize(lambda a: float(self._s.Gamma_inv(float(a))), otypes=[float])(r)

    def gamma_of(self, v: float) -> float:
        return float(self._s.gamma(v))

    def _Gamma_inv_of(self, r: float) -> float:
        return float(self._s.Gamma_inv(r))


class PythonDesign(CLFDesign):
    """``python``: the CLF, feedback and rate of the system ``model_params.entry`` names.

    Design coordinates are the plant's (the identity map); V need not be quadratic.
    """

    name = "python"
    model_name = "python"

    def __init__(self, model_params: PythonParams, params: Any):
        self.system: UserSystem = model_params.system
        super().__init__(model_params, params)
        self.coord_names = self.system.state_names

    def _make_rate(self) -> Rate:
        s = self.system
        if s.Gamma is not None:
            return ClosedFormRate(s)
        return NumericRate(lambda v: float(s.gamma(v)), nondecreasing=s.gamma_nondecreasing)

    def V(self, x: Array) -> Array:
        """The user's V(x)."""
        return self.system.V(x)

    def grad_V(self, x: Array) -> Array:
        """The user's V'(x)."""
        return self.system.grad_V(x)

    def U(self, x: Array) -> Array:
        """The user's U(x)."""
        return self.system.U(x)

    def quadratic_form(self) -> None:
        return None
