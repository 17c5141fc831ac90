"""Pass/fail verdicts from a summary dict (docs/INTERFACES.md "summary.json"). Pure.

Each verdict is ``{"status": S, "detail": str, "details": [str] (optional)}``: ``detail`` one
sentence (at most about 200 characters, with units), ``details`` the rest (the JSON and the
report's expander). S is one of "pass", "pass-assumed" (a pass resting on assumed constants the
measured flight exceeds: counted as a pass, flagged), "fail", "n/a", "partial" (computed on
part of the flight), "diverged" (an open-loop replay left its physical bounds: "diverged at
t = ..."), "info". ``overall`` is "fail" if any verdict is "fail" or
"diverged", "pass" if at least one passes and none fails or is partial, else "partial" / "n/a".
A verdict computed on less than ``[replay] partial_share`` of the flight is "partial"
(:func:`apply_partial`, detail "n/a (partial: 15 % of the flight) ..."): never a pass.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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


def _with(v: dict[str, Any], details: list[str]) -> dict[str, Any]:
    """``v`` with ``details`` (the sentences beyond the one-line detail) when there are any."""
    if details:
        v["details"] = details
    return v


def commands_verdict(commands: Mapping[str, Any], thrust_tol_N: float,
                     torque_tol_Nm: float, state_source: str | None = None,
                     other_controller: str | None = None, *,
                     rel_tol: float | None = None,
                     divergence: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Pass when the thrust RMSE and every torque RMSE are within their allowed size
    (:func:`_allowed`: ``rel_tol`` of the thrust's RMS / the torque's RMS norm, at most
    thrust_tol_N / torque_tol_Nm); a log without torque (mavros AttitudeTarget) is judged on its
    thrust. A failing open-loop replay whose internal states left their physical bounds
    (``divergence``, quadlog.metrics.feasibility.state_divergence) is "diverged", not "fail":
    its command errors measure the divergence, not the controller.

    ``other_controller``: the log was flown by another controller (PX4's, mavros'; see
    ``commands.controller`` in the summary), which the paper's stack cannot be expected to
    match: the comparison is informative only, status "n/a" with ``reason`` "different
    controller" (never fail); tracking, safety and what-if figures are the point there.
    The detail is one sentence; ``details`` hold the rest (why, the tolerances' rule)."""
    if (commands.get("present") and not commands.get("n_compared") and divergence
            and divergence.get("diverged") and state_source not in (None, "logged")
            and commands.get("up_to_s") is not None):
        v = _v("diverged", f"replay diverged at t = {divergence.get('t_s'):.2f} s, before the "
                           "first step judged: no command figures")
        if other_controller:
            v["reason"] = DIFFERENT_CONTROLLER
            v["details"] = [f"commands not comparable ({DIFFERENT_CONTROLLER}: the log was "
                            f"flown by {other_controller})"]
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
    tq_vals = "[" + ", ".join(f"{x:.3g}" for x in tq) + "] N m" if not no_torque else ""
    tq_text = ("torque not in the log" if no_torque else
               f"torque RMSE {tq_vals} (allowed {a_tq:.3g} N m)")
    flag = implausible_flag(commands, short=True)
    upto = commands.get("up_to_s")
    span = f" (up to the divergence at t = {upto:.2f} s)" if upto is not None else ""
    diverged = bool(divergence and divergence.get("diverged")
                    and state_source not in (None, "logged"))
    details: list[str] = [implausible_flag(commands).strip(" []")] if flag else []
    rates = commands.get("rates") or {}
    rt = rates.get("rmse_rad_s")
    if rt:
        vals = ", ".join(f"{x:.3g}" if x is not None else "n/a" for x in rt)
        details.append(f"body-rate setpoint RMSE [{vals}] rad/s against Omega_d (26)")
    if other_controller:
        info = (f"informative only: thrust RMSE {th:.3g} N{flag}"
                + (f", torque RMSE {tq_vals}" if tq_vals else "") + span)
        flown = f"the log was flown by {other_controller}, not the paper's stack"
        if diverged:
            v = _v("diverged", f"replay diverged at t = {divergence.get('t_s'):.2f} s; "  # type: ignore[union-attr]
                               f"commands not comparable ({DIFFERENT_CONTROLLER}); {info}")
        else:
            v = _v("n/a", f"{DIFFERENT_CONTROLLER}: {info}")
        v["reason"] = DIFFERENT_CONTROLLER
        return _with(v, [flown, *details])
    ok = th <= a_th and (no_torque or all(x <= a_tq for x in tq))
    detail = f"thrust RMSE {th:.3g} N{flag} (allowed {a_th:.3g} N), {tq_text}{span}"
    if no_torque:
        details.insert(0, "the log has no torque: judged on the thrust")
    if rel_tol is not None:
        details.append(f"allowed = {rel_tol:g} of the command's RMS, at most the tolerance "
                       f"({thrust_tol_N:g} N, {torque_tol_Nm:g} N m)")
    if ok:
        return _with(_v("pass", detail), details)
    if diverged:
        assert divergence is not None
        t = divergence.get("t_s")
        name = divergence.get("state")
        bound = (divergence.get("bounds") or {}).get(name)
        peak = (divergence.get("peak") or {}).get(name)
        return _with(_v("diverged",
                        f"diverged at t = {t:.2f} s: the replayed {name} left its bound "
                        f"({bound:.3g}; peak {peak:.3g}); thrust RMSE {th:.3g} N{flag}{span}"),
                     [f"the replayed {name} stayed outside its physical bound for "
                      f"{divergence.get('window_s', 0):g} s",
                      f"open-loop replay on {state_source} inputs integrates their difference "
                      "from the onboard ones", detail, "--resync S compares k-step-ahead "
                      "commands, --state-source logged is the exact check", *details])
    rms_tq = commands["torque"].get("rms_norm_Nm")
    nrm = commands["torque"].get("norm_rmse_Nm")
    if (rel_tol is not None and th <= a_th and isinstance(rms_tq, (int, float)) and rms_tq > 0
            and isinstance(nrm, (int, float)) and nrm <= 0.3 * rms_tq):
        details.append(f"the thrust matches but the torque differs by {100 * nrm / rms_tq:.2g} "
                       "% of its RMS: the differentiator (28) takes sign(0) = 0 at step 0 "
                       "(x1(0) = R_d(0)), so a 1e-12 difference in U_c (another QP solver, "
                       "another discretisation path) flips sign(e) and moves x3 by kx3 dt "
                       "(docs/equations.md)")
    elif state_source not in (None, "logged"):
        details.append(f"open-loop replay on {state_source} inputs: the differences include "
                       "those of the estimate from the onboard one; --state-source logged is "
                       "the exact check")
    return _with(_v("fail", detail), details)


def implausible_flag(commands: Mapping[str, Any], short: bool = False) -> str:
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
    if short:  # beside the figure in a one-sentence detail; the full flag goes to details
        return f" [implausible: the replayed commands reach |f| {mth:.3g} N]"
    tq = f" and |tau| {max(mtq):.3g} N m" if mtq else ""
    return (f" [implausible: the replayed commands reach |f| {mth:.3g} N{tq}, "
            f"{100 * share:.3g} % of the steps far outside what motors of {tmax:g} N each can "
            "give]")


def plausibility_verdict(feas: Mapping[str, Any]) -> dict[str, Any]:
    """Fail ("implausible") when the log's commands sit far outside what the mixer can produce
    for the vehicle config (quadlog.metrics.feasibility.wrench_feasibility); a flag, not an
    exit code."""
    if not feas or feas.get("plausible") is None:
        return _v("n/a", "no commands to check against the vehicle's motors")
    which = feas.get("of", "commands")
    tq = feas.get("max_abs_torque_Nm") or [None] * 3
    tq_s = ", ".join("n/a" if x is None else f"{x:.3g}" for x in tq)
    hov = feas.get("hover_authority_Nm") or {}
    share = feas.get("far_outside_share") or 0.0
    out_share = feas.get("outside_share") or 0.0
    mth = feas.get("max_abs_thrust_N")
    head = (f"{100 * out_share:.3g} % of {which} outside what the motors can produce (thrusts "
            f"in [0, {feas.get('t_max_N', 0):g}] N), {100 * share:.3g} % far outside")
    details = [f"|f| up to {'n/a' if mth is None else f'{mth:.3g}'} N, |tau| up to [{tq_s}] "
               "N m"]
    if "x" in hov and "xy_diagonal" in hov:
        details.append(f"at hover the motors give at most {hov['x']:.2g} N m about a body axis "
                       f"and {hov['xy_diagonal']:.2g} N m about the roll-pitch diagonal")
    if feas.get("absurd_steps"):
        details.append(f"{feas['absurd_steps']} steps with non-finite or absurd values")
    if feas["plausible"]:
        return _with(_v("pass", head), details)
    return _with(_v("fail", "implausible for the vehicle config: " + head), details)


def _clearance(value: float, gamma: float) -> str:
    """"0.089 m above gamma (0.7 m)" / "0.015 m below gamma (0.7 m)"."""
    return f"{abs(value):.3f} m {'above' if value >= 0 else 'below'} gamma ({gamma:g} m)"


def safety_verdict(safety: Mapping[str, Any], gamma: float,
                   flown_gamma: float | None = None) -> dict[str, Any]:
    """Pass when the clearance |s_z| - gamma never went negative: on truth when present (what
    physically happened), else on the estimate. ``gamma`` is the requirement
    ([requirements] gamma_m); ``flown_gamma`` the flight's controller's, said when it
    differs ("judged at gamma 0.7 m; the flight's controller used 0.3 m")."""
    from quadlog.metrics.requirements import Requirements

    req = Requirements(gamma_m=gamma, flown_gamma_m=flown_gamma)
    both = f"; {req.gamma_text()}" if req.gamma_differs() else ""
    true = safety.get("min_clearance_true_m")
    est = safety.get("min_clearance_m")
    ref = safety.get("reference")
    ref_s = f"; target: {ref}" if ref else ""
    if true is not None:
        src = safety.get("true_source") or "truth"
        return _v("pass" if true >= 0 else "fail",
                  f"minimum clearance on {src} {_clearance(true, gamma)}{both}{ref_s}")
    if est is not None:
        return _v("pass" if est >= 0 else "fail",
                  f"minimum clearance on the estimate {_clearance(est, gamma)}{both} (no "
                  f"truth){ref_s}")
    return _v("n/a", "no relative altitude available")


#: a pass that rests on assumed constants the measured flight exceeds: counted as a pass, with
#: a flag (overall's ``flags``, the batch and regress lines, the index)
PASS_ASSUMED = "pass-assumed"
#: the statuses that count as a pass
PASSING = ("pass", PASS_ASSUMED)


def observer_verdict(observer: Mapping[str, Any], judged: str = "") -> dict[str, Any]:
    """Pass when ||eta_hat - eta_f|| <= M_b (20) at every step; ``judged``: the required
    constants and the flown ones, when they differ (Requirements.observer_text). A pass whose
    measured constants (from the simulator's truth) exceed the assumed ones, or break the bound
    with them, is PASS_ASSUMED: it rests on the assumption, never "PASS ... exceeded"."""
    n = observer.get("bound_violations")
    if observer.get("eta_f_source") is None or n is None:
        return _v("n/a", "no eta_f reference (needs /sim/eta_f or mocap)")
    r = observer.get("max_error_over_bound")
    rt = f"{r:.3g}" if r is not None else "inf"
    a = observer.get("assumed_constants") or {}
    mc = observer.get("measured_constants") or {}
    consts = (f" (E0 {a.get('E0'):g} m/s^2, eta2 {a.get('eta2'):g} m/s^3)"
              if a.get("E0") is not None and a.get("eta2") is not None else "")
    detail = f"{n} steps above M_b{consts}, worst ratio {rt} (eta_f from " \
             f"{observer['eta_f_source']})"
    details: list[str] = []
    if a:
        details.append(f"M_b (20) assumes ||e_eta(0)|| <= {a.get('E0'):g} m/s^2 and "
                       f"||d eta_f/dt|| <= {a.get('eta2'):g} m/s^3")
    status = "pass" if n == 0 else "fail"
    if mc.get("E0") is not None and mc.get("eta2") is not None:
        mr = mc.get("max_error_over_bound")
        mt = mc.get("max_error_over_tight_bound")
        details.append(f"measured on {mc.get('source', 'truth')}: E0 = {mc['E0']:.3g} m/s^2, "
                       f"eta2 = {mc['eta2']:.3g} m/s^3, worst ratio with them {_g(mr)} "
                       f"(tight {_g(mt)})")
        over = [k for k in ("E0", "eta2") if a.get(k) is not None and mc[k] > a[k]]
        broken = any(isinstance(x, (int, float)) and x > 1 for x in (mr, mt))
        if n == 0 and over:
            status = PASS_ASSUMED
            detail = (f"0 steps above M_b{consts} on the assumed {' and '.join(over)}; the "
                      f"measured flight exceeds {'them' if len(over) > 1 else 'it'}")
        elif n == 0 and broken:
            status = PASS_ASSUMED
            detail = (f"0 steps above M_b{consts}; with the measured constants the worst ratio "
                      f"is {_g(mr)}: the pass rests on the assumed ones")
            details.append("(15)-(20) do not allow a measured ratio above 1: the initial "
                           "attitude transient's coupling (docs/equations.md)")
        elif n == 0:
            details.append("it holds with the measured constants too")
    elif mc.get("source"):
        details.append(f"measured constants {mc['source']}")
    if judged:
        details.insert(0, judged)
    if n and observer.get("e_v_from") not in (None, "mocap"):
        detail += (f"; why: fed {observer['e_v_from']}, not the exact e_v (15)-(20) assume")
        details.append(f"the noise of {observer['e_v_from']} enters eta_hat = z + alpha e_v "
                       "directly (docs/equations.md)")
    return _with(_v(status, detail), details)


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


def overall_of(out: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``overall`` from the other verdicts: "fail" if any is fail or diverged; else "partial"
    if any is partial (a partial verdict is never a pass); else "pass" if any passes (a
    PASS_ASSUMED counts, and is named in ``flags``); else "n/a"."""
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
    if any(v.get("status") in PASSING for _k, v in items):
        assumed = [k for k, v in items if v.get("status") == PASS_ASSUMED]
        if assumed:
            res = _v("pass", "no verdict failed; " + ", ".join(assumed) + " on assumed "
                     "constants (pass-assumed)")
            res["flags"] = [f"{k}: {PASS_ASSUMED}" for k in assumed]
            return res
        return _v("pass", "no verdict failed")
    return _v("n/a", "nothing could be judged")


def is_pass(status: Any) -> bool:
    """A status that counts as a pass ("pass", "pass-assumed")."""
    return status in PASSING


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
        if v.get("status") in PASSING:
            res[k] = {**v, **_v("partial", f"n/a (partial: {pct}) {v.get('detail', '')}"
                                .rstrip())}
        elif v.get("status") == "fail":
            res[k] = {**v, **_v("fail", f"{v.get('detail', '')} (on {pct})")}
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


def count_line(runs: Sequence[Mapping[str, Any] | None], noun: str = "runs") -> str:
    """The summary line of several runs, counted by their verdicts: ``"14 runs: 0 pass, 14 fail
    (plausibility 14), 0 errors"``. ``runs``: each run's ``{verdict: status}`` (or the
    summary's verdicts ``{name: {"status": ...}}``), None for a run that did not complete (an
    error). A pass-assumed overall is a pass, counted in ``(N on assumed constants)``;
    partial and n/a runs are counted when there are any."""
    import collections

    n_pass = n_fail = n_err = n_assumed = 0
    other: collections.Counter = collections.Counter()
    failed: collections.Counter = collections.Counter()
    for r in runs:
        if r is None:
            n_err += 1
            continue
        st = {k: (v.get("status") if isinstance(v, Mapping) else v) for k, v in r.items()}
        ov = st.get("overall") or overall_of({k: {"status": s} for k, s in st.items()
                                              if isinstance(s, str)})["status"]
        if ov in FAILING:
            n_fail += 1
            failed.update(k for k, s in st.items() if k != "overall" and s in FAILING)
        elif ov in PASSING:
            n_pass += 1
            n_assumed += any(s == PASS_ASSUMED for s in st.values())
        else:
            other[str(ov)] += 1
    total = n_pass + n_fail + n_err + sum(other.values())
    text = f"{total} {noun}: {n_pass} pass"
    if n_assumed:
        text += f" ({n_assumed} on assumed constants)"
    text += f", {n_fail} fail"
    if failed:
        text += " (" + ", ".join(f"{k} {n}" for k, n in sorted(failed.items())) + ")"
    for k, n in sorted(other.items()):
        text += f", {n} {k}"
    return text + f", {n_err} error{'s' if n_err != 1 else ''}"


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
              f"{band_m:g} m), max {sp['max_m']:.3g} m at t = {sp['max_time_s']:.2f} s")
    return _with(_v("pass" if sp["rmse_m"] <= band_m else "fail", detail),
                 [f"within the band on {100 * sp['within_band_share']:.0f} % of {sp['n']} "
                  "samples (t from the log start)",
                  f"another controller flew ({controller}): the paper's s_d is not its "
                  "reference"])
