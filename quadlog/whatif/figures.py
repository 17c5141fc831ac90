"""The figures of one re-flown (or the logged) run: ONE function, :func:`run_figures`, so that
every what-if number comes from the same place and through quadlog.metrics (the figures of
summary.json), with the few figures metrics does not have defined here.

From quadlog.metrics (the same calls as the replay's summary, quadlog.replay.summary):

* ``safety``: :func:`quadlog.metrics.safety_summary` on the clearance |s_z| - gamma (40) of
  what the controller saw and of the truth (``min_clearance_true_m``,
  ``time_below_gamma_true_s``, ...), and :func:`quadlog.metrics.cbf_activity`;
* ``tracking``: :func:`quadlog.metrics.tracking_summary` on the controller's e_p (21), e_R
  (29), e_Omega (30), settling in ``replay.settle_band_m`` (against the CBF-feasible reference
  when the CBF is on and |s_d_z| < gamma, as the replay does), and
  :func:`quadlog.metrics.tracking.reachable_steady_tracking` for ``steady_position_rmse_m`` (after
  settling, against the reachable reference: the CBF's clamp, or the APF's settled mean; its
  window and rule are in ``steady_window_s`` and ``steady_window_rule``).

Defined here (each with its window):

* ``effort.energy_N2s``: integral of the applied thrust squared, sum of f_k^2 dt_k over the
  steps (exact for the zero-order-held thrust the plant got) [N^2 s];
* ``effort.rms_jerk_mps3``: RMS over the whole run of ||d a/dt||, a the vehicle's true
  acceleration (4b) after each step's command, differentiated over the step (as Sim C's
  figures, quadlog.sim.compare, without its 2 s initial skip) [m/s^3];
* ``effort.peak_torque_applied_Nm`` (also ``peak_torque_Nm``): the largest ||tau|| of the
  torque that acted (after the actuator limits and the motors' lag) [N m];
  ``effort.peak_torque_commanded_Nm``: of the controller's command (before limits and lag;
  the simulator's applied-wrench topic holds the limited setpoint before the lag);
* ``tracking.settling_margin_m`` and ``settling_fragile`` (:func:`settling_margin`): how firm
  the settling time is;
* ``effort.saturated_fraction``: the share of steps whose commanded wrench was outside the
  actuators' limits (the quad-X mixer's per-motor [0, motor_thrust_max]), whether or not the
  limits were applied.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from quadlog.config import Config
from quadlog.whatif.columns import Columns, columns_of


def _col3(tr: Columns, name: str) -> np.ndarray | None:
    cols = [f"{name}_{a}" for a in "xyz"]
    if not all(c in tr for c in cols):
        return None
    return np.column_stack([np.asarray(tr[c], dtype=float) for c in cols])


def _f(tr: Columns, name: str) -> np.ndarray:
    return np.asarray(tr[name], dtype=float)


def _req3(tr: Columns, name: str) -> np.ndarray:
    """Like _col3, NaN where the columns are absent."""
    a = _col3(tr, name)
    return np.full((len(tr), 3), np.nan) if a is None else a


def _rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return math.sqrt(float(np.mean(x * x))) if x.size else None


#: a settling time is fragile when its margin to the band edge is under this share of the band
FRAGILE_SHARE = 0.1


def settling_margin(t: np.ndarray, err: np.ndarray, settling_time_s: float | None,
                    band: float) -> dict[str, Any]:
    """How firm a settling time is: ``settling_margin_m``, the band minus the largest error
    over the final window (the later half of the settled part, [t_settle + (end - t_settle)/2,
    end]; the error has converged there, while right after t_settle it sits at the band edge by
    definition), ``settling_margin_window_s`` that window [s from the first row], and
    ``settling_fragile``: the margin under FRAGILE_SHARE of the band (a candidate that moves
    the error by that much moves the settling time by a lot: 51 % for a few mm)."""
    out: dict[str, Any] = {"settling_margin_m": None, "settling_margin_window_s": None,
                           "settling_fragile": None}
    if settling_time_s is None or not len(t):
        return out
    rel = np.asarray(t, dtype=float) - float(t[0])
    a = float(settling_time_s) + 0.5 * (float(rel[-1]) - float(settling_time_s))
    k = (rel >= a - 1e-9) & np.isfinite(err)
    if not k.any():
        return out
    margin = float(band - np.max(err[k]))
    out.update(settling_margin_m=margin, settling_margin_window_s=[a, float(rel[-1])],
               settling_fragile=bool(margin < FRAGILE_SHARE * band))
    return out


def run_figures(traces: pd.DataFrame | Columns, cfg: Config,
                reference: tuple[str, np.ndarray] | None = None) -> dict[str, Any]:
    """``{"safety": {...}, "tracking": {...}, "effort": {...}}`` of one run (module docstring).
    An empty run gives the same keys with None values. ``reference``: the tracking reference
    ``(kind, s_ref)`` to measure against (the what-if passes the baseline's to every
    candidate, so that all runs are compared on one reference); default the run's own
    reachable reference (quadlog.metrics.tracking.reachable_reference). ``traces``: a
    DataFrame or its columns (quadlog.whatif.columns: a re-flight's, before any DataFrame)."""
    from quadlog import metrics as M
    from quadlog.metrics.tracking import reachable_reference, reachable_steady_tracking

    tr = columns_of(traces)
    n = len(tr)
    gamma = float(cfg.requirements.gamma_m)  # judged at the requirement
    if n == 0:
        return {"safety": {k: None for k in ("min_clearance_m", "min_clearance_true_m",
                                             "time_below_gamma_s", "time_below_gamma_true_s",
                                             "cbf_active_fraction")},
                "tracking": {k: None for k in ("position_rmse_m", "steady_position_rmse_m",
                                               "settling_time_s", "attitude_rmse_rad",
                                               "settling_margin_m", "settling_fragile")},
                "effort": {k: None for k in ("energy_N2s", "rms_jerk_mps3", "peak_torque_Nm",
                                             "peak_torque_applied_Nm",
                                             "peak_torque_commanded_Nm",
                                             "saturated_fraction")}}
    t = _f(tr, "t_s")
    s_true = _col3(tr, "s_true")
    safety = M.safety_summary(t, _f(tr, "s_z"), gamma,
                              s_true[:, 2] if s_true is not None else None)
    if "cbf_active" in tr:
        safety.update(M.cbf_activity(np.asarray(tr["cbf_active"], dtype=bool), _req3(tr, "U"),
                                     _req3(tr, "U_c"), _f(tr, "qp_slack"),
                                     np.asarray(tr["qp_status"], dtype=object),
                                     _f(tr, "qp_iter")))

    band = float(cfg.replay.settle_band_m)
    # the reference the safety layer lets the vehicle reach, as the replay's summary takes it:
    # the CBF's clamp when |s_d_z| < gamma; for the APF (no closed form) the settled mean
    c = cfg.controller
    s_est = _col3(tr, "s")
    kind, ref = reference if reference is not None else reachable_reference(
        t, s_est, c.s_d_array, c.gamma, bool(c.cbf), bool(c.apf))
    tracking = M.tracking_summary(
        t, _req3(tr, "e_p"), _req3(tr, "e_R"), _req3(tr, "e_Omega"), settle_band_m=band,
        e_p_true=(s_true - c.s_d_array) if s_true is not None else None,
        s_est=s_est if s_true is not None else None, s_true=s_true,
        s=s_est, s_ref=ref,
        reference="baseline_s_d" if kind == "s_d" and reference is not None else kind)
    tracking["steady_position_rmse_m"] = None
    if s_est is not None:
        tracking.update(reachable_steady_tracking(t, s_est, kind, ref, band))
    settle_err = (np.linalg.norm(s_est - np.asarray(ref, dtype=float), axis=-1)
                  if s_est is not None and ref is not None
                  else np.linalg.norm(_req3(tr, "e_p"), axis=1))
    tracking.update(settling_margin(t, settle_err, tracking.get("settling_time_s"), band))

    dt = _f(tr, "dt_s") if "dt_s" in tr else M.safety.step_durations(t)
    f = _f(tr, "f_applied") if "f_applied" in tr else _f(tr, "f")
    tau = _col3(tr, "tau_applied")
    if tau is None:
        tau = _col3(tr, "tau")
    acc = _col3(tr, "accel")
    jerk = None
    if acc is not None and n > 1:
        d = np.diff(t)
        ok = d > 0
        jerk = _rms(np.linalg.norm(np.diff(acc, axis=0), axis=1)[ok] / d[ok])
    tau_cmd = _col3(tr, "tau")
    peak_applied = (float(np.nanmax(np.linalg.norm(tau, axis=1))) if tau is not None else None)
    effort = {
        "energy_N2s": float(np.nansum(f * f * dt)),
        "rms_jerk_mps3": jerk,
        "peak_torque_Nm": peak_applied,
        "peak_torque_applied_Nm": peak_applied,
        "peak_torque_commanded_Nm": (float(np.nanmax(np.linalg.norm(tau_cmd, axis=1)))
                                     if tau_cmd is not None else None),
        "saturated_fraction": (float(np.mean(np.asarray(tr["saturated"], dtype=bool)))
                               if "saturated" in tr else None),
    }
    return {"safety": safety, "tracking": tracking, "effort": effort}
