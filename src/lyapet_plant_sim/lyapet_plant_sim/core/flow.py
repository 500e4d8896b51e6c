"""Zero-order-hold flows: the plant's state under a control held constant.

:class:`ZohFlow` is the one integrator used by both the offline sampled simulator and
the ``plant_sim`` node, so that the states a node publishes over DDS are the same
floating-point numbers the offline reference computes.

* Affine plants (``x' = A x + B u + c``) are propagated exactly with the matrix
  exponential of the augmented generator ``[[A, B u + c], [0, 0]]``.
* Other plants use ``solve_ivp`` (DOP853, dense output) in chunks of geometrically
  growing length (``chunk``, 2 ``chunk``, 4 ``chunk``, ... after ``t0``), integrated only
  as far as queried: a short sampling interval costs a short integration, a long one
  O(log) chunks. A chunk starts only from the end state of the previous one, so the
  states do not depend on the order of the queries.

A solver failure raises :class:`IntegrationError`; it is never swallowed.

The module is ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from lyapet_plant_sim.core.models import PlantModel
from lyapet_plant_sim.core.params import param, validate

__all__ = ["FlowOptions", "IntegrationError", "ZohPropagator", "ZohFlow", "affine_generator"]


class IntegrationError(RuntimeError):
    """The ODE solver failed (``solve_ivp`` status -1) or produced non-finite states."""


@dataclass(frozen=True)
class FlowOptions:
    """Integrator settings for non-affine plants."""

    rtol: float = param(1e-10, "relative tolerance of solve_ivp", low=0.0, low_open=True,
                        high=1e-3)
    atol: float = param(1e-12, "absolute tolerance of solve_ivp", low=0.0, low_open=True,
                        high=1e-3)
    max_step: float = param(float("inf"), "largest solver step [s] (inf: set by the "
                            "tolerances alone)", low=0.0, low_open=True, finite=False)
    chunk: float = param(0.05, "length of the first dense-output chunk [s]; each next "
                         "chunk is twice as long", low=0.0, low_open=True)

    def __post_init__(self) -> None:
        validate(self)


def affine_generator(A: np.ndarray, B: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Generator ``M`` with ``d/dt [x; u; 1] = M [x; u; 1]`` for ``x' = A x + B u + c``.

    The held control is part of the augmented state, so ``expm(M dt)`` does not depend
    on ``u`` and one cache of transition matrices serves every sampling interval.
    """
    n, m = B.shape
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n] = A
    M[:n, n:n + m] = B
    M[:n, -1] = c
    return M


class ZohPropagator:
    """Propagates one plant under zero-order-hold controls.

    Parameters
    ----------
    model : PlantModel
        The plant.
    params : object
        The model's validated parameter dataclass.
    options : FlowOptions, optional
        Integrator settings (non-affine plants only).
    exact : bool, optional
        Use the matrix exponential when the plant is affine (default). ``False``
        integrates numerically even then (a cross-check).
    """

    def __init__(self, model: PlantModel, params: Any, options: FlowOptions | None = None,
                 exact: bool = True, cache_size: int = 1 << 16):
        self.model = model
        self.params = params
        self.options = options or FlowOptions()
        ab = model.affine(params) if (exact and model.affine is not None) else None
        self.M = None if ab is None else affine_generator(*ab)
        self._cache: dict[float, np.ndarray] = {}
        self._cache_size = cache_size

    @property
    def is_affine(self) -> bool:
        """True when flows are computed exactly by the matrix exponential."""
        return self.M is not None

    def transitions(self, dts: np.ndarray) -> np.ndarray:
        """``expm(M dt)`` for each ``dt`` (affine plants), shape ``(len(dts), N, N)``."""
        dts = np.asarray(dts, dtype=float).reshape(-1)
        if dts.size == 1:                      # the per-sample path of the node
            key = float(dts[0])
            hit = self._cache.get(key)
            if hit is None:
                hit = expm(self.M * key)
                if len(self._cache) >= self._cache_size:
                    self._cache.clear()
                self._cache[key] = hit
            return hit[None]
        out = np.empty((dts.size,) + self.M.shape)
        missing = []
        for i, dt in enumerate(dts):
            hit = self._cache.get(float(dt))
            if hit is None:
                missing.append(i)
            else:
                out[i] = hit
        if missing:
            idx = np.array(missing)
            out[idx] = expm(self.M[None, :, :] * dts[idx, None, None])
            if len(self._cache) + len(idx) > self._cache_size:
                self._cache.clear()
            for i in idx:
                self._cache[float(dts[i])] = out[i]
        return out

    def flow(self, x0: Any, u: Any, t0: float) -> ZohFlow:
        """The flow from ``x(t0) = x0`` with ``u`` held."""
        return ZohFlow(self, x0, u, t0)


class ZohFlow:
    """State ``x(t)`` of ``x' = f(t, x, u)`` from ``x(t0) = x0`` with ``u`` held constant.

    Built by :meth:`ZohPropagator.flow`.
    """

    def __init__(self, prop: ZohPropagator, x0: Any, u: Any, t0: float):
        self.prop = prop
        self.x0 = np.array(x0, dtype=float)
        self.u = np.array(u, dtype=float)
        self.t0 = float(t0)
        self._z0 = np.concatenate([self.x0, self.u, [1.0]])
        self._chunks: list[_Chunk] = []   # dense-output chunks, in order

    def state_at(self, t: float) -> np.ndarray:
        """State at time ``t >= t0``."""
        return self.states_after(np.array([float(t) - self.t0]))[0]

    def sample(self, j: int, h: float) -> np.ndarray:
        """State ``j`` sampling periods ``h`` after ``t0`` (``j >= 0``).

        The offset is computed as ``j * h`` from the integer ``j``, so the offline sampled
        simulator and the plant node ask for bit-identical offsets (and an affine plant's
        transition matrix comes from the cache after the first interval).
        """
        return self.states_after(np.array([j * h]))[0]

    def states_at(self, ts: np.ndarray) -> np.ndarray:
        """States at the times ``ts`` (all ``>= t0``), shape ``(len(ts), n)``."""
        return self.states_after(np.asarray(ts, dtype=float).reshape(-1) - self.t0)

    def states_after(self, dts: np.ndarray) -> np.ndarray:
        """States at ``t0 + dt`` for each ``dt >= 0``, shape ``(len(dts), n)``.

        For affine plants the transition matrices are cached by ``dt``, so scanning
        the same offsets after every event costs one matrix product each.
        """
        dts = np.asarray(dts, dtype=float).reshape(-1)
        if np.any(dts < 0.0):
            raise ValueError(f"ZohFlow: a requested time is before the flow start {self.t0}")
        n = self.prop.model.n_states
        if self.prop.M is not None:
            return (self.prop.transitions(dts) @ self._z0)[:, :n]
        L = self.prop.options.chunk
        which = np.floor(np.log2(dts / L + 1.0)).astype(int)    # [L(2^i - 1), L(2^(i+1) - 1))
        out = np.empty((dts.size, n))
        for i in np.unique(which):
            sel = which == i
            out[sel] = np.asarray(self._chunk_for(i).sol(self.t0 + dts[sel])).T.reshape(-1, n)
        return out

    def _chunk_for(self, i: int) -> _Chunk:
        L = self.prop.options.chunk
        while len(self._chunks) <= i:
            j = len(self._chunks)
            ta = self.t0 + L * (2 ** j - 1)
            xa = self.x0 if j == 0 else self._chunks[-1].end
            self._chunks.append(self._integrate(ta, self.t0 + L * (2 ** (j + 1) - 1), xa))
        return self._chunks[i]

    def _integrate(self, ta: float, tb: float, xa: np.ndarray) -> _Chunk:
        from scipy.integrate import solve_ivp  # loaded by the plants that need it (1 s)
        o, model = self.prop.options, self.prop.model
        f, u, p = model.f, self.u, self.prop.params
        res = solve_ivp(lambda t, x: f(t, x, u, p), (ta, tb), xa, method="DOP853",
                        rtol=o.rtol, atol=o.atol, max_step=o.max_step, dense_output=True)
        if res.status < 0 or not np.all(np.isfinite(res.y[:, -1])):
            raise IntegrationError(f"{model.name}: solve_ivp failed on [{ta}, {tb}] "
                                   f"from x = {xa.tolist()}: {res.message}")
        return _Chunk(res.sol, res.y[:, -1].copy())


@dataclass(frozen=True)
class _Chunk:
    sol: Any
    end: np.ndarray
