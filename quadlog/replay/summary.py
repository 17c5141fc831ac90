"""summary.json's figures from the traces: the command comparison, safety, the observer
bound, tracking, and the verdicts (quadlog.metrics), with what was skipped and why."""

from __future__ import annotations

import collections
import datetime as _dt
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog._heap import trim_heap
from quadlog.config import Config, config_hash, to_dict
from quadlog.replay.configs import flown_estimator
from quadlog.replay.results import Summary


def _log_size(path: Path) -> int | None:
    try:
        if path.is_dir():
            return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        return path.stat().st_size
    except OSError:
        return None


def log_base_name(log_path: str | Path) -> str:
    """A log's file name with its format suffix, always one safe path component (a log named
    ``...mcap`` keeps its name; ``..`` or an empty name becomes the folder's name, else "log").
    The first step of batch's run-id rule and the default replay folder's name."""
    p = Path(log_path)
    name = p.name
    if name in ("", ".", ".."):
        name = Path(os.path.abspath(p)).name
    name = name.replace("/", "_").replace("\\", "_")
    if name in ("", ".", ".."):
        name = "log"
    return name


def log_stem(path: Path) -> str:
    """A log's file name without its format suffix (.mcap, .bag, .db3): the name in a
    summary and a what-if, and of the default output folders."""
    name = Path(path).name
    for ext in (".mcap", ".bag", ".db3"):
        if name.endswith(ext):
            return name[: -len(ext)]
    return name


def _reproduces_onboard(log: Any, source_name: str) -> bool:
    """True when the replay is expected to reproduce the onboard pipeline exactly: a log whose
    controller flew the vision estimator (the record of :func:`flown_estimator`) replayed on
    detections or vision, which run that same estimator (quadlog.estimation.onboard). A log
    flown on ``noisy_truth`` (Sims A, B, C) or whose estimator is unknown does not."""
    if source_name not in ("detections", "vision"):
        return False
    return flown_estimator(log)[0] == "vision"


def _dedupe_jump_warnings(ws: list[str], keep: int = 5) -> list[str]:
    if len(ws) <= keep:
        return ws
    return ws[:keep] + [f"... and {len(ws) - keep} more time jumps"]


def _col3(tr: pd.DataFrame, name: str) -> np.ndarray | None:
    cols = [f"{name}_{a}" for a in "xyz"]
    if not all(c in tr for c in cols):
        return None
    return tr[cols].to_numpy(dtype=float)


def other_controller(log: Any) -> str | None:
    """Who flew a log whose commands are not the paper's stack's: the log's commands are
    normalised setpoints (PX4's thrust/torque setpoints or actuator_controls_0, mavros'
    AttitudeTarget), not a WrenchStamped of f and tau; None otherwise."""
    if getattr(log, "command_convention", "wrench") != "normalised":
        return None
    topic = getattr(log, "roles", {}).get("command", "")
    info = getattr(log, "topics", {}).get(topic)
    msgtype = getattr(info, "msgtype", "")
    if msgtype.startswith("mavros_msgs/"):
        return f"the autopilot's controller behind mavros ({topic}, AttitudeTarget)"
    return f"PX4's controller ({topic}, normalised setpoints)"


def rate_setpoints(tr: pd.DataFrame, log: Any, cfg: Config) -> dict[str, Any] | None:
    """The log's body-rate setpoints (role rate_setpoint: mavros AttitudeTarget.body_rate, PX4
    vehicle_rates_setpoint), held at each step (newest stamp <= the step's), against the
    replayed desired rate Omega_d (26): per axis RMSE, bias, correlation [rad/s]. What such a
    log carries besides its thrust; None when it has none."""
    if "rate_setpoint" not in getattr(log, "roles", {}) or not len(tr) or \
            not all(f"Omega_d_{a}" in tr for a in "xyz"):
        return None
    from quadlog import metrics as M

    st = log.read("rate_setpoint", stamps=cfg.replay.stamps)
    ns = np.asarray(st.stamp_ns, dtype=np.int64)
    steps = tr["stamp_ns"].to_numpy(np.int64)
    i = np.searchsorted(ns, steps, side="right") - 1
    logged = np.full((steps.size, 3), np.nan)
    ok = i >= 0
    logged[ok] = np.asarray(st.v, dtype=float)[i[ok]]
    t = tr["t_s"].to_numpy(float)
    om = _need3(tr, "Omega_d")
    ch = [M.compare_channel(t, logged[:, k], om[:, k], tol=math.inf, max_lag_s=0.0)
          for k in range(3)]
    return {"topic": log.roles["rate_setpoint"], "n_compared": int(ok.sum()),
            "rmse_rad_s": [c.rmse for c in ch], "bias_rad_s": [c.bias for c in ch],
            "corr": [c.corr for c in ch]}


def replayed_plausibility(t: np.ndarray, tr: pd.DataFrame, cfg: Config) -> dict[str, Any]:
    """The replayed commands (f, tau) against what the vehicle's motors can give, by the
    plausibility rule's far-outside test (quadlog.metrics.feasibility.wrench_feasibility):
    {"replayed_plausible": bool | None, "replayed_max_abs_thrust_N", "replayed_far_outside_share"}.
    A figure of commands no vehicle can produce is flagged where it is shown, never plain."""
    from quadlog.metrics.feasibility import wrench_feasibility
    from quadlog.sim.plant import QuadXMixer

    tau = _col3(tr, "tau")
    if not len(tr) or tau is None or "f" not in tr:
        return {"replayed_plausible": None}
    mx = QuadXMixer(cfg.vehicle)
    d = wrench_feasibility(t, tr["f"].to_numpy(float), tau, mx.A, mx.t_max)
    return {"replayed_plausible": d["plausible"],
            "replayed_max_abs_thrust_N": d["max_abs_thrust_N"],
            "replayed_far_outside_share": d["far_outside_share"], "t_max_N": d["t_max_N"],
            "replayed_max_abs_torque_Nm": d["max_abs_torque_Nm"]}


def _need3(tr: pd.DataFrame, name: str) -> np.ndarray:
    """name_x, name_y, name_z as (N, 3); a KeyError naming them when the traces lack one (the
    section that needs them then becomes a warning)."""
    x = _col3(tr, name)
    if x is None:
        raise KeyError(f"the traces have no {name}_x/y/z columns")
    return x


def _summarise(tr: pd.DataFrame, log: Any, log_path: Path, cfg: Config, source_name: str,
               source: Any, has_cmd: bool, rate_used: float | None, eta_src: str | None,
               skipped: collections.Counter, warnings: list[str],
               full: pd.DataFrame | None = None, truth_mode: str | None = None) -> Summary:
    from quadlog import __version__
    from quadlog import metrics as M
    from quadlog.metrics.requirements import Requirements

    n = len(tr)
    t = tr["t_s"].to_numpy(dtype=float) if n else np.zeros(0)
    rc = cfg.replay
    req = Requirements.of(cfg)  # the thresholds judged: the user's, never the log's

    def section(name: str, fn: Any, null: Any) -> Any:
        try:
            return fn()
        except Exception as err:  # noqa: BLE001 - one bad figure must not lose the rest
            warnings.append(f"{name} figures could not be computed: {type(err).__name__}: {err}")
            return null
        finally:
            trim_heap()  # a section's temporaries, and the pages of the columns it read

    # commands
    null_cmd = {"present": has_cmd, "n_compared": 0,
                "thrust": dict.fromkeys(("rmse_N", "max_abs_N", "bias_N", "corr", "lag_s",
                                         "first_divergence_s", "rel_rmse")),
                "torque": {k: [None] * 3 for k in ("rmse_Nm", "max_abs_Nm", "bias_Nm", "corr",
                                                   "lag_s", "first_divergence_s", "rel_rmse")}}

    def commands() -> dict[str, Any]:
        tc, tt = (t, tr) if cut is None else (t[cut], tr[cut])
        if not has_cmd or not len(tt):
            return null_cmd
        d = M.compare_commands(tc, tt["f_log"].to_numpy(float), _need3(tt, "tau_log"),
                               tt["f"].to_numpy(float), _need3(tt, "tau"),
                               thrust_tol_N=rc.thrust_tol_N, torque_tol_Nm=rc.torque_tol_Nm,
                               max_lag_s=rc.max_lag_s)
        return {"present": True, **d, **replayed_plausibility(tc, tt, cfg)}

    null_safety: dict[str, Any] = {k: None for k in ("min_clearance_m", "min_clearance_time_s",
                                     "min_clearance_true_m", "time_below_gamma_s",
                                     "fraction_below_gamma", "time_below_gamma_true_s",
                                     "cbf_active_fraction", "correction_max", "correction_mean",
                                     "qp_slack_min", "qp_iter_max")}
    null_safety.update(violations=[], qp_status_counts={})

    def safety() -> dict[str, Any]:
        if not n:
            return null_safety
        st = tr["s_true_z"].to_numpy(float) if "s_true_z" in tr else None
        d = M.safety_summary(t, tr["s_z"].to_numpy(float), req.gamma_m, st)
        roles = getattr(log, "roles", None) or {}
        # what "true" is: where the truth columns came from (replay.truth.Truth.mode: the
        # simulator's truth, or mocap, an independent measurement)
        d["true_source"] = {"truth": "simulator truth", "mocap": "mocap"}.get(truth_mode or "")
        # what the clearance is measured to (each verdict says its reference)
        d["reference"] = (f"the target's pose ({roles['mocap_target']})"
                          if "mocap_target" in roles else
                          "the onboard relative estimate" if source_name == "logged" else
                          "the fixed pad [replay] target_position"
                          if cfg.origin("replay", "target_position") is not None else None)
        tt = tr if cut is None else tr[cut]
        d.update(M.cbf_activity(tt["cbf_active"].to_numpy(bool), _need3(tt, "U"),
                                _need3(tt, "U_c"), tt["qp_slack"].to_numpy(float),
                                tt["qp_status"].astype(str).tolist(),
                                tt["qp_iter"].to_numpy(float)))
        if cut is not None:
            d["cbf_up_to_s"] = float(div_d["t_s"])
        if not cfg.controller.cbf:
            warnings.append("the CBF is off in this config: cbf_active_fraction is 0 by design")
        return d

    null_obs = M.observer_summary(np.zeros(0), np.zeros((0, 3)), None, np.zeros(0), np.zeros(0),
                                  None)

    def observer() -> dict[str, Any]:
        if not n:
            return null_obs
        tt, to = (tr, t) if cut is None else (tr[cut], t[cut])
        eta = _col3(tt, "eta_f_true") if eta_src else None
        c = cfg.controller
        mb, mbt = tt["M_b"].to_numpy(float), tt["M_b_tight"].to_numpy(float)
        if req.observer_differs():  # M_b (20) with the required constants, not the flown
            from quadlog.metrics.observer import bounds_for

            mb, mbt = bounds_for(to, mb, c.alpha, (c.eta_err0_bound, c.eta_dot_bound),
                                 (req.eta_err0_bound, req.eta_dot_bound))
        d = M.observer_summary(to, _need3(tt, "eta_hat"), eta, mb, mbt, eta_src, alpha=c.alpha,
                               assumed={"E0": req.eta_err0_bound, "eta2": req.eta_dot_bound})
        if cut is not None:
            d["up_to_s"] = float(div_d["t_s"])
        est, _where = flown_estimator(log)
        d["e_v_from"] = ("mocap" if source_name == "mocap" else
                         f"the {est} estimate" if est is not None else "an onboard estimate")
        return d

    null_trk = {k: None for k in ("position_rmse_m", "position_max_m", "position_true_rmse_m",
                                  "position_reference", "position_s_ref_m",
                                  "position_rmse_sd_m", "position_max_sd_m",
                                  "position_true_rmse_sd_m",
                                  "attitude_rmse_rad", "attitude_max_rad", "omega_rmse_rad_s",
                                  "settling_time_s", "settling_reference", "settling_s_d_m",
                                  "vision_rmse_m", "detection_rate", "estimate_rmse_m",
                                  "estimate_source", "steady_position_rmse_m",
                                  "steady_window_s", "steady_window_rule", "steady_reference",
                                  "steady_s_ref_m",
                                  "dropouts", "longest_dropout_s")}

    def tracking() -> dict[str, Any]:
        if not n:
            return null_trk
        s_true = _col3(tr, "s_true")
        have_true = s_true is not None and np.isfinite(s_true).any()
        e_p_true = (s_true - cfg.controller.s_d_array) if have_true else None
        from quadlog.metrics.tracking import reachable_reference, reachable_steady_tracking

        # every position figure against the reference the safety layer lets the vehicle
        # reach: the CBF's clamp when |s_d_z| < gamma; for the APF (no closed-form
        # equilibrium) the settled mean; the raw s_d's under their own names (*_sd_m)
        c = cfg.controller
        s_est = _col3(tr, "s")
        kind, ref = reachable_reference(t, s_est, c.s_d_array, c.gamma, bool(c.cbf),
                                        bool(c.apf))
        d = M.tracking_summary(t, _need3(tr, "e_p"), _need3(tr, "e_R"), _need3(tr, "e_Omega"),
                               settle_band_m=rc.settle_band_m, e_p_true=e_p_true,
                               s_est=s_est if have_true else None,
                               s_true=s_true if have_true else None,
                               s=s_est, s_ref=ref, reference=kind)
        if s_est is not None:
            d.update(reachable_steady_tracking(t, s_est, kind, ref, rc.settle_band_m))
        # the estimate's error against truth, named by what the estimate is
        est, _w = flown_estimator(log)
        vision_based = source_name in ("vision", "detections") or (
            source_name == "logged" and est == "vision")
        d["estimate_rmse_m"] = d.get("vision_rmse_m")
        d["estimate_source"] = (source_name if source_name != "logged"
                                else f"logged ({est or 'unknown'} estimator)")
        if not vision_based:
            d["vision_rmse_m"] = None
        if source_name == "vision" and source.frame_stamps_ns:
            ft = (np.asarray(source.frame_stamps_ns, dtype=np.int64) - int(tr["stamp_ns"].iloc[0]))
            d.update(M.detection_stats(ft * 1e-9, np.asarray(source.frame_n_tags)))
        else:
            d.update(detection_rate=None, dropouts=None, longest_dropout_s=None)
        return d

    def feasibility() -> dict[str, Any]:
        from quadlog.metrics.feasibility import hover_authority, wrench_feasibility
        from quadlog.sim.plant import QuadXMixer

        if not n:
            return {}
        mx = QuadXMixer(cfg.vehicle)
        tau_log, tau = _col3(tr, "tau_log"), _col3(tr, "tau")
        if has_cmd and (other_controller(log) is not None or tau_log is None
                        or not np.isfinite(tau_log).any()):
            # normalised setpoints (scaled by assumed [vehicle] scales) or no torque at all:
            # nothing to hold against the motors' attainable set
            return {"of": "the log's commands", "plausible": None,
                    "note": "not judged: the log's commands are another controller's "
                            "normalised setpoints or carry no torque"}
        if has_cmd and tau_log is not None:
            d = wrench_feasibility(t, tr["f_log"].to_numpy(float), tau_log, mx.A, mx.t_max)
            d["of"] = "the log's commands"
        elif tau is not None:
            d = wrench_feasibility(t, tr["f"].to_numpy(float), tau, mx.A, mx.t_max)
            d["of"] = "the replayed commands"
        else:
            return {}
        d["hover_authority_Nm"] = hover_authority(cfg.vehicle.m, cfg.vehicle.g, mx.A, mx.t_max)
        return d

    def divergence() -> dict[str, Any]:
        from quadlog.metrics.feasibility import state_bounds, state_divergence
        from quadlog.sim.plant import QuadXMixer

        fr = tr if full is None else full  # the stack ran over every step: judged on all
        if not len(fr):
            return {}
        mx = QuadXMixer(cfg.vehicle)
        J = cfg.vehicle.J_array
        bounds = state_bounds(cfg.vehicle.m, cfg.vehicle.g, float(np.min(np.diag(J))), mx.A,
                              mx.t_max)
        names = {"V_T_Nm": "V_T", "Omega_d_rad_s": "Omega_d", "dOmega_d_rad_s2": "dOmega_d",
                 "eta_hat_m_s2": "eta_hat"}
        states: dict[str, np.ndarray] = {}
        for k, col in names.items():
            x = _col3(fr, col)
            if x is not None:
                states[k] = x
        return state_divergence(fr["t_s"].to_numpy(dtype=float), states,
                                {k: bounds[k] for k in states})

    div_d = section("divergence", divergence, {})
    # an open-loop replay whose states left their bounds: the figures of the replayed
    # controller (commands, CBF correction, observer) are taken up to the divergence, labelled
    cut = None
    if div_d.get("diverged") and div_d.get("t_s") is not None and n and \
            source_name not in (None, "logged"):
        cut = t < float(div_d["t_s"])
    cmd_d = section("command", commands, null_cmd)
    if cut is not None:
        cmd_d = dict(cmd_d, up_to_s=float(div_d["t_s"]))
    cmd_d = dict(cmd_d, convention=getattr(log, "command_convention", "wrench"),
                 controller=other_controller(log) if has_cmd else None,
                 rates=section("rate setpoint", lambda: rate_setpoints(tr, log, cfg), None))
    at_lim = ([("thrust", cmd_d["thrust"].get("lag_s"))]
              if cmd_d["thrust"].get("lag_at_limit") else [])
    at_lim += [(f"torque {a}", lag) for a, lag, lim in zip(
        "xyz", cmd_d["torque"].get("lag_s") or [None] * 3,
        cmd_d["torque"].get("lag_at_limit") or [False] * 3, strict=True) if lim]
    if at_lim:
        warnings.append(
            "the best command lag of " + ", ".join(f"{n} ({lag:+.3f} s)" for n, lag in at_lim)
            + f" is at the edge of the searched +-{rc.max_lag_s:g} s: the search is clipped "
            "there, the true lag may be larger ([replay] max_lag_s)")
    feas_d = section("feasibility", feasibility, {})
    saf_d = section("safety", safety, null_safety)
    obs_d = section("observer", observer, null_obs)
    trk_d = section("tracking", tracking, null_trk)
    body = {"commands": cmd_d, "safety": saf_d, "observer": obs_d, "tracking": trk_d,
            "state_source": source_name, "feasibility": feas_d, "divergence": div_d}
    if feas_d and feas_d.get("plausible") is False:
        share = 100 * feas_d["far_outside_share"]
        warnings.append(f"implausible for the vehicle config: {share:.3g} % of "
                        f"{feas_d['of']} lie far outside what the mixer can produce with "
                        f"motor thrusts in [0, {feas_d['t_max_N']:g}] N (see verdict "
                        "plausibility)")
    if has_cmd and cmd_d["controller"] is None and source_name != "logged" \
            and not _reproduces_onboard(log, source_name):
        warnings.append(
            f"open-loop replay on {source_name} inputs: the replayed controller's integrators "
            "(RISE V_T (36), the differentiator (28)) integrate the difference between its "
            "attitude reference and the onboard one, so command differences grow with time "
            "(the divergence section says when they leave their physical bounds); "
            "--state-source logged is the exact check of the controller, --resync S a "
            "k-step-ahead comparison")
    body["requirements"] = req.to_dict()
    ver = section("verdict", lambda: M.verdicts(body, gamma=req.gamma_m,
                                                thrust_tol_N=rc.thrust_tol_N,
                                                torque_tol_Nm=rc.torque_tol_Nm,
                                                settle_band_m=rc.settle_band_m,
                                                command_rel_tol=rc.command_rel_tol), {})
    dur = float(t[-1] - t[0]) if n > 1 else 0.0
    rate = (n - 1) / dur if dur > 0 else rate_used
    logd = {"path": str(log_path), "name": log_stem(log_path),
            "format": getattr(log, "format", None),
            "duration_s": getattr(log, "duration_s", None), "size_bytes": _log_size(log_path)}
    start = getattr(log, "start_ns", None)  # the log's first message: quadlog detect's t = 0
    if isinstance(start, int) and not isinstance(start, bool):
        logd["start_ns"] = start
    return Summary(
        log=logd, config=to_dict(cfg), config_hash=config_hash(cfg), state_source=source_name,
        n_steps=n, rate_hz=rate, commands=cmd_d, safety=saf_d, observer=obs_d, tracking=trk_d,
        verdicts=ver, skipped=_skipped_dict(skipped), feasibility=feas_d, divergence=div_d,
        requirements=req.to_dict(),
        warnings=list(dict.fromkeys(warnings)), quadlog_version=__version__,
        created_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))


def _skipped_dict(skipped: collections.Counter) -> dict[str, int]:
    """What was dropped and why: nan_steps, time_jumps and out_of_order always present (the
    latter the sum of the per-stream counts), other causes when they occurred."""
    d = {k: int(v) for k, v in sorted(skipped.items()) if v}
    d["out_of_order"] = sum(v for k, v in d.items() if k.endswith("_out_of_order"))
    for k in ("nan_steps", "time_jumps"):
        d.setdefault(k, 0)
    return dict(sorted(d.items()))
