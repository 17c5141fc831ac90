"""Pass/fail verdicts from a summary dict (docs/INTERFACES.md "summary.json"). Pure.

Each verdict is ``{"status": S, "detail": str}`` with S one of "pass", "fail", "n/a",
"partial" (computed on part of the flight), "diverged" (an open-loop replay left its physical
bounds: "diverged at t = ..."), "info". ``overall`` is "fail" if any verdict is "fail" or
"diverged", "pass" if at least one passes and none fails or is partial, else "partial" / "n/a".
A verdict computed on less than ``[replay] partial_share`` of the flight is "partial"
(:func:`apply_partial`, detail "n/a (partial: 15 % of the flight) ..."): never a pass.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def _v(status: str, detail: str) -> dict[str, Any]:
    return {"status": status, "detail": detail}


DIFFERENT_CONTROLLER = "different controller"


def _allowed(abs_tol: float, rel_tol: float | None, rms: Any) -> float:
    """The RMSE a command may have: ``rel_tol`` of its own RMS (a reproduction is at round-off,
    ~1e-15 of it), never more than the absolute tolerance; with no RMS known, the absolute one."""
    if rel_tol is None or not isinstance(rms, (int, float)):
        return abs_tol
    return min(abs_tol, max(rel_tol * float(rms), 1e-12))


def commands_verdict(commands: Mapping[str, Any], thrust_tol_N: float,
                     torque_tol_Nm: float, state_source: str | None = None,
                     other_controller: str | None = None, *,
                     rel_tol: float | None = None,
                     divergence: Mapping[str, Any] | None = None) -> dict[str, str]:
    """Pass when the thrust RMSE and every torque RMSE are within their allowed size
    (:func:`_allowed`: ``rel_tol`` of the thrust's RMS / the torque's RMS norm, at most
    thrust_tol_N / torque_tol_Nm); a log without torque (mavros AttitudeTarget) is judged on its
    thrust. A failing open-loop replay whose internal states left their physical bounds
    (``divergence``, quadlog.metrics.feasibility.state_divergence) is "diverged", not "fail":
    its command errors measure the divergence, not the controller.

    ``other_controller``: the log was flown by another controller (PX4's, mavros'; see
    ``commands.controller`` in the summary), which the paper's stack cannot be expected to
    match: the comparison is informative only, status "n/a" with ``reason`` "different
    controller" (never fail); tracking, safety and what-if figures are the point there."""
    if (commands.get("present") and not commands.get("n_compared") and divergence
            and divergence.get("diverged") and state_source not in (None, "logged")
            and commands.get("up_to_s") is not None):
        v = _v("diverged", f"replay diverged at t = {divergence.get('t_s'):.2f} s, before the "
                           "first step judged: no command figures"
                           + (f"; commands not comparable ({DIFFERENT_CONTROLLER}: the log was "
                              f"flown by {other_controller})" if other_controller else ""))
        if other_controller:
            v["reason"] = DIFFERENT_CONTROLLER
        return v
    if not commands.get("present") or not commands.get("n_compared"):
        return _v("n/a", "the log has no commands to compare with")
    th = commands["thrust"]["rmse_N"]
    tq = commands["torque"]["rmse_Nm"]
    if th is None:
        return _v("n/a", "no finite command pairs")
    no_torque = all(x is None for x in tq)
    if not no_torque and any(x is None for x in tq):
        return _v("n/a", "no finite command pairs")
    a_th = _allowed(thrust_tol_N, rel_tol, commands["thrust"].get("rms_N"))
    a_tq = _allowed(torque_tol_Nm, rel_tol, commands["torque"].get("rms_norm_Nm"))
    tq_text = ("torque not in the log (compared on thrust)" if no_torque else
               f"torque RMSE [{', '.join(f'{x:.3g}' for x in tq)}] N m (allowed {a_tq:.3g})")
    flag = implausible_flag(commands)
    upto = commands.get("up_to_s")
    span = f" (up to the divergence at t = {upto:.2f} s)" if upto is not None else ""
    diverged = bool(divergence and divergence.get("diverged")
                    and state_source not in (None, "logged"))
    rates = commands.get("rates") or {}
    rt = rates.get("rmse_rad_s")
    rt_text = ""
    if rt:
        vals = ", ".join(f"{x:.3g}" if x is not None else "n/a" for x in rt)
        rt_text = f", body-rate setpoint RMSE [{vals}] rad/s against Omega_d (26)"
    if other_controller:
        info = (f"informative only: thrust RMSE {th:.3g} N{flag}, "
                f"{tq_text.split(' (allowed')[0]}{rt_text}{span}")
        if diverged:
            v = _v("diverged", f"replay diverged at t = {divergence.get('t_s'):.2f} s; "  # type: ignore[union-attr]
                               f"commands not comparable ({DIFFERENT_CONTROLLER}: the log was "
                               f"flown by {other_controller}, not the paper's stack); {info}")
        else:
            v = _v("n/a", f"{DIFFERENT_CONTROLLER}: the log was flown by {other_controller}, "
                          f"not the paper's stack; {info}")
        v["reason"] = DIFFERENT_CONTROLLER
        return v
    ok = th <= a_th and (no_torque or all(x <= a_tq for x in tq))
    detail = f"thrust RMSE {th:.3g} N{flag} (allowed {a_th:.3g}), {tq_text}{span}"
    if rel_tol is not None:
        detail += f"; allowed = {rel_tol:g} of the command's RMS, at most the tolerance"
    if ok:
        return _v("pass", detail)
    if diverged:
        assert divergence is not None
        t = divergence.get("t_s")
        name = divergence.get("state")
        bound = (divergence.get("bounds") or {}).get(name)
        peak = (divergence.get("peak") or {}).get(name)
        return _v("diverged",
                  f"diverged at t = {t:.2f} s: the replayed {name} left its physical bound "
                  f"({bound:.3g}; peak {peak:.3g}) for {divergence.get('window_s', 0):g} s; "
                  f"open-loop replay on {state_source} inputs integrates their difference "
                  f"from the onboard ones; {detail}; --resync S compares k-step-ahead commands, "
                  "--state-source logged is the exact check")
    rms_tq = commands["torque"].get("rms_norm_Nm")
    nrm = commands["torque"].get("norm_rmse_Nm")
    if (rel_tol is not None and th <= a_th and isinstance(rms_tq, (int, float)) and rms_tq > 0
            and isinstance(nrm, (int, float)) and nrm <= 0.3 * rms_tq):
        detail += (f"; the thrust matches but the torque differs by {100 * nrm / rms_tq:.2g} % "
                   "of its RMS: the differentiator (28) takes sign(0) = 0 at step 0 "
                   "(x1(0) = R_d(0)), so a 1e-12 difference in U_c (another QP solver, "
                   "another discretisation path) flips sign(e) and moves x3 by kx3 dt "
                   "(docs/equations.md)")
    elif state_source not in (None, "logged"):
        detail += (f"; open-loop replay on {state_source} inputs: the differences include "
                   "those of the estimate from the onboard one; --state-source logged is the "
                   "exact check")
    return _v("fail", detail)


def implausible_flag(commands: Mapping[str, Any]) -> str:
    """" [implausible: ...]" when the replayed commands lie far outside what the vehicle's
    motors can give (``commands.replayed_plausible`` False: the plausibility rule's far-outside
    test), else "": said beside the figure, never a plain number."""
    if commands.get("replayed_plausible") is not False:
        return ""
    mth = commands.get("replayed_max_abs_thrust_N")
    mtq = [x for x in commands.get("replayed_max_abs_torque_Nm") or [] if x is not None]
    share = commands.get("replayed_far_outside_share") or 0.0
    tmax = commands.get("t_max_N")
    if not (isinstance(mth, (int, float)) and tmax):
        return " [implausible: the replayed commands lie far outside the motors' attainable set]"
    tq = f" and |tau| {max(mtq):.3g} N m" if mtq else ""
    return (f" [implausible: the replayed commands reach |f| {mth:.3g} N{tq}, "
            f"{100 * share:.3g} % of the steps far outside what motors of {tmax:g} N each can "
            "give]")


def plausibility_verdict(feas: Mapping[str, Any]) -> dict[str, str]:
    """Fail ("implausible") when the log's commands sit far outside what the mixer can produce
    for the vehicle config (quadlog.metrics.feasibility.wrench_feasibility); a flag, not an
    exit code."""
    if not feas or feas.get("plausible") is None:
        return _v("n/a", "no commands to check against the vehicle's motors")
    which = feas.get("of", "commands")
    tq = feas.get("max_abs_torque_Nm") or [None] * 3
    tq_s = ", ".join("n/a" if x is None else f"{x:.3g}" for x in tq)
    hov = feas.get("hover_authority_Nm") or {}
    hov_s = (f"; at hover the motors give at most {hov['x']:.2g} N m about a body axis and "
             f"{hov['xy_diagonal']:.2g} N m about the roll-pitch diagonal"
             if "x" in hov and "xy_diagonal" in hov else "")
    share = feas.get("far_outside_share") or 0.0
    out_share = feas.get("outside_share") or 0.0
    mth = feas.get("max_abs_thrust_N")
    base = (f"{which}: |f| up to {mth if mth is None else f'{mth:.3g}'} N, |tau| up to "
            f"[{tq_s}] N m; {100 * out_share:.3g} % of the steps outside the attainable set "
            f"(motor thrusts in [0, {feas.get('t_max_N', 0):g}] N), {100 * share:.3g} % far "
            f"outside{hov_s}")
    if feas.get("absurd_steps"):
        base += f"; {feas['absurd_steps']} steps with non-finite or absurd values"
    if feas["plausible"]:
        return _v("pass", base)
    return _v("fail", "implausible for the vehicle config: " + base)


def safety_verdict(safety: Mapping[str, Any], gamma: float,
                   flown_gamma: float | None = None) -> dict[str, str]:
    """Pass when the clearance |s_z| - gamma never went negative: on truth when present (what
    physically happened), else on the estimate. ``gamma`` is the requirement
    ([requirements] gamma_m); ``flown_gamma`` the flight's controller's, said when it
    differs."""
    from quadlog.metrics.requirements import Requirements

    g = Requirements(gamma_m=gamma, flown_gamma_m=flown_gamma).gamma_text()
    true = safety.get("min_clearance_true_m")
    est = safety.get("min_clearance_m")
    ref = safety.get("reference")
    ref_s = f"; target: {ref}" if ref else ""
    if true is not None:
        src = safety.get("true_source") or "truth"
        return _v("pass" if true >= 0 else "fail",
                  f"minimum clearance on {src} {true:.3f} m ({g}{ref_s})")
    if est is not None:
        return _v("pass" if est >= 0 else "fail",
                  f"minimum clearance on the estimate {est:.3f} m ({g}; no truth{ref_s})")
    return _v("n/a", "no relative altitude available")


def observer_verdict(observer: Mapping[str, Any], judged: str = "") -> dict[str, str]:
    """Pass when ||eta_hat - eta_f|| <= M_b (20) at every step; ``judged``: the required
    constants and the flown ones, when they differ (Requirements.observer_text)."""
    n = observer.get("bound_violations")
    if observer.get("eta_f_source") is None or n is None:
        return _v("n/a", "no eta_f reference (needs /sim/eta_f or mocap)")
    r = observer.get("max_error_over_bound")
    rt = f"{r:.3g}" if r is not None else "inf"
    detail = f"{n} steps above M_b, worst ratio {rt} (eta_f from {observer['eta_f_source']})"
    a = observer.get("assumed_constants") or {}
    mc = observer.get("measured_constants") or {}
    if a:
        detail += (f"; M_b assumes ||e_eta(0)|| <= {a.get('E0'):g} m/s^2 and "
                   f"||d eta_f/dt|| <= {a.get('eta2'):g} m/s^3")
    if mc.get("E0") is not None and mc.get("eta2") is not None:
        mr = mc.get("max_error_over_bound")
        mt = mc.get("max_error_over_tight_bound")
        detail += (f"; measured on {mc.get('source', 'truth')}: E0 = {mc['E0']:.3g}, eta2 = "
                   f"{mc['eta2']:.3g}, worst ratio with them {_g(mr)} (tight {_g(mt)})")
        over = [k for k in ("E0", "eta2") if a.get(k) is not None and mc[k] > a[k]]
        broken = any(isinstance(x, (int, float)) and x > 1 for x in (mr, mt))
        if n == 0 and over:
            detail += (f"; the pass rests on the assumed {' and '.join(over)}, which the "
                       "measured flight exceeds")
        elif n == 0 and broken:
            detail += ("; the pass rests on the slack of the assumed constants: with the "
                       "measured ones the bound is exceeded, which (15)-(20) do not allow (the "
                       "initial attitude transient's coupling, docs/equations.md)")
        elif n == 0:
            detail += "; it holds with the measured constants too"
    elif mc.get("source"):
        detail += f"; measured constants {mc['source']}"
    if judged:
        detail += f"; {judged}"
    if n and observer.get("e_v_from") not in (None, "mocap"):
        detail += (f". Why: the bound (15)-(20) assumes the observer is fed the exact e_v; here "
                   f"it is fed {observer['e_v_from']}, whose noise enters eta_hat = z + alpha "
                   "e_v directly (docs/equations.md)")
    return _v("pass" if n == 0 else "fail", detail)


def _g(x: Any) -> str:
    return "n/a" if x is None else f"{x:.3g}"


_REF_NAME = {"settled_mean": "the APF's settled ", "cbf_feasible": "the CBF-feasible ",
             "baseline_s_d": "the baseline's "}


def _vec(v: Any) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "] m" if v is not None else "n/a"


def tracking_verdict(tracking: Mapping[str, Any], band_m: float) -> dict[str, Any]:
    """Pass when the position error against the reachable reference (the CBF-feasible s_d',
    the APF's settled mean, else s_d: ``tracking.position_reference``) settles inside the band
    and stays there to the end. The detail names that reference; ``details`` say why it is the
    reference and give the figure against the raw s_d."""
    if tracking.get("position_rmse_m") is None:
        return _v("n/a", "no position error available")
    ts = tracking.get("settling_time_s")
    kind = tracking.get("position_reference") or tracking.get("settling_reference") or "s_d"
    ref = tracking.get("position_s_ref_m") or tracking.get("settling_s_d_m")
    what, why = {
        "settled_mean": ("||s - s_ref||", "s_ref is where the APF settles, the mean of s over "
                         "the last 25 % of the run: the APF's equilibrium has no closed form"),
        "cbf_feasible": ("||s - s_d'||", "s_d' is s_d with z clamped to magnitude gamma: s_d "
                         "asks for |s_d_z| < gamma, which the CBF does not allow"),
        "baseline_s_d": ("||s - s_d||", "s_d of the baseline run (every candidate is measured "
                         "on the baseline's reference)"),
    }.get(str(kind), ("||e_p||", ""))
    sym = what.strip("|").split(" - ")[1] if " - " in what else "s_d"
    ref_txt = (f" against {_REF_NAME.get(str(kind), '')}{sym} = {_vec(ref)}" if ref is not None
               else "")
    head = (f"{what} does not settle within {band_m:g} m by the end" if ts is None
            else f"{what} within {band_m:g} m from t = {ts:.2f} s to the end")
    steady = tracking.get("steady_position_rmse_m")
    win = tracking.get("steady_window_s")
    tail = f"; whole-run RMSE {tracking['position_rmse_m']:.3g} m"
    if steady is not None and win:
        tail = f"; steady RMSE {steady:.3g} m, whole-run {tracking['position_rmse_m']:.3g} m"
    details = []
    if why:
        details.append(f"reference {sym} = {_vec(ref)}: {why}")
    if steady is not None and win:
        details.append(f"steady window {win[0]:.2f}-{win[1]:.2f} s "
                       f"({tracking.get('steady_window_rule')}); the whole-run RMSE includes "
                       "the transient")
    sd = tracking.get("position_rmse_sd_m")
    if kind not in ("s_d", None) and sd is not None:
        details.append(f"whole-run RMSE {sd:.3g} m against s_d (unreachable under the CBF)"
                       if kind == "cbf_feasible" else
                       f"whole-run RMSE {sd:.3g} m against s_d")
    out = _v("fail" if ts is None else "pass", head + tail + ref_txt)
    if details:
        out["details"] = details
    return out


def verdicts(summary: Mapping[str, Any], *, gamma: float, thrust_tol_N: float,
             torque_tol_Nm: float, settle_band_m: float,
             command_rel_tol: float | None = None) -> dict[str, dict[str, str]]:
    """All verdicts plus ``overall`` from the summary sections (``plausibility`` when the
    summary has a ``feasibility`` section). ``overall`` is "fail" if any verdict is "fail" or
    "diverged"; a "partial" verdict is never a pass. ``gamma`` is the required one; the
    summary's ``requirements`` section (when present) adds the flown controller's values to the
    texts where they differ."""
    from quadlog.metrics.requirements import Requirements

    req = Requirements.from_dict(summary.get("requirements"))
    out = {
        "commands_match": commands_verdict(summary.get("commands", {}), thrust_tol_N,
                                           torque_tol_Nm, summary.get("state_source"),
                                           summary.get("commands", {}).get("controller"),
                                           rel_tol=command_rel_tol,
                                           divergence=summary.get("divergence")),
        "safety": safety_verdict(summary.get("safety", {}), gamma,
                                 req.flown_gamma_m if req is not None else None),
        "observer_bound": observer_verdict(summary.get("observer", {}),
                                           req.observer_text() if req is not None else ""),
        "tracking_converged": tracking_verdict(summary.get("tracking", {}), settle_band_m),
    }
    if "feasibility" in summary:
        out["plausibility"] = plausibility_verdict(summary.get("feasibility") or {})
    out["overall"] = overall_of(out)
    return out


#: statuses that fail ``overall`` (a diverged what-if candidate is a fail, not a partial)
FAILING = ("fail", "diverged")


def overall_of(out: Mapping[str, Mapping[str, str]]) -> dict[str, str]:
    """``overall`` from the other verdicts: "fail" if any is fail or diverged; else "partial"
    if any is partial (a partial verdict is never a pass); else "pass" if any passes; else
    "n/a"."""
    items = [(k, v) for k, v in out.items() if k != "overall"]
    # a diverged replay of another controller's log says the replay is not comparable, not
    # that the flight failed (its verdict is shown as diverged, with the reason)
    failed = [k for k, v in items if v.get("status") in FAILING
              and v.get("reason") != DIFFERENT_CONTROLLER]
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


def not_flying(out: Mapping[str, Mapping[str, str]], reason: str) -> dict[str, dict[str, str]]:
    """Every verdict of a log with no airborne time: "n/a" with detail "n/a: not flying (...)"
    (``reason`` is the window's rule, quadlog.metrics.phases.Window). Nothing the vehicle did
    on the ground is judged as flight."""
    text = reason if reason.startswith("not flying") else f"not flying ({reason})"
    res = {k: _v("n/a", f"n/a: {text}") for k in out if k != "overall"}
    res["overall"] = _v("n/a", f"n/a: {text}")
    return res


def setpoint_tracking_verdict(sp: Mapping[str, Any] | None, band_m: float,
                              controller: str) -> dict[str, str]:
    """tracking_converged of a log another controller flew: judged against the log's own
    position setpoints (quadlog.replay.setpoints), not the paper's s_d: pass when the RMSE of
    ||p - p_sp|| over the window is within ``band_m``; n/a with the reason when the log has no
    setpoints."""
    if not sp or sp.get("rmse_m") is None:
        why = (sp or {}).get("reason") or "no setpoints"
        return _v("n/a", f"another controller flew ({controller}): tracking is judged against "
                         f"the log's own position setpoints, and there are none to use ({why}); "
                         "the paper's s_d is not its reference")
    detail = (f"against {sp['reference']}: ||p - p_sp|| RMSE {sp['rmse_m']:.3g} m (band "
              f"{band_m:g} m), max {sp['max_m']:.3g} m at t = {sp['max_time_s']:.2f} s from the "
              f"log start, within the band on {100 * sp['within_band_share']:.0f} % of "
              f"{sp['n']} samples; another controller flew ({controller}): the paper's s_d is "
              "not its reference")
    return _v("pass" if sp["rmse_m"] <= band_m else "fail", detail)
