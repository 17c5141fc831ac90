"""The objective of ``quadlog tune``: a weighted sum of what-if figures, each normalised by the
baseline re-flight's value on the same flight, made robust across the flights.

``--objective steady_rmse`` or ``steady_rmse=1,settling=0.5,energy=0.1``; the names
(:data:`TERMS`) are short for what-if figures, all lower-is-better. On one flight f the
candidate c scores

    J_f(c) = sum_i w_i * x_i(c, f) / x_i(baseline, f)

so J_f(baseline) = sum_i w_i and a candidate that halves every figure scores half of it. A
figure the baseline does not have on a flight (the baseline never settles: no settling time and
no steady RMSE) is normalised by the flight's duration for the settling time and dropped from
that flight's sum otherwise, and the result says so; a run that does not settle within the
flight counts its settling time as the flight's duration (a lower bound: such a run also breaks
the settling constraint). Across the flights the score is the worst
case (``robust = "worst"``, the default: max_f J_f) or the mean. Lower is better.

The default, :data:`DEFAULT_SPEC` = ``steady_rmse=1,settling=0.5``: how closely the vehicle
holds the reference it can reach once settled, and half as much how soon it gets there.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from quadlog.errors import UsageError

#: short name -> the what-if figure (a dotted key of a run in whatif.json), lower is better
TERMS = {
    "steady_rmse": "tracking.steady_position_rmse_m",
    "rmse": "tracking.position_rmse_m",
    "settling": "tracking.settling_time_s",
    "attitude": "tracking.attitude_rmse_rad",
    "energy": "effort.energy_N2s",
    "jerk": "effort.rms_jerk_mps3",
    "torque": "effort.peak_torque_Nm",
    "saturated": "effort.saturated_fraction",
}
DEFAULT_SPEC = "steady_rmse=1,settling=0.5"
ROBUST = ("worst", "mean")


@dataclass(frozen=True)
class Objective:
    weights: tuple[tuple[str, float], ...]  # (term name, weight)
    robust: str = "worst"
    spec: str = DEFAULT_SPEC

    def to_dict(self) -> dict[str, Any]:
        return {"spec": self.spec, "robust": self.robust,
                "terms": [{"name": n, "figure": TERMS[n], "weight": w}
                          for n, w in self.weights],
                "normalised_by": "the baseline re-flight's value on the same flight",
                "direction": "lower is better"}

    def normalisers(self, base: Mapping[str, Any]) -> tuple[dict[str, float], list[str]]:
        """Each term's normaliser on one flight (the baseline's figure, :func:`module
        docstring <quadlog.tune.objective>`) and notes on those it could not take."""
        out: dict[str, float] = {}
        notes: list[str] = []
        for name, _w in self.weights:
            v = base.get(TERMS[name])
            if isinstance(v, (int, float)) and math.isfinite(v) and v > 0:
                out[name] = float(v)
            elif name == "settling" and base.get("duration_s"):
                out[name] = float(base["duration_s"])
                notes.append("the baseline does not settle: the settling time is normalised "
                             f"by the flight's duration ({out[name]:.2f} s)")
            else:
                notes.append(f"{name} ({TERMS[name]}) is {v!r} for the baseline: left out of "
                             "this flight's objective")
        return out, notes

    def flight_score(self, fig: Mapping[str, Any], norm: Mapping[str, float]) -> float | None:
        """J_f of one re-flight's figures (None: a figure it needs is missing)."""
        total = 0.0
        for name, w in self.weights:
            if name not in norm:
                continue
            v = fig.get(TERMS[name])
            if v is None and name == "settling" and fig.get("duration_s"):
                v = fig["duration_s"]  # not settled within the flight: at least its duration
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                return None
            total += w * float(v) / norm[name]
        return total

    def combine(self, scores: Sequence[float | None]) -> float | None:
        """The robust score across flights (None when any flight has none)."""
        if not scores or any(s is None for s in scores):
            return None
        vals = [float(s) for s in scores if s is not None]
        return max(vals) if self.robust == "worst" else sum(vals) / len(vals)

    @property
    def baseline_value(self) -> float:
        """What the baseline scores on a flight where every term has its normaliser."""
        return sum(w for _, w in self.weights)


def parse_objective(spec: str | None, robust: str = "worst") -> Objective:
    """``"steady_rmse"`` or ``"steady_rmse=1,settling=0.5"`` -> Objective; UsageError (exit
    2) on an unknown name, a bad or non-positive weight, a repeated name, a bad ``robust``."""
    if robust not in ROBUST:
        raise UsageError(f"--robust must be one of {', '.join(ROBUST)}, got {robust!r}")
    text = (spec or DEFAULT_SPEC).strip()
    weights: list[tuple[str, float]] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise UsageError(f"--objective {text!r} has an empty term")
        m = re.fullmatch(r"([A-Za-z_][\w.]*)\s*(?:=\s*(\S+))?", part)
        if not m:
            raise UsageError(f"--objective: {part!r} must look like name or name=weight")
        name = m.group(1)
        if name not in TERMS:  # a dotted figure name is accepted for its short name
            alias = {v: k for k, v in TERMS.items()}.get(name)
            if alias is None:
                raise UsageError(f"--objective: unknown figure {name!r}; known: "
                                 f"{', '.join(TERMS)}")
            name = alias
        try:
            w = float(m.group(2)) if m.group(2) is not None else 1.0
        except ValueError:
            raise UsageError(f"--objective: the weight of {name} must be a number, got "
                             f"{m.group(2)!r}") from None
        if not (math.isfinite(w) and w > 0):
            raise UsageError(f"--objective: the weight of {name} must be > 0, got {w:g}")
        if any(n == name for n, _ in weights):
            raise UsageError(f"--objective names {name} twice")
        weights.append((name, w))
    return Objective(tuple(weights), robust, text)


@dataclass
class FrontPoint:
    trial: int
    clearance_m: float
    objective: float
    values: dict[str, Any] = field(default_factory=dict)


def pareto_front(points: Sequence[FrontPoint]) -> list[FrontPoint]:
    """The points no other point dominates (a larger worst-case clearance margin AND a lower
    objective, at least as good in both and better in one), by increasing objective."""
    out: list[FrontPoint] = []
    for p in sorted(points, key=lambda q: (q.objective, -q.clearance_m, q.trial)):
        if all(p.clearance_m > q.clearance_m for q in out):
            out.append(p)
    return out
