"""What a real plant adds to the monitor's model (lyapet's own, not the paper's):
measurement noise, an additive disturbance and model mismatch.

* **Measurement noise**: the plant publishes y_k = x(t_k) + n_k, each component within
  its bound, ``|n_k,i| <= b_i``. ``uniform`` draws n_k,i uniformly on [-b_i, b_i];
  ``gaussian`` draws it normal with standard deviation b_i / 3, clipped at the bound.
  n_k depends on (``noise_seed``, k) only, so the node and the offline simulator publish
  the same noise whatever the order they ask in.
* **Disturbance**: the plant integrates x' = f(x, u) + E w(t), eq. (dist) of
  docs/robustness.md. w is held over each sample interval at its value at the interval's
  midpoint, w_k = w(t_k + h/2) (exact for a step on the grid, second order for a ramp),
  so an affine plant stays exact: x' = A x + [B E] [u; w_k] + c. E is the model's: the
  ACC's is e_d (w is the lead vehicle's speed less v0: d' = v0 + w - v), ``acc_lead``'s
  e_v_lead (w is the lead's acceleration; its speed is a measured state), a ``linear``
  plant's is ``model_params.E`` (default I), a ``python`` plant's its factory's ``E``
  (default I), every other model's I (integrator: 1).
* **Mismatch**: the plant integrates with ``plant_model_params`` in place of the model's
  parameters (the monitor keeps its model).

With no noise, disturbance or mismatch (the defaults) nothing changes: the plant is the
model, to the bit. The module is ROS-free.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from lyapet_plant_sim.core.flow import FlowOptions, ZohPropagator
from lyapet_plant_sim.core.models import PlantModel
from lyapet_plant_sim.core.params import ParameterError, param_infos
from lyapet_plant_sim.core.sampling import sample_time

__all__ = ["NOISE_KINDS", "DISTURBANCES", "DISTURBANCE_TEXT", "Disturbance", "Perturbation",
           "parse_disturbance", "parse_mismatch", "noise_at", "disturbance_matrix"]

NOISE_KINDS = ("uniform", "gaussian")
#: each disturbance kind: its parameters, and what it is
DISTURBANCES = {
    "step": (("A", "T0"), "w = A from t = T0 on"),
    "sine": (("A", "F"), "w = A sin(2 pi F t), F in Hz"),
    "uniform": (("B", "T"), "w uniform on [-B, B], drawn anew every T s (T optional, "
                            "default 0.1), seeded by disturbance_seed"),
    "lead_brake": (("A", "T0", "D"), "the lead vehicle brakes at A m/s^2 from t = T0 for "
                                     "D s: w = -A min(max(t - T0, 0), D)"),
}
DISTURBANCE_TEXT = ("'' (none) or NAME:P1:P2...: " + "; ".join(
    f"{k}:{':'.join(p)}" for k, (p, _) in DISTURBANCES.items()))


@dataclass(frozen=True)
class Disturbance:
    """A disturbance signal w(t) of one kind, with its bound ``|w(t)| <= bound``.

    Parameters
    ----------
    kind : str
        A key of :data:`DISTURBANCES`.
    p : tuple of float
        Its parameters, in the order :data:`DISTURBANCES` lists them.
    seed : int
        ``uniform`` only: the draws depend on (seed, hold interval) alone.
    """

    kind: str
    p: tuple
    seed: int = 0
    #: w is a rate (``acc_lead``: the lead's acceleration): ``lead_brake`` is then -A
    #: over [T0, T0 + D), not the speed it takes off
    rate: bool = False

    @property
    def bound(self) -> float:
        """sup |w(t)|, the disturbance's bound (each component's)."""
        if self.kind == "lead_brake" and not self.rate:
            return abs(self.p[0]) * self.p[2]
        return abs(self.p[0])

    def w(self, t: float, q: int) -> np.ndarray:
        """w(t), ``q`` components (independent draws for ``uniform``, else equal)."""
        k, p = self.kind, self.p
        if k == "step":
            return np.full(q, p[0] if t >= p[1] else 0.0)
        if k == "sine":
            return np.full(q, p[0] * math.sin(2.0 * math.pi * p[1] * t))
        if k == "lead_brake" and self.rate:
            return np.full(q, -p[0] if p[1] <= t < p[1] + p[2] else 0.0)
        if k == "lead_brake":
            return np.full(q, -p[0] * min(max(t - p[1], 0.0), p[2]))
        j = math.floor(t / p[1])
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.seed, j])))
        return rng.uniform(-p[0], p[0], q)


def parse_disturbance(text: str, seed: int = 0, name: str = "disturbance"
                      ) -> Disturbance | None:
    """The :class:`Disturbance` ``text`` names (``''``: None).

    Raises
    ------
    ParameterError
        Naming ``name`` and the kinds with their parameters.
    """
    if not text.strip():
        return None
    kind, *rest = text.strip().split(":")
    spec = DISTURBANCES.get(kind)
    try:
        values = tuple(float(v) for v in rest)
    except ValueError:
        values = ()
        spec = None
    if kind == "uniform" and len(values) == 1:
        values += (0.1,)
    if (spec is None or len(values) != len(spec[0])
            or not all(map(math.isfinite, values))
            or (kind in ("uniform", "lead_brake") and values[0] < 0)
            or (kind == "uniform" and values[1] <= 0)
            or (kind == "lead_brake" and values[2] < 0)):
        raise ParameterError(name, text, DISTURBANCE_TEXT + " (finite numbers; B, T, D "
                             "and a braking A >= 0, T > 0)")
    return Disturbance(kind, values, seed)


def parse_mismatch(text: str, params: Any, name: str = "plant_model_params") -> Any:
    """The model parameters ``params`` with the ``key=value,...`` of ``text`` in place
    (a list value in brackets: ``A=[0,1,-2,-3]``); ``''``: ``params`` itself.

    Raises
    ------
    ParameterError
        Naming ``name``: an unknown key, a malformed entry or a value the model refuses.
    """
    if not text.strip():
        return params
    keys = {i.name: i for i in param_infos(params)}
    changes: dict[str, Any] = {}
    for entry in _split(text):
        key, eq, value = entry.partition("=")
        key = key.strip()
        if not eq or key not in keys:
            raise ParameterError(name, text, "key=value,... with keys among "
                                 + ", ".join(keys) + " (a list in brackets: A=[0,1])")
        changes[key] = _value(value.strip(), keys[key].default, name, text)
    try:
        return dataclasses.replace(params, **changes)
    except ParameterError as e:
        raise ParameterError(f"{name}: {e.name}", e.value, e.allowed) from None


def _split(text: str) -> list[str]:
    """``text`` split at the commas outside brackets."""
    out, depth, cur = [], 0, ""
    for c in text:
        depth += (c == "[") - (c == "]")
        if c == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += c
    return [e for e in [*out, cur] if e.strip()]


def _value(text: str, default: Any, name: str, whole: str) -> Any:
    try:
        if isinstance(default, (tuple, list)):
            inner = text.removeprefix("[").removesuffix("]")
            return tuple(float(v) for v in inner.split(",") if v.strip())
        if isinstance(default, str):
            return text
        return float(text)
    except ValueError:
        raise ParameterError(name, whole, f"a number for each key ({text!r} is not)") from None


def noise_at(bounds: np.ndarray, kind: str, seed: int, k: int) -> np.ndarray:
    """n_k, the measurement noise of sample ``k``: ``|n_k,i| <= bounds[i]``, a function of
    (``seed``, ``k``) alone (module docstring)."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, k])))
    if kind == "uniform":
        return rng.uniform(-bounds, bounds)
    return np.clip(rng.normal(0.0, bounds / 3.0), -bounds, bounds)


def disturbance_matrix(model: PlantModel, params: Any) -> np.ndarray:
    """E of x' = f(x, u) + E w (module docstring), shape (n, q)."""
    n = model.n_states
    if model.name == "acc":
        return np.array([[1.0], [0.0], [0.0]])
    if model.name == "acc_lead":                       # w: the lead's acceleration
        return np.array([[0.0], [0.0], [0.0], [1.0]])
    E = getattr(params, "E_matrix", None)       # linear: model_params.E; python: its E
    return np.eye(n) if E is None else E


def _disturbed(model: PlantModel, E: np.ndarray) -> PlantModel:
    """The model with inputs [u; w]: f(t, x, u) + E w (affine: [B E])."""
    m, f, affine = model.n_inputs, model.f, model.affine

    def f_w(t, x, uw, p):
        uw = np.asarray(uw, dtype=float)
        return f(t, x, uw[..., :m], p) + uw[..., m:] @ E.T

    def affine_w(p):
        ab = affine(p) if affine is not None else None
        return None if ab is None else (ab[0], np.hstack([ab[1], E]), ab[2])

    names = tuple(f"w{j + 1}" for j in range(E.shape[1]))
    return dataclasses.replace(model, input_names=model.input_names + names, f=f_w,
                               affine=affine_w if affine is not None else None, bind=None)


@dataclass(frozen=True)
class Perturbation:
    """The plant's departures from the model, validated for one model.

    Build it with :meth:`of`. ``noise`` is None without measurement noise,
    ``disturbance`` None without a disturbance, and ``plant_params`` the monitor's own
    parameters without mismatch.
    """

    noise: np.ndarray | None = None
    noise_kind: str = "uniform"
    noise_seed: int = 0
    disturbance: Disturbance | None = None
    E: np.ndarray | None = None
    plant_params: Any = None
    mismatch: str = ""
    model_params: Any = None           # the monitor's model's, which plant_params replace

    @classmethod
    def of(cls, model: PlantModel, model_params: Any, measurement_noise=(),
           noise_kind: str = "uniform", noise_seed: int = 0, disturbance: str = "",
           disturbance_seed: int = 0, plant_model_params: str = "") -> Perturbation:
        """Validate the plant's settings (:class:`~.run_config.PlantConfig`) for ``model``.

        Raises
        ------
        ParameterError
            Naming the setting: a noise bound per state component (each >= 0), a known
            noise kind, a disturbance of :data:`DISTURBANCES`, mismatch keys of the model.
        """
        n = model.n_states
        b = np.asarray(measurement_noise, dtype=float)
        if b.size and (b.size != n or not np.all(np.isfinite(b)) or np.any(b < 0)):
            raise ParameterError("measurement_noise", list(measurement_noise),
                                 f"empty (none) or {n} finite bounds >= 0, one per state "
                                 f"({', '.join(model.state_names)}), in its units")
        if noise_kind not in NOISE_KINDS:
            raise ParameterError("noise_kind", noise_kind, "one of " + ", ".join(
                map(repr, NOISE_KINDS)))
        w = parse_disturbance(disturbance, disturbance_seed)
        if w is not None and model.name == "acc_lead":
            w = dataclasses.replace(w, rate=True)
        plant = parse_mismatch(plant_model_params, model_params)
        if plant is not model_params and model.for_params(plant).n_states != n:
            raise ParameterError("plant_model_params", plant_model_params,
                                 f"parameters of a plant with the model's {n} states")
        return cls(noise=b if b.size and np.any(b > 0) else None, noise_kind=noise_kind,
                   noise_seed=noise_seed, disturbance=w,
                   E=None if w is None else disturbance_matrix(model, plant),
                   plant_params=plant, mismatch=plant_model_params.strip(),
                   model_params=model_params)

    @property
    def active(self) -> bool:
        """Whether the plant differs from the model at all."""
        return self.noise is not None or self.disturbance is not None or bool(self.mismatch)

    def measure(self, x: np.ndarray, k: int) -> np.ndarray:
        """y_k = x(t_k) + n_k, what the plant publishes for sample ``k``."""
        if self.noise is None:
            return x
        return x + noise_at(self.noise, self.noise_kind, self.noise_seed, k)

    def propagator(self, model: PlantModel, model_params: Any,
                   options: FlowOptions | None = None, exact: bool = True) -> ZohPropagator:
        """The propagator of the plant as it is: the mismatched parameters, and inputs
        [u; w] when disturbed (the model's own propagator when neither); ``exact`` as
        :class:`~.flow.ZohPropagator`'s."""
        params = model_params if self.plant_params is None else self.plant_params
        plant = model.for_params(params) if params is not model_params else model
        if self.disturbance is not None:
            plant = _disturbed(plant, self.E)
        return ZohPropagator(plant, params, options, exact=exact)

    def w_of(self, h: float) -> Callable[[int], np.ndarray] | None:
        """k -> w_k = w(t_k + h/2), the disturbance held over sample interval k (None
        without one)."""
        if self.disturbance is None:
            return None
        d, q = self.disturbance, self.E.shape[1]
        return lambda k: d.w(sample_time(k, h) + 0.5 * h, q)

    def describe(self) -> dict:
        """The perturbation as a report gives it (JSON-ready)."""
        d = self.disturbance
        return {"measurement_noise": None if self.noise is None else self.noise.tolist(),
                "noise_kind": self.noise_kind, "noise_seed": self.noise_seed,
                "disturbance": None if d is None else ":".join(
                    [d.kind, *(f"{v:g}" for v in d.p)]),
                "disturbance_bound": None if d is None else d.bound,
                "disturbance_seed": None if d is None else d.seed,
                "plant_model_params": self.mismatch or None}
