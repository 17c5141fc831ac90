"""The constraints every re-flight of a candidate must meet (``quadlog tune``), from the figures
the what-if computes (:func:`quadlog.whatif.figures.run_figures`):

* **clearance**: the minimum true clearance min |s_z| - gamma (40) over the flight, gamma the
  requirements' (:func:`requirements_gamma`, not the candidate controller's own radius), is at
  least ``margin`` [m] (default 0);
* **no divergence**: the re-flight did not diverge (quadlog.whatif.reflight.DivergenceRule);
* **attainable**: at least ``min_inside`` (99 %) of the steps command a wrench inside what the
  four motors can give (the quad-X mixer's per-motor [0, motor_thrust_max]);
* **settled**: the position settles (``tracking.settling_time_s``) within the flight.

A candidate that breaks one on any flight is infeasible. :func:`flight_figures` reduces one
re-flight to the compact figures a trial keeps (no traces: a search keeps summaries only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from quadlog.config import Config

#: the share of steps that must command an attainable wrench
MIN_INSIDE = 0.99


def requirements_gamma(cfg: Config) -> float:
    """The collision radius the safety constraint judges against [m]: the [requirements]
    table's ``gamma_m`` (what the verdicts judge; from the user's side, never from a log),
    not the candidate controller's own ``controller.gamma``; a config without the table
    (older quadlog) falls back to its [controller] gamma."""
    req = getattr(cfg, "requirements", None)
    if req is not None and getattr(req, "gamma_m", None) is not None:
        return float(req.gamma_m)
    return float(cfg.controller.gamma)


@dataclass(frozen=True)
class Constraints:
    margin_m: float = 0.0
    min_inside: float = MIN_INSIDE

    def to_dict(self) -> dict[str, Any]:
        return {"min_clearance_m": self.margin_m, "min_inside_fraction": self.min_inside,
                "no_divergence": True, "settled": True,
                "gamma": "the requirements' gamma (quadlog.tune.constraints.requirements_gamma)"}

    def violations(self, fig: dict[str, Any]) -> list[str]:
        """What one flight's figures (:func:`flight_figures`) break, in words (empty: none)."""
        if fig.get("status") == "failed":
            return [f"the re-flight could not run: {fig.get('detail')}"]
        out = []
        if fig.get("status") == "diverged":
            out.append(f"diverged at t = {fig.get('diverged_t_s'):.2f} s")
        c = fig.get("min_clearance_req_m")
        if c is None or not math.isfinite(c):
            out.append("no true clearance")
        elif c < self.margin_m:
            out.append(f"minimum true clearance {c:.3f} m < {self.margin_m:g} m "
                       f"(gamma {fig.get('gamma_req_m'):g} m)")
        ins = fig.get("inside_fraction")
        if ins is None:
            out.append("no attainable-set figure")
        elif ins < self.min_inside:
            out.append(f"{100 * ins:.1f} % of the steps inside the attainable set "
                       f"(< {100 * self.min_inside:g} %)")
        if fig.get("status") != "diverged" and fig.get("settling_time_s") is None:
            out.append("does not settle within the flight")
        return out


def flight_figures(traces: pd.DataFrame, cfg: Config, gamma_req: float, status: str,
                   diverged_t_s: float | None = None, detail: str | None = None,
                   reference: tuple[str, Any] | None = None) -> dict[str, Any]:
    """One re-flight as a trial keeps it: its status, the constraint figures and the
    objective's figures (scalars of :func:`quadlog.whatif.figures.run_figures`, measured
    against ``reference``, the baseline's tracking reference ``(kind, s_ref)`` as the what-if
    measures every candidate; None: the run's own), and ``reference``, the one used."""
    from quadlog.whatif.figures import run_figures

    ref = None if reference is None else (str(reference[0]),
                                          np.asarray(reference[1], dtype=float))
    figs = run_figures(traces, cfg, ref)
    out: dict[str, Any] = {"status": status, "diverged_t_s": diverged_t_s, "detail": detail,
                           "n_steps": int(len(traces)), "gamma_req_m": float(gamma_req)}
    for sec in ("safety", "tracking", "effort"):
        for k, v in figs.get(sec, {}).items():
            if v is None or isinstance(v, (bool, int, float, str)):
                out[f"{sec}.{k}"] = v
    clr = None
    if len(traces) and "s_true_z" in traces:
        z = np.abs(traces["s_true_z"].to_numpy(float))
        z = z[np.isfinite(z)]
        clr = float(z.min()) - float(gamma_req) if z.size else None
    out["min_clearance_req_m"] = clr
    sat = figs["effort"].get("saturated_fraction")
    out["inside_fraction"] = None if sat is None else 1.0 - float(sat)
    out["settling_time_s"] = figs["tracking"].get("settling_time_s")
    trk = figs.get("tracking") or {}
    s_ref = trk.get("position_s_ref_m")
    out["reference"] = ([str(trk.get("position_reference") or "s_d"),
                         [float(x) for x in s_ref]] if s_ref is not None
                        else None)
    t = traces["t_s"].to_numpy(float) if len(traces) and "t_s" in traces else np.zeros(0)
    out["duration_s"] = float(t[-1] - t[0]) if t.size > 1 else 0.0
    return out
