"""The actuator's limits: a control outside ``[u_min, u_max]`` acts saturated.

The paper's plant takes its input from a set U (eq. (syst): u(t) in U), and its feedback U
maps into it. A real actuator has limits ``u_min <= u <= u_max``; whatever control it is
sent, it applies

    sat(u) = min(max(u, u_min), u_max),   componentwise                          (sat)

(lyapet's own, ``docs/saturation.md``). A control inside the limits is applied unchanged, as
the same floats. The ``plant_sim`` node and the offline simulators apply the same
:class:`ActuatorLimits`, so a saturated run over DDS equals its offline reference too. The
module is ROS-free.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lyapet_plant_sim.core.params import ParameterError

__all__ = ["ActuatorLimits"]


@dataclass(frozen=True)
class ActuatorLimits:
    """The limits ``u_min <= u <= u_max`` of an actuator with ``m`` inputs, eq. (sat).

    Parameters
    ----------
    u_min, u_max : sequence of float
        One finite limit per input, ``u_min <= u_max``.
    input_names : sequence of str
        The inputs' names (for messages).

    Raises
    ------
    ParameterError
        Limits of different lengths, or ``u_min > u_max`` somewhere.
    """

    u_min: tuple
    u_max: tuple
    input_names: tuple = ()
    _lo: np.ndarray = field(init=False, repr=False, compare=False)
    _hi: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo = np.array(self.u_min, dtype=float).reshape(-1)
        hi = np.array(self.u_max, dtype=float).reshape(-1)
        if lo.size != hi.size:
            raise ParameterError("u_max", list(self.u_max), f"{lo.size} numbers, as many as "
                                 "u_min")
        if np.any(lo > hi):
            raise ParameterError("u_min", lo.tolist(), f"u_min <= u_max = {hi.tolist()}")
        object.__setattr__(self, "u_min", tuple(lo.tolist()))
        object.__setattr__(self, "u_max", tuple(hi.tolist()))
        object.__setattr__(self, "_lo", lo)
        object.__setattr__(self, "_hi", hi)

    @classmethod
    def of(cls, model: Any, u_min: Sequence[float] = (), u_max: Sequence[float] = ()
           ) -> ActuatorLimits:
        """The limits ``plant_sim`` applies to ``model``: ``u_min`` / ``u_max`` as given
        (its parameters), an empty one ``-u_bound`` / ``+u_bound`` of the model.

        Raises
        ------
        ParameterError
            A limit with another number of values than the model has inputs, or
            ``u_min > u_max``.
        """
        m, names = model.n_inputs, tuple(model.input_names)
        for name, lim in (("u_min", u_min), ("u_max", u_max)):
            if len(lim) and len(lim) != m:
                raise ParameterError(name, list(lim), f"empty or {m} numbers "
                                     f"({', '.join(names)})")
        bound = float(model.u_bound)
        return cls(tuple(u_min) if len(u_min) else (-bound,) * m,
                   tuple(u_max) if len(u_max) else (bound,) * m, names)

    def saturates(self, u: Any) -> Any:
        """Whether ``u`` (shape (m,) or (N, m)) leaves the limits: a bool, or one per row."""
        u = np.asarray(u, dtype=float)
        out = np.any((u < self._lo) | (u > self._hi), axis=-1)
        return bool(out) if out.ndim == 0 else out

    def sat(self, u: Any) -> np.ndarray:
        """sat(u), eq. (sat): ``u`` itself when it is inside the limits (the same floats),
        else clipped componentwise to them."""
        u = np.asarray(u, dtype=float)
        return np.minimum(np.maximum(u, self._lo), self._hi)

    def describe(self) -> str:
        """The limits in words, e.g. ``v in [-1, 1]``."""
        names = self.input_names or tuple(f"u{i + 1}" for i in range(len(self.u_min)))
        return ", ".join(f"{n} in [{lo:g}, {hi:g}]"
                         for n, lo, hi in zip(names, self.u_min, self.u_max))
