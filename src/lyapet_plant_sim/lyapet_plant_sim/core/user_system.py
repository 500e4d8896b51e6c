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
``model_params.entry`` and what is wrong; so is a factory or member that raises
``SystemExit`` (``entry: builtins:exit``), and a gamma that is not positive where it is
probed (v = 0.5, 1, 2.5).

An entry is code: loading it runs the module in every process that loads it (each node
that needs the dynamics or the CLF, the command line). A file entry is refused unless it
is trusted as ssh trusts a key file: owned by the user (or root), not writable by group
or others, in a directory that others cannot write to (unless it is sticky, as ``/tmp``).
The module is ROS-free.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import os
import stat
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
#: what the user's code may raise that is refused as a user error (SystemExit too: a
#: factory that exits must not end the process with status 0 and no word)
_USER_ERRORS = (Exception, SystemExit)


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
    def E_matrix(self) -> np.ndarray | None:
        """The system's E of x' = f + E w (None: I, the perturbation's default)."""
        return self.system.E

    @property
    def system(self) -> UserSystem:
        """The loaded system (one per entry and params in a process: the parameters stay
        plain data, picklable into worker processes)."""
        return load_system(self.entry, self.params)


def _refuse(entry: str, what: str) -> ParameterError:
    what = " ".join(what.split())          # one line, whatever the user's message holds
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
        except _USER_ERRORS as e:  # a broken plug-in is a user error
            raise _refuse(entry, f"loading it raised {type(e).__name__}: {e}") from None
    where, _, attr = entry.rpartition(":")
    try:
        if where.endswith(".py"):
            path = Path(where).resolve()
            if not path.is_file():
                raise _refuse(entry, f"no file {path}")
            _trusted(entry, path)
            spec = importlib.util.spec_from_file_location(f"lyapet_user_{path.stem}", path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = module
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except ParameterError:
        raise
    except _USER_ERRORS as e:  # the user's module: any failure is refused
        raise _refuse(entry, f"importing {where} raised {type(e).__name__}: {e}") from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise _refuse(entry, f"{where} has no callable {attr!r}")
    return fn


def _trusted(entry: str, path: Path) -> None:
    """Refuse a file entry others could have written (see the module notes)."""
    st, me = path.stat(), os.geteuid()
    if st.st_mode & 0o022:
        raise _refuse(entry, f"{path} is writable by group or others (mode "
                             f"{stat.S_IMODE(st.st_mode):04o}); it runs as your code: "
                             f"chmod go-w {path}")
    if st.st_uid not in (me, 0):
        raise _refuse(entry, f"{path} is owned by uid {st.st_uid}, not by you (uid {me}) "
                             f"or root; it runs as your code")
    d = path.parent.stat()
    if d.st_mode & 0o022 and not d.st_mode & stat.S_ISVTX:
        raise _refuse(entry, f"its directory {path.parent} is writable by group or others "
                             f"(mode {stat.S_IMODE(d.st_mode):04o}) and not sticky: anyone "
                             f"allowed could replace the file")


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
        except _USER_ERRORS as e:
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
        probes = np.array([0.5, 1.0, 2.5])
        self._gamma_batched = self._batched("gamma", obj.gamma, (), probes, scalar=True)
        g = self.gamma(probes)
        if not np.all(np.isfinite(g) & (g > 0)):
            bad = int(np.flatnonzero(~(np.isfinite(g) & (g > 0)))[0])
            raise _refuse(entry, f"gamma({probes[bad]:g}) = {g[bad]:g}: gamma must be "
                                 f"positive for v > 0 (a rate function, eq. (inf-u-gamma))")
        self.Gamma = self.Gamma_inv = None
        if callable(getattr(obj, "Gamma", None)) and callable(getattr(obj, "Gamma_inv", None)):
            self.Gamma = self._scalar("Gamma", obj.Gamma, 2.0)
            self.Gamma_inv = self._scalar("Gamma_inv", obj.Gamma_inv, float(obj.Gamma(2.0)))
        self.Gamma_low = float(getattr(obj, "Gamma_low", -np.inf))
        self.Gamma_high = float(getattr(obj, "Gamma_high", np.inf))
        self.E = self._disturbance_matrix(getattr(obj, "E", None), n)

    def _disturbance_matrix(self, E: Any, n: int) -> np.ndarray | None:
        """The optional E of x' = f + E w (n x q; None: I), checked."""
        if E is None:
            return None
        try:
            E = np.array(E, dtype=float)
        except (TypeError, ValueError):
            raise _refuse(self.entry, "E is not an array of numbers") from None
        E = E[:, None] if E.ndim == 1 else E
        if E.ndim != 2 or E.shape[0] != n or not E.shape[1] or not np.isfinite(E).all():
            raise _refuse(self.entry, f"E has shape {E.shape}, not ({n}, q) of finite "
                                      "numbers")
        return E

    # -- the protocol, broadcasting over leading axes -----------------------------------
    # (a call that raises at run time is refused as at load: ParameterError naming
    # model_params.entry, the function and what it raised; never a bare traceback)
    def f(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' = f(t, x, u, params), shape of ``x``."""
        return self._guarded(f"f at t = {t:g}", lambda: _broadcast(
            lambda a, b: self._f(t, a, b, self.params), (len(self.state_names),),
            self._f_batched, x, u))

    def V(self, x: np.ndarray) -> np.ndarray:
        """V(x), shape ``x.shape[:-1]``."""
        return self._guarded("V", lambda: self._V(x))

    def grad_V(self, x: np.ndarray) -> np.ndarray:
        """V'(x), shape of ``x``."""
        return self._guarded("grad_V", lambda: self._grad_V(x))

    def U(self, x: np.ndarray) -> np.ndarray:
        """U(x), shape ``x.shape[:-1] + (m,)``."""
        return self._guarded("U", lambda: self._U(x))

    def gamma(self, v) -> np.ndarray:
        """gamma(v), shape of ``v``."""
        return self._guarded("gamma", lambda: self._gamma_of(v))

    def _guarded(self, what: str, call: Callable[[], np.ndarray]) -> np.ndarray:
        try:
            return call()
        except ParameterError:
            raise
        except _USER_ERRORS as e:
            raise ParameterError("model_params.entry", self.entry, "a system whose "
                                 "functions do not raise (docs/your_system.md): " + " ".join(
                                     f"{what} raised {type(e).__name__}: {e}".split())
                                 ) from None

    def _gamma_of(self, v) -> np.ndarray:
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
        except _USER_ERRORS as e:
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
            except _USER_ERRORS as e:  # the user's code: any failure is refused
                raise _refuse(self.entry, f"{key}({', '.join(map(_show, args))}) raised "
                                          f"{type(e).__name__}: {e}") from None
            if out.shape != shape and not (shape == () and out.shape == (1,)):
                raise _refuse(self.entry, f"{key} returned shape {out.shape}, expected "
                                          + (str(shape) if shape else "a number"))
            rows.append(out.reshape(shape))
        expected = np.stack(rows)
        try:
            batch = np.asarray(fn(*probes), dtype=float)
        except _USER_ERRORS:  # it takes one point at a time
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
