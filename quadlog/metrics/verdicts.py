"""Pass/fail verdicts from a summary dict (docs/INTERFACES.md "summary.json"). Pure.

Each verdict is ``{"status": "pass" | "fail" | "n/a", "detail": str}``; ``overall`` is "fail" if
any verdict fails, "pass" if at least one passes and none fails, "n/a" otherwise. A verdict
computed on less than ``[replay] partial_share`` of the flight is "partial" (:func:`apply_partial`,
detail "n/a (partial: 15 % of the flight) ..."): never a pass.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def _v(status: str, detail: str) -> dict[str, str]:
    return {"status": status, "detail": detail}


DIFFERENT_CONTROLLER = "different controller"


def commands_verdict(commands: Mapping[str, Any], thrust_tol_N: float,
                     torque_tol_Nm: float, state_source: str | None = None,
                     other_controller: str | None = None) -> dict[str, str]:
    """Pass when the thrust RMSE <= thrust_tol_N and every torque RMSE <= torque_tol_Nm; a log
    without torque (mavros AttitudeTarget) is judged on its thrust.

    ``other_controller``: the log was flown by another controller (PX4's, mavros'; see
    ``commands.controller`` in the summary), which the paper's stack cannot be expected to
    match: the comparison is informative only, status "n/a" with ``reason`` "different
    controller" (never fail); tracking, safety and what-if figures are the point there."""
    if not commands.get("present") or not commands.get("n_compared"):
        return _v("n/a", "the log has no commands to compare with")
    th = commands["thrust"]["rmse_N"]
    tq = commands["torque"]["rmse_Nm"]
    if th is None:
        return _v("n/a", "no finite command pairs")
    no_torque = all(x is None for x in tq)
    if not no_torque and any(x is None for x in tq):
        return _v("n/a", "no finite command pairs")
    tq_text = ("torque not in the log (compared on thrust)" if no_torque else
               f"torque RMSE [{', '.join(f'{x:.3g}' for x in tq)}] N m (tol {torque_tol_Nm:g})")
    rates = commands.get("rates") or {}
    rt = rates.get("rmse_rad_s")
    rt_text = ""
    if rt:
        vals = ", ".join(f"{x:.3g}" if x is not None else "n/a" for x in rt)
        rt_text = f", body-rate setpoint RMSE [{vals}] rad/s against Omega_d (26)"
    if other_controller:
        v = _v("n/a", f"{DIFFERENT_CONTROLLER}: the log was flown by {other_controller}, not "
                      f"the paper's stack; informative only: thrust RMSE {th:.3g} N, "
                      f"{tq_text.split(' (tol')[0]}{rt_text}")
        v["reason"] = DIFFERENT_CONTROLLER
        return v
    ok = th <= thrust_tol_N and (no_torque or all(x <= torque_tol_Nm for x in tq))
    detail = f"thrust RMSE {th:.3g} N (tol {thrust_tol_N:g}), {tq_text}"
    if not ok and state_source not in (None, "logged"):
        detail += (f"; open-loop replay on {state_source} inputs, where integrator drift is "
                   "expected: the logged source is the exact check")
    return _v("pass" if ok else "fail", detail)


def safety_verdict(safety: Mapping[str, Any], gamma: float) -> dict[str, str]:
    """Pass when the clearance |s_z| - gamma never went negative: on truth when present (what
    physically happened), else on the estimate."""
    true = safety.get("min_clearance_true_m")
    est = safety.get("min_clearance_m")
    if true is not None:
        return _v("pass" if true >= 0 else "fail",
                  f"minimum clearance on truth {true:.3f} m (gamma {gamma:g} m)")
    if est is not None:
        return _v("pass" if est >= 0 else "fail",
                  f"minimum clearance on the estimate {est:.3f} m (gamma {gamma:g} m; no truth)")
    return _v("n/a", "no relative altitude available")


def observer_verdict(observer: Mapping[str, Any]) -> dict[str, str]:
    """Pass when ||eta_hat - eta_f|| <= M_b (20) at every step."""
    n = observer.get("bound_violations")
    if observer.get("eta_f_source") is None or n is None:
        return _v("n/a", "no eta_f reference (needs /sim/eta_f or mocap)")
    r = observer.get("max_error_over_bound")
    rt = f"{r:.3g}" if r is not None else "inf"
    return _v("pass" if n == 0 else "fail",
              f"{n} steps above M_b, worst ratio {rt} (eta_f from {observer['eta_f_source']})")


def tracking_verdict(tracking: Mapping[str, Any], band_m: float) -> dict[str, str]:
    """Pass when ||e_p|| settles inside the band and stays there to the end."""
    if tracking.get("position_rmse_m") is None:
        return _v("n/a", "no position error available")
    ts = tracking.get("settling_time_s")
    what = "||e_p||"
    note = ""
    if tracking.get("settling_reference") == "cbf_feasible":
        ref = tracking.get("settling_s_d_m")
        ref_s = (f"[{', '.join(f'{x:g}' for x in ref)}] m" if ref is not None else "")
        what = "||s - s_d'||"
        note = (f" (judged against the CBF-feasible reference s_d' = {ref_s}: s_d asks for "
                "|s_d_z| < gamma, which the CBF does not allow, so s_d's z is clamped to "
                "magnitude gamma)")
    if ts is None:
        return _v("fail", f"{what} does not settle within {band_m:g} m by the end{note}")
    return _v("pass", f"{what} within {band_m:g} m from t = {ts:.2f} s to the end{note}")


def verdicts(summary: Mapping[str, Any], *, gamma: float, thrust_tol_N: float,
             torque_tol_Nm: float, settle_band_m: float) -> dict[str, dict[str, str]]:
    """All verdicts plus ``overall`` from the summary sections."""
    out = {
        "commands_match": commands_verdict(summary.get("commands", {}), thrust_tol_N,
                                           torque_tol_Nm, summary.get("state_source"),
                                           summary.get("commands", {}).get("controller")),
        "safety": safety_verdict(summary.get("safety", {}), gamma),
        "observer_bound": observer_verdict(summary.get("observer", {})),
        "tracking_converged": tracking_verdict(summary.get("tracking", {}), settle_band_m),
    }
    st = [v["status"] for v in out.values()]
    failed = [k for k, v in out.items() if v["status"] == "fail"]
    if failed:
        out["overall"] = _v("fail", "failed: " + ", ".join(failed))
    elif "pass" in st:
        out["overall"] = _v("pass", "no verdict failed")
    else:
        out["overall"] = _v("n/a", "nothing could be judged")
    return out


#: statuses that fail ``overall`` (a diverged what-if candidate is a fail, not a partial)
FAILING = ("fail", "diverged")


def overall_of(out: Mapping[str, Mapping[str, str]]) -> dict[str, str]:
    """``overall`` from the other verdicts: "fail" if any is fail or diverged; else "partial"
    if any is partial (a partial verdict is never a pass); else "pass" if any passes; else
    "n/a"."""
    items = [(k, v) for k, v in out.items() if k != "overall"]
    failed = [k for k, v in items if v.get("status") in FAILING]
    if failed:
        return _v("fail", "failed: " + ", ".join(failed))
    partial = [k for k, v in items if v.get("status") == "partial"]
    if partial:
        return _v("partial", "n/a (partial: " + ", ".join(partial) + " computed on part of the "
                  "flight only)")
    if any(v.get("status") == "pass" for _k, v in items):
        return _v("pass", "no verdict failed")
    return _v("n/a", "nothing could be judged")


def apply_partial(out: Mapping[str, Mapping[str, str]], share: float,
                  min_share: float) -> dict[str, dict[str, str]]:
    """Verdicts computed on ``share`` (0..1) of the flight's steps: below ``min_share`` a pass
    becomes "partial" with detail "n/a (partial: 15 % of the flight) ..." (it is never a pass);
    a fail stays a fail (what failed on part of the flight failed), its detail saying on how
    much. ``overall`` is recomputed (:func:`overall_of`)."""
    res = {k: dict(v) for k, v in out.items()}
    if share >= min_share:
        return res
    pct = f"{100.0 * share:.0f} % of the flight"
    for k, v in res.items():
        if k == "overall":
            continue
        if v.get("status") == "pass":
            res[k] = _v("partial", f"n/a (partial: {pct}) {v.get('detail', '')}".rstrip())
        elif v.get("status") == "fail":
            res[k] = _v("fail", f"{v.get('detail', '')} (on {pct})")
    res["overall"] = overall_of(res)
    return res
