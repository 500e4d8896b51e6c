"""The result of a run, offline or over DDS: :class:`RunResult`, one type and one JSON
schema for every mode (in the spirit of python-control's ``TimeResponseData``).

The offline simulators (:mod:`lyapet_ros.offline.simulate`) and the traffic meter node
both produce it;
``to_json`` / ``from_json`` give the report files ``lyapet`` writes and reads. A DDS run
adds its traffic measurements in ``dds`` (None offline); ``lyapet run`` adds its check
against the offline reference in ``comparison``. The module is ROS-free.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from lyapet_ros.core.certificate import RateVerdict, decay_ratio
from lyapet_ros.core.dds_report import DdsReport
from lyapet_ros.core.delay import Actuation
from lyapet_ros.core.rate import v_floor
from lyapet_ros.core.saturation import Saturation

__all__ = ["RunResult", "interval_stats", "paper_metrics",
           "write_json", "RATIO_TOL", "SOURCES"]

#: V may exceed its bound by this fraction (float noise) and still count as held
RATIO_TOL = 1e-6

#: where a result comes from
SOURCES = ("offline-exact", "offline-sampled", "offline-continuous", "dds")


def interval_stats(times: Sequence[float]) -> dict:
    """``{min, max, mean}`` of the differences of ``times`` (``None`` for fewer than two)."""
    d = np.diff(np.asarray(times, dtype=float))
    if d.size == 0:
        return {"min": None, "max": None, "mean": None}
    return {"min": float(d.min()), "max": float(d.max()), "mean": float(d.mean())}


def paper_metrics(event_times: Sequence[float], t_end: float) -> dict:
    """The event statistics Section V reports, with the definitions that reproduce them.

    * ``first_event``: t_1, the first event after t_0 = 0;
    * ``min_inter_event``: min over n of t_{n+1} - t_n (t_0 included);
    * ``max_inter_event_after_first``: max of t_{n+1} - t_n over n >= 1 (the silent
      stretch [t_0, t_1] excluded);
    * ``average_frequency_hz``: events after t_0 per second of [t_1, t_end].
    """
    t = np.asarray(event_times, dtype=float)
    out: dict[str, Any] = {"first_event": None, "min_inter_event": None,
                           "max_inter_event_after_first": None, "average_frequency_hz": None}
    if t.size >= 2:
        out["first_event"] = float(t[1])
        out["min_inter_event"] = float(np.diff(t).min())
        if t_end > t[1]:
            out["average_frequency_hz"] = float((t.size - 1) / (t_end - t[1]))
    if t.size >= 3:
        out["max_inter_event_after_first"] = float(np.diff(t[1:]).max())
    return out


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _arr(v: Any, cols: int) -> np.ndarray:
    return np.asarray(v, dtype=float).reshape(-1, cols)


@dataclass(frozen=True)
class RunResult:
    """One run: its events, its trajectory with the decay certificate, and where it came from.

    Attributes
    ----------
    source : str
        One of :data:`SOURCES`.
    scenario, strategy, model, design : str
        What ran.
    sigma, v_zero, t_end : float
        The certificate's rate fraction, the V(x) = 0 level, the horizon.
    sample_period : float or None
        The state period h of a sampled or DDS run (None for exact runs).
    status : str
        Why the run ended: ``t_end``, ``equilibrium`` (V = 0, u frozen), ``max_events`` or
        ``zeno_gap`` (Zeno guards), ``max_samples``; over DDS ``complete`` or ``incomplete``.
    state_names, input_names : tuple of str
    event_times : ndarray, shape (N,)
        t_0, t_1, ... (all events within the horizon).
    controls : ndarray, shape (N, m)
        u_n = U(x(t_n)).
    event_states : ndarray, shape (N, n)
        Physical state at each event.
    t, p : ndarray, shapes (K,) and (K, n)
        The recorded trajectory (scan grid and events, or the samples k h).
    V, bound : ndarray, shape (K,)
        V(x(t)) and Gamma^-1(Gamma(V(x(t_0))) - sigma (t - t_0)), eq. (conv-rate1).
    guaranteed : bool
        Whether the theory guarantees the bound for the strategy's configuration, with
        every control applied as computed (False when a control saturated).
    note : str
        The strategy's note (its source and any warning).
    dds : DdsReport or None
        DDS runs: messages, tally, latency, monitor sessions, node stats
        (:mod:`lyapet_ros.core.dds_report`).
    checked : tuple of (int, float) or None
        When ``t, p, V, bound`` are a decimated trajectory (a long DDS run): how many
        states the certificate was checked on, and the worst V / bound over all of them.
    comparison : dict or None
        ``lyapet run``: the offline reference and the check against it.
    actuation : Actuation or None
        When each control took effect, under a delay (lyapet's extension,
        :mod:`lyapet_ros.core.delay`); None when every control acted at its event.
    saturation : Saturation or None
        The actuator's limits and the controls it saturated (lyapet's own,
        :mod:`lyapet_ros.core.saturation`); None when the limits are not known (a run
        without them, a traffic meter's own report).
    rate : RateVerdict or None
        The rate on every interval, V(x(t)) <= Gamma^-1(Gamma(V(x(s))) - sigma (t - s))
        for all checked s <= t (:class:`~lyapet_ros.core.certificate.RateCheck`), over
        every state checked; None: not checked (a result made by hand).
    perturbation : dict or None
        What the plant added to the model: measurement noise, a disturbance, mismatch
        (lyapet's own, :class:`~lyapet_plant_sim.core.perturbation.Perturbation`); the
        trajectory and the verdicts are the true state's. None: the plant was the model.
    v_ult : float
        The robust rule's ultimate level (docs/robustness.md): V is judged against
        max(bound, v_ult), the practical certificate; 0: the paper's certificate.
    robust : dict or None
        The robust rule's declared bounds, constants and whether the plant stayed within
        them (:mod:`lyapet_ros.core.robust`); None: the rule ran without declared bounds.
    """

    source: str
    scenario: str
    strategy: str
    model: str
    design: str
    sigma: float
    v_zero: float
    t_end: float
    sample_period: float | None
    status: str
    state_names: tuple
    input_names: tuple
    event_times: np.ndarray
    controls: np.ndarray
    event_states: np.ndarray
    t: np.ndarray
    p: np.ndarray
    V: np.ndarray
    bound: np.ndarray
    guaranteed: bool = True
    note: str = ""
    dds: DdsReport | None = None
    comparison: dict | None = None
    checked: tuple | None = None
    actuation: Actuation | None = None
    saturation: Saturation | None = None
    rate: RateVerdict | None = None
    perturbation: dict | None = None
    v_ult: float = 0.0
    robust: dict | None = None
    ratio: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "ratio", decay_ratio(self.V, self.bound, self.v_zero,
                                                      self.v_ult))

    @property
    def n_events(self) -> int:
        """Number of events, t_0 included."""
        return int(self.event_times.size)

    @property
    def inter_event(self) -> np.ndarray:
        """Inter-event times t_{n+1} - t_n."""
        return np.diff(self.event_times)

    @property
    def max_ratio(self) -> float:
        """Worst V(t) / bound(t) over every state checked."""
        if self.checked is not None:
            return float(self.checked[1])
        return float(np.max(self.ratio)) if self.ratio.size else 0.0

    @property
    def n_checked(self) -> int:
        """How many states the certificate was checked on."""
        return int(self.checked[0]) if self.checked is not None else int(self.V.size)

    @property
    def bound_ok(self) -> bool:
        """True when V stayed under the bound from t_0 everywhere (ratio <= 1 + RATIO_TOL),
        the paper's statement, eq. (conv-rate1)."""
        return self.max_ratio <= 1.0 + RATIO_TOL

    @property
    def rate_ok(self) -> bool | None:
        """True when the rate held on every interval (:attr:`rate`); None: not checked."""
        return None if self.rate is None else self.rate.ok

    @property
    def certificate_held(self) -> bool:
        """The certificate: the bound from t_0 and the rate on every interval (the bound
        alone when the rate was not checked)."""
        return self.bound_ok and self.rate_ok is not False

    @property
    def floor_since(self) -> float | None:
        """When the bound fell under the numerical floor, from which on V is judged against
        the floor instead (None: never, in the trajectory kept)."""
        below = (np.flatnonzero(self.bound < v_floor(self.v_zero, self.v_ult))
                 if self.bound.size else [])
        return float(self.t[below[0]]) if len(below) else None

    @property
    def final_state(self) -> np.ndarray:
        """Physical state at the end of the run."""
        return self.p[-1]

    def with_(self, **changes: Any) -> RunResult:
        """A copy with fields replaced."""
        return replace(self, **changes)

    def with_saturation(self, saturation: Saturation | None) -> RunResult:
        """A copy with the actuator's books: not guaranteed once a control saturated."""
        return replace(self, saturation=saturation, guaranteed=self.guaranteed and (
            saturation is None or saturation.guaranteed))

    def plot(self, path: str | None = None, title: str | None = None):
        """The run as a matplotlib ``Figure`` (states, V against its bound, control,
        events, inter-event times; :func:`lyapet_ros.report.plot.report_figure`), also
        written as a PNG to ``path`` when given."""
        from lyapet_ros.report.plot import report_figure, save_png  # plots on demand
        fig = report_figure(self, title)
        if path is not None:
            save_png(fig, path)
        return fig

    def to_json(self) -> dict:
        """The report: plain JSON data, the same keys for every source."""
        ctrl = self.controls
        return {
            "scenario": self.scenario, "strategy": self.strategy, "source": self.source,
            "model": self.model, "design": self.design, "sigma": self.sigma,
            "v_zero": self.v_zero, "t_end": self.t_end, "sample_period": self.sample_period,
            "status": self.status, "guaranteed": self.guaranteed, "note": self.note,
            "state_names": list(self.state_names), "input_names": list(self.input_names),
            "x0": self.p[0].tolist() if len(self.p) else None,
            "event_times": self.event_times.tolist(), "controls": ctrl.tolist(),
            "event_states": self.event_states.tolist(), "n_events": self.n_events,
            "inter_event": interval_stats(self.event_times),
            "paper_metrics": paper_metrics(self.event_times, self.t_end),
            "decay": {"bound_ok": self.bound_ok, "max_ratio": _finite(self.max_ratio),
                      "n_checked": self.n_checked, "floor": v_floor(self.v_zero, self.v_ult),
                      "v_ult": self.v_ult,
                      "floor_since": self.floor_since,
                      "trajectory_decimated": self.checked is not None,
                      **_rate_json(self.rate), "certificate_held": self.certificate_held},
            "final_state": self.p[-1].tolist() if len(self.p) else None,
            "final_control": ctrl[-1].tolist() if len(ctrl) else None,
            "trajectory": {"t": self.t.tolist(), "V": self.V.tolist(),
                           "bound": self.bound.tolist(), "p": self.p.tolist()},
            "dds": None if self.dds is None else self.dds.to_json(),
            "comparison": self.comparison,
            "actuation": (None if self.actuation is None else
                          self.actuation.to_json(self.event_times)),
            "saturation": (None if self.saturation is None else
                           self.saturation.to_json(self.event_times)),
            "perturbation": self.perturbation,
            "robust": self.robust,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunResult:
        """A result back from :meth:`to_json` data: every key of the schema and no other,
        arrays of consistent lengths, a finite horizon.

        Raises
        ------
        KeyError, TypeError, ValueError
            When ``data`` is not a report of this schema.
        """
        _check_keys(data)
        res = cls._from_json(data)
        _check_lengths(res)
        return res

    @classmethod
    def _from_json(cls, data: Mapping[str, Any]) -> RunResult:
        n, m = len(data["state_names"]), len(data["input_names"])
        tr = data["trajectory"]
        return cls(
            source=data["source"], scenario=data["scenario"], strategy=data["strategy"],
            model=data["model"], design=data["design"], sigma=float(data["sigma"]),
            v_zero=float(data["v_zero"]), t_end=float(data["t_end"]),
            sample_period=data["sample_period"], status=data["status"],
            state_names=tuple(data["state_names"]), input_names=tuple(data["input_names"]),
            event_times=np.asarray(data["event_times"], dtype=float),
            controls=_arr(data["controls"], m), event_states=_arr(data["event_states"], n),
            t=np.asarray(tr["t"], dtype=float), p=_arr(tr["p"], n),
            V=np.asarray(tr["V"], dtype=float), bound=np.asarray(tr["bound"], dtype=float),
            guaranteed=bool(data["guaranteed"]), note=data["note"],
            dds=None if data["dds"] is None else DdsReport.from_json(data["dds"]),
            comparison=data["comparison"],
            actuation=(Actuation.from_json(data["actuation"]) if data.get("actuation")
                       else None),
            saturation=(Saturation.from_json(data["saturation"]) if data.get("saturation")
                        else None),
            checked=((data["decay"]["n_checked"], data["decay"]["max_ratio"] or math.inf)
                     if data["decay"].get("trajectory_decimated") else None),
            rate=_rate_from_json(data["decay"]), perturbation=data.get("perturbation"),
            v_ult=float(data["decay"].get("v_ult") or 0.0), robust=data.get("robust"))


#: the rate's keys in a report's ``decay`` (:func:`_rate_json`)
RATE_KEYS = ("rate_ok", "rate_max_ratio", "rate_t", "rate_s", "rate_n_checked")


def _rate_json(v: RateVerdict | None) -> dict:
    """The rate on every interval in a report's ``decay``: held, the worst ratio (None:
    infinite), at which t, restarted from which s, on how many states (all None: not
    checked)."""
    if v is None:
        return dict.fromkeys(RATE_KEYS)
    return {"rate_ok": v.ok, "rate_max_ratio": _finite(v.max_ratio), "rate_t": v.t,
            "rate_s": v.s, "rate_n_checked": v.n_checked}


def _rate_from_json(decay: Mapping[str, Any]) -> RateVerdict | None:
    if decay.get("rate_n_checked") is None:
        return None
    worst = decay["rate_max_ratio"]
    return RateVerdict(math.inf if worst is None else float(worst), decay["rate_t"],
                       decay["rate_s"], int(decay["rate_n_checked"]))


#: the keys of a report (:meth:`RunResult.to_json`) and of its nested mappings
REPORT_KEYS = frozenset((
    "scenario", "strategy", "source", "model", "design", "sigma", "v_zero", "t_end",
    "sample_period", "status", "guaranteed", "note", "state_names", "input_names", "x0",
    "event_times", "controls", "event_states", "n_events", "inter_event", "paper_metrics",
    "decay", "final_state", "final_control", "trajectory", "dds", "comparison", "actuation",
    "saturation", "perturbation", "robust"))
_NESTED_KEYS = {"trajectory": frozenset(("t", "V", "bound", "p")),
                "decay": frozenset(("bound_ok", "max_ratio", "n_checked", "floor",
                                    "floor_since", "trajectory_decimated", "v_ult",
                                    "certificate_held", *RATE_KEYS))}


def _check_keys(data: Any) -> None:
    if not isinstance(data, Mapping):
        raise TypeError(f"a report is a JSON object, not {type(data).__name__}")
    for where, keys, known in [("", data, REPORT_KEYS)] + [
            (f"{k}.", data.get(k), v) for k, v in _NESTED_KEYS.items()]:
        if not isinstance(keys, Mapping):
            raise TypeError(f"{where.rstrip('.')}: not a JSON object")
        unknown = set(keys) - known
        if unknown:
            raise ValueError(f"unknown keys {sorted(where + str(k) for k in unknown)}")


def _check_lengths(r: RunResult) -> None:
    if not all(isinstance(s, str) for s in r.state_names + r.input_names):
        raise TypeError("state and input names are strings")
    if r.event_times.ndim != 1 or not len(r.controls) == r.n_events == len(r.event_states):
        raise ValueError("event_times, controls and event_states of one length")
    if r.t.ndim != 1 or not len(r.t) == len(r.p) == len(r.V) == len(r.bound):
        raise ValueError("trajectory t, p, V and bound of one length")
    if not math.isfinite(r.t_end):
        raise ValueError("a finite t_end")


def write_json(data: Mapping[str, Any], path: str | Path) -> Path:
    """Write report data as JSON (creating parent directories)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path
