"""A plant and its CLF of one's own, from a Python module (``model: python``; lyapet's own).

``model_params.entry`` names a factory: ``package.module:factory``, ``path/to/file.py:factory``
(a path relative to the working directory, or absolute), or a name an installed package
registers in the entry-point group ``lyapet.systems``. The factory is called with no
argument, or with ``model_params.params`` as one float array when that list is not empty,
and returns an object with (docs/your_system.md):

========================  =====================================================================
``state_names``           n names of the states (as published in ``JointState.name``)
``input_names``           m names of the inputs
``f(t, x, u, params)``    the plant's right-hand side x' = f(t, x, u), a vector of n
``V(x)``                  the CLF, a number
``grad_V(x)``             its gradient V'(x), a vector of n
``U(x)``                  the gamma-stabilising feedback, a vector of m (eq. (inf-u-gamma))
``gamma(v)``              the rate function, a number for v >= 0
``params`` (optional)     passed to ``f`` as its fourth argument (default None)
``Gamma(s)``,             Gamma of eq. (Gamma) and its inverse in closed form (optional; else
``Gamma_inv(r)``          quadrature), with ``Gamma_low`` / ``Gamma_high``, Gamma's limits at
                          0 and infinity (default -inf and +inf)
``gamma_nondecreasing``   True when gamma is non-decreasing (optional; the tau~ branch of
                          eq. (tau-final))
``u_bound`` (optional)    the actuator limit: each input within +-u_bound (default 1000;
                          beyond it a control acts saturated)
========================  =====================================================================

Functions may take one point (1-D arrays) or broadcast over leading axes; lyapet finds out
which at load time, comparing a batch call with calls point by point, and loops where a
function does not broadcast. Anything missing, a call that raises or a result of the wrong
shape is refused at load with :class:`~lyapet_plant_sim.core.params.ParameterError` naming
``model_params.entry`` and what is wrong. The module is ROS-free.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lyapet_plant_sim.core.params import ParameterError, param, validate

__all__ = ["PythonParams", "UserSystem", "load_system", "ENTRY_POINT_GROUP", "REQUIRED"]

#: the entry-point group in which installed packages register their systems by name
ENTRY_POINT_GROUP = "lyapet.systems"
#: the members a system must have
REQUIRED = ("state_names", "input_names", "f", "V", "grad_V", "U", "gamma")

_LOADED: dict[tuple, UserSystem] = {}


@dataclass(frozen=True)
class PythonParams:
    """Parameters of the ``python`` model: where the system comes from."""

    entry: str = param("", "the system's factory: 'package.module:factory', "
                       "'path/to/file.py:factory' or a name registered in the entry-point "
                       "group lyapet.systems (docs/your_system.md)",
                       allowed_text="module:factory, file.py:factory or a registered name")
    params: tuple = param((), "numbers passed to the factory as one array (empty: the "
                          "factory is called with no argument)")

    def __post_init__(self) -> None:
        validate(self)
        self.system       # noqa: B018 - load now: a bad entry is refused at start-up

    @property
    def system(self) -> UserSystem:
        """The loaded system (one per entry and params in a process: the parameters stay
        plain data, picklable into worker processes)."""
        return load_system(self.entry, self.params)


def _refuse(entry: str, what: str) -> ParameterError:
    return ParameterError("entry", entry, f"a system factory (docs/your_system.md): {what}")


def _factory(entry: str) -> Callable[..., Any]:
    """The callable ``entry`` names (module:attr, file.py:attr or an entry-point name)."""
    if not entry:
        raise _refuse(entry, "no entry given")
    if ":" not in entry:
        found = [e for e in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
                 if e.name == entry]
        if not found:
            raise _refuse(entry, f"no ':' and no system of that name in the entry-point "
                                 f"group {ENTRY_POINT_GROUP}")
        try:
            return found[0].load()
        except Exception as e:  # noqa: BLE001 - a broken plug-in is a user error
            raise _refuse(entry, f"loading it raised {type(e).__name__}: {e}") from None
    where, _, attr = entry.rpartition(":")
    try:
        if where.endswith(".py"):
            path = Path(where).resolve()
            if not path.is_file():
                raise _refuse(entry, f"no file {path}")
            spec = importlib.util.spec_from_file_location(f"lyapet_user_{path.stem}", path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = module
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except ParameterError:
        raise
    except Exception as e:  # noqa: BLE001 - the user's module: any failure is refused
        raise _refuse(entry, f"importing {where} raised {type(e).__name__}: {e}") from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise _refuse(entry, f"{where} has no callable {attr!r}")
    return fn


def load_system(entry: str, params: tuple = ()) -> UserSystem:
    """Load, check and wrap the system ``entry`` names (cached per entry and params).

    Raises
    ------
    ParameterError
        Naming ``entry`` and what is wrong: a module that does not load, a missing member,
        a call that raises or returns the wrong shape.
    """
    key = (entry, tuple(params))
    if key not in _LOADED:
        factory = _factory(entry)
        try:
            obj = factory(np.array(params, dtype=float)) if params else factory()
        except Exception as e:  # noqa: BLE001
            raise _refuse(entry, f"the factory raised {type(e).__name__}: {e}") from None
        _LOADED[key] = UserSystem(entry, obj)
    return _LOADED[key]


class UserSystem:
    """A user's system, checked and wrapped so that every function broadcasts over leading
    axes (see the module notes).

    Parameters
    ----------
    entry : str
        Where it came from (named in errors).
    obj : object
        What the factory returned.
    """

    def __init__(self, entry: str, obj: Any):
        self.entry, self.obj = entry, obj
        missing = [k for k in REQUIRED if not hasattr(obj, k)]
        if missing:
            raise _refuse(entry, "the object lacks " + ", ".join(missing))
        self.state_names = self._names("state_names")
        self.input_names = self._names("input_names")
        self.params = getattr(obj, "params", None)
        self.u_bound = float(getattr(obj, "u_bound", 1e3))
        if not self.u_bound > 0:
            raise _refuse(entry, f"u_bound = {self.u_bound!r}, not > 0")
        self.gamma_nondecreasing = bool(getattr(obj, "gamma_nondecreasing", False))
        n, m = len(self.state_names), len(self.input_names)
        X = 0.1 * np.array([[(-1) ** (i + j) * (1 + 0.37 * i + 0.11 * j) for i in range(n)]
                            for j in range(3)])
        Uc = 0.1 * np.array([[(-1) ** j * (0.5 + 0.3 * i + 0.2 * j) for i in range(m)]
                             for j in range(3)])
        self._f = obj.f
        self._f_batched = self._batched("f", lambda x, u: obj.f(0.0, x, u, self.params),
                                        (n,), X, Uc)
        self._V = self._vector_fn("V", obj.V, (), X)
        self._grad_V = self._vector_fn("grad_V", obj.grad_V, (n,), X)
        self._U = self._vector_fn("U", obj.U, (m,), X)
        self._gamma = obj.gamma
        self._gamma_batched = self._batched("gamma", obj.gamma, (), np.array([0.5, 1.0, 2.5]),
                                            scalar=True)
        self.Gamma = self.Gamma_inv = None
        if callable(getattr(obj, "Gamma", None)) and callable(getattr(obj, "Gamma_inv", None)):
            self.Gamma = self._scalar("Gamma", obj.Gamma, 2.0)
            self.Gamma_inv = self._scalar("Gamma_inv", obj.Gamma_inv, float(obj.Gamma(2.0)))
        self.Gamma_low = float(getattr(obj, "Gamma_low", -np.inf))
        self.Gamma_high = float(getattr(obj, "Gamma_high", np.inf))

    # -- the protocol, broadcasting over leading axes -----------------------------------
    def f(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' = f(t, x, u, params), shape of ``x``."""
        return _broadcast(lambda a, b: self._f(t, a, b, self.params), (len(self.state_names),),
                          self._f_batched, x, u)

    def V(self, x: np.ndarray) -> np.ndarray:
        """V(x), shape ``x.shape[:-1]``."""
        return self._V(x)

    def grad_V(self, x: np.ndarray) -> np.ndarray:
        """V'(x), shape of ``x``."""
        return self._grad_V(x)

    def U(self, x: np.ndarray) -> np.ndarray:
        """U(x), shape ``x.shape[:-1] + (m,)``."""
        return self._U(x)

    def gamma(self, v) -> np.ndarray:
        """gamma(v), shape of ``v``."""
        v = np.asarray(v, dtype=float)
        if v.ndim == 0:
            return np.asarray(self._gamma(float(v)), dtype=float).reshape(())
        if self._gamma_batched:
            return np.asarray(self._gamma(v), dtype=float).reshape(v.shape)
        return np.array([float(np.asarray(self._gamma(float(a))).reshape(()))
                         for a in v.ravel()]).reshape(v.shape)

    def _names(self, key: str) -> tuple[str, ...]:
        names = getattr(self.obj, key)
        if isinstance(names, str) or not all(isinstance(s, str) and s for s in names):
            raise _refuse(self.entry, f"{key} must be a sequence of non-empty strings, got "
                                      f"{names!r}")
        names = tuple(names)
        if not names or len(set(names)) != len(names):
            raise _refuse(self.entry, f"{key} must be distinct and at least one, got "
                                      f"{list(names)}")
        return names

    def _scalar(self, key: str, fn: Callable, probe: float) -> Callable:
        try:
            value = np.asarray(fn(probe), dtype=float)
        except Exception as e:  # noqa: BLE001
            raise _refuse(self.entry, f"{key}({probe:g}) raised {type(e).__name__}: {e}"
                          ) from None
        if value.shape not in ((), (1,)):
            raise _refuse(self.entry, f"{key} returned shape {value.shape}, not a number")
        return fn

    def _vector_fn(self, key: str, fn: Callable, shape: tuple, X: np.ndarray) -> Callable:
        batched = self._batched(key, fn, shape, X)
        return lambda x: _broadcast(fn, shape, batched, x)

    def _batched(self, key: str, fn: Callable, shape: tuple, *probes: np.ndarray,
                 scalar: bool = False) -> bool:
        """Check ``fn`` on the probe points (it raises nothing, its results have ``shape``)
        and tell whether it broadcasts: a batch call equal to the calls point by point."""
        rows = []
        for args in zip(*probes):
            args = tuple(float(a) for a in args) if scalar else args
            try:
                out = np.asarray(fn(*args), dtype=float)
            except Exception as e:  # noqa: BLE001 - the user's code: any failure is refused
                raise _refuse(self.entry, f"{key}({', '.join(map(_show, args))}) raised "
                                          f"{type(e).__name__}: {e}") from None
            if out.shape != shape and not (shape == () and out.shape == (1,)):
                raise _refuse(self.entry, f"{key} returned shape {out.shape}, expected "
                                          + (str(shape) if shape else "a number"))
            rows.append(out.reshape(shape))
        expected = np.stack(rows)
        try:
            batch = np.asarray(fn(*probes), dtype=float)
        except Exception:  # noqa: BLE001 - it takes one point at a time
            return False
        return batch.shape == expected.shape and bool(np.allclose(
            batch, expected, rtol=1e-12, atol=1e-300, equal_nan=True))


def _broadcast(fn: Callable, shape: tuple, batched: bool, *args) -> np.ndarray:
    """``fn`` of vectors (last axis) over the leading axes of ``args``: one call when it
    broadcasts, else one call per point."""
    args = [np.asarray(a, dtype=float) for a in args]
    leads = {a.shape[:-1] for a in args}
    if len(leads) == 1 and (batched or not next(iter(leads))):
        lead = next(iter(leads))                    # one call on the arrays as they are
        return np.asarray(fn(*args), dtype=float).reshape(lead + shape)
    lead = np.broadcast_shapes(*leads)
    flat = [np.broadcast_to(a, lead + a.shape[-1:]).reshape(-1, a.shape[-1]) for a in args]
    if batched:
        return np.asarray(fn(*flat), dtype=float).reshape(lead + shape)
    out = [np.asarray(fn(*row), dtype=float).reshape(shape) for row in zip(*flat)]
    return np.stack(out).reshape(lead + shape)


def _show(a: Any) -> str:
    a = np.asarray(a, dtype=float)
    return f"{float(a):.6g}" if a.ndim == 0 else "[" + ", ".join(f"{v:.6g}" for v in a) + "]"
