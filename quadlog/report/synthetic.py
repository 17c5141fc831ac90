"""A synthetic landing (traces + summary) with every column of docs/INTERFACES.md "Traces".

For report demos, tests and the report benchmark only: the signals are smooth closed-form
shapes with the right units, signs and relations (s = p_vehicle - p_target, e_p = s - s_d,
h = s_z^2 - gamma^2, clearance = |s_z| - gamma), not the output of the controller stack.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd


def synthetic_traces(duration_s: float = 60.0, rate_hz: float = 200.0, *, seed: int = 0,
                     commands: bool = True, mocap: bool = True, vision: bool = True,
                     gamma_m: float = 0.7, s_d_z_m: float = -1.0) -> pd.DataFrame:
    """One row per step at ``rate_hz`` for ``duration_s`` seconds.

    ``commands``/``mocap``/``vision`` drop the logged-command (``f_log``, ``tau_log_*``), truth
    (``s_true_*``, ``p_*``, ``eta_f_true_*``, ``e_eta_norm``) and detection (``n_tags``,
    ``vision_stale``, ``input_age_s``, the Kalman health ``kf_*``) columns, like a log
    without those topics.
    """
    rng = np.random.default_rng(seed)
    n = max(int(round(duration_s * rate_hz)), 0)
    t = np.arange(n) / rate_hz
    cols: dict[str, Any] = {"stamp_ns": (1_700_000_000_000_000_000 + (t * 1e9)).astype(np.int64),
                            "t_s": t}
    # target on a slow circle; vehicle descends from 3 m to 1 m above it and dips near gamma
    p_t = np.stack([2.0 * np.cos(0.2 * t), 2.0 * np.sin(0.2 * t), np.zeros(n)], axis=1)
    sz = s_d_z_m - 2.0 * np.exp(-t / 6.0) + 0.25 * np.exp(-((t - 30.0) / 2.0) ** 2)
    s = np.stack([0.4 * np.exp(-t / 5.0) * np.cos(t), -0.3 * np.exp(-t / 5.0), sz], axis=1)
    s_est = s + rng.normal(0.0, 0.01, size=s.shape)
    for i, c in enumerate("xyz"):
        cols[f"s_{c}"] = s_est[:, i]
        cols[f"e_v_{c}"] = np.gradient(s[:, i], t) if n > 1 else np.zeros(n)
        cols[f"Omega_{c}"] = 0.05 * np.sin(0.7 * t + i)
        cols[f"e_p_{c}"] = s_est[:, i] - (s_d_z_m if c == "z" else 0.0)
        cols[f"e_R_{c}"] = 0.02 * np.exp(-t / 4.0) * np.cos(1.3 * t + i) \
            + rng.normal(0.0, 0.001, n)
        cols[f"e_Omega_{c}"] = 0.01 * np.sin(2.0 * t + i)
        cols[f"ebar_{c}"] = 0.01 * np.cos(2.0 * t + i)
        cols[f"V_T_{c}"] = -0.1 * (1 - np.exp(-t)) * np.cos(0.1 * t + i)
        cols[f"Omega_d_{c}"] = 0.05 * np.sin(0.7 * t + i + 0.05)
        cols[f"dOmega_d_{c}"] = 0.035 * np.cos(0.7 * t + i)
        cols[f"eta_hat_{c}"] = 0.5 * np.cos(t + i) * (1 - np.exp(-10 * t))
    for r in range(3):
        for k in range(3):
            eye = 1.0 if r == k else 0.0
            cols[f"R_{r}{k}"] = np.full(n, eye)
            cols[f"R_d_{r}{k}"] = np.full(n, eye)
    g, m = 9.81, 1.5
    U = np.stack([-0.5 * cols["e_p_x"], -0.5 * cols["e_p_y"], -g - 0.8 * cols["e_p_z"]], axis=1)
    active = np.abs(sz) - gamma_m < 0.15
    Uc = U.copy()
    Uc[:, 2] = np.where(active, U[:, 2] - 1.5, U[:, 2])
    f = m * -Uc[:, 2]
    tau = np.stack([0.02 * np.sin(1.1 * t), 0.02 * np.cos(0.9 * t), 0.005 * np.sin(0.3 * t)],
                   axis=1)
    for i, c in enumerate("xyz"):
        cols[f"U_{c}"] = U[:, i]
        cols[f"U_c_{c}"] = Uc[:, i]
        cols[f"tau_{c}"] = tau[:, i]
    cols["f"] = f
    cols["h"] = s_est[:, 2] ** 2 - gamma_m**2
    cols["qp_slack"] = np.where(active, 0.0, np.abs(U[:, 2]) * 0.1)
    cols["cbf_active"] = active
    cols["psi_guard"] = np.zeros(n, dtype=bool)
    cols["qp_iter"] = np.where(active, 3, 0).astype(np.int64)
    cols["qp_status"] = np.where(active, "solved", "inactive")
    alpha, eta2 = 10.0, 5.0
    cols["M_b"] = np.sqrt(4.0**2 * np.exp(-alpha * t) + eta2**2 / alpha**2) + 0.2
    cols["M_b_tight"] = (4.0 - eta2 / alpha) * np.exp(-alpha * t) + eta2 / alpha
    cols["clearance_m"] = np.abs(s_est[:, 2]) - gamma_m
    if commands:
        cols["f_log"] = f + rng.normal(0.0, 0.02, n) + 0.01
        for i, c in enumerate("xyz"):
            cols[f"tau_log_{c}"] = np.roll(tau[:, i], 2) + rng.normal(0.0, 0.001, n)
    if mocap:
        for i, c in enumerate("xyz"):
            cols[f"s_true_{c}"] = s[:, i]
            cols[f"e_v_true_{c}"] = cols[f"e_v_{c}"]
            cols[f"p_target_{c}"] = p_t[:, i]
            cols[f"p_vehicle_{c}"] = p_t[:, i] + s[:, i]
            cols[f"eta_f_true_{c}"] = 0.5 * np.cos(t + i)
            cols[f"eta_f_true_{c}"] = cols[f"eta_f_true_{c}"] + rng.normal(0.0, 0.03, n)
        e = np.sqrt(sum((cols[f"eta_hat_{c}"] - cols[f"eta_f_true_{c}"]) ** 2 for c in "xyz"))
        cols["e_eta_norm"] = e
        cols["clearance_true_m"] = np.abs(s[:, 2]) - gamma_m
    else:
        cols["clearance_true_m"] = np.full(n, np.nan)
    if vision:
        frame = np.floor(t * 20.0)  # 20 Hz camera
        dropout = (t > 40.0) & (t < 41.5)
        n_tags = np.where(dropout, 0, 1).astype(np.int64)
        cols["n_tags"] = n_tags
        last_fix = np.where(dropout, 40.0, frame / 20.0)
        age = t - last_fix
        cols["input_age_s"] = age
        cols["vision_stale"] = age > 0.25
        # the Kalman filter's health: an update at each new frame (NIS ~ chi-square(3)), the
        # position covariance growing between updates and through the dropout
        upd = np.concatenate([[True], np.diff(frame) > 0]) & ~dropout
        y = rng.normal(0.0, 0.01, size=(n, 3))
        for i, a in enumerate("xyz"):
            cols[f"kf_innov_{a}"] = np.where(upd, y[:, i], np.nan)
        cols["kf_nis"] = np.where(upd, (y ** 2).sum(axis=1) / 1e-4, np.nan)
        cols["kf_P_pos"] = 3e-4 + 0.05 * age ** 2
        cols["kf_P_vel"] = 0.02 + 0.5 * age
    return pd.DataFrame(cols)


def synthetic_summary(traces: pd.DataFrame, *, commands: bool = True, mocap: bool = True,
                      gamma_m: float = 0.7) -> dict[str, Any]:
    """A summary.json-shaped dict for ``traces`` (figures computed directly from the columns)."""
    from quadlog import __version__
    from quadlog.config import Config, config_hash, to_dict

    cfg = Config()
    n = len(traces)
    t = traces["t_s"].to_numpy() if n else np.zeros(0)
    dur = float(t[-1] - t[0]) if n > 1 else 0.0

    def rmse(a: np.ndarray) -> float | None:
        return float(np.sqrt(np.nanmean(a**2))) if len(a) else None

    cl = traces["clearance_m"].to_numpy() if n else np.zeros(0)
    summary: dict[str, Any] = {
        "schema": "quadlog.summary/1",
        "quadlog_version": __version__,
        "created_utc": "2026-12-13T01:00:00Z",
        "log": {"path": "/data/flights/synthetic_landing.mcap", "name": "synthetic_landing.mcap",
                "format": "mcap", "duration_s": dur, "size_bytes": 123_456_789},
        "config": to_dict(cfg),
        "config_hash": config_hash(cfg),
        "state_source": "vision",
        "n_steps": n,
        "rate_hz": 200.0,
        "commands": {"present": commands, "n_compared": n if commands else 0,
                     "thrust": {"rmse_N": None, "max_abs_N": None, "bias_N": None, "corr": None,
                                "lag_s": None, "first_divergence_s": None, "rel_rmse": None},
                     "torque": {"rmse_Nm": [None] * 3, "max_abs_Nm": [None] * 3,
                                "bias_Nm": [None] * 3, "corr": [None] * 3, "lag_s": [None] * 3,
                                "first_divergence_s": [None] * 3, "rel_rmse": [None] * 3}},
        "safety": {"min_clearance_m": float(np.nanmin(cl)) if n else None,
                   "min_clearance_time_s": float(t[np.nanargmin(cl)]) if n else None,
                   "min_clearance_true_m": None, "time_below_gamma_s": 0.0,
                   "fraction_below_gamma": 0.0, "time_below_gamma_true_s": None,
                   "violations": [], "cbf_active_fraction":
                       float(np.mean(traces["cbf_active"])) if n else None,
                   "correction_max": 1.5, "correction_mean": 0.2, "qp_slack_min": 0.0,
                   "qp_status_counts": {"solved": 1200, "inactive": n - 1200}, "qp_iter_max": 3},
        "observer": {"eta_f_source": "truth" if mocap else None,
                     "bound_violations": 0 if mocap else None,
                     "max_error_over_bound": 0.42 if mocap else None, "worst_time_s": 0.05,
                     "tight_bound_violations": 3 if mocap else None,
                     "max_error_over_tight_bound": 1.2 if mocap else None, "M_b_final": 0.7},
        "tracking": {"position_rmse_m": rmse(np.sqrt(sum(
            traces[f"e_p_{c}"].to_numpy() ** 2 for c in "xyz"))) if n else None,
            "position_max_m": 2.1, "position_true_rmse_m": 0.4 if mocap else None,
            "attitude_rmse_rad": 0.01, "attitude_max_rad": 0.03, "omega_rmse_rad_s": 0.01,
            "settling_time_s": 21.3, "vision_rmse_m": 0.012 if mocap else None,
            "detection_rate": 0.975, "dropouts": 1, "longest_dropout_s": 1.5},
        "verdicts": {
            "commands_match": {"status": "fail" if commands else "n/a",
                               "detail": "thrust RMSE 0.0224 N (tol 0.05), torque RMSE "
                                         "[0.0125, 0.0112, 0.001] N m (tol 0.01)"
                               if commands else "the log has no commands to compare with"},
            "safety": {"status": "pass", "detail": "minimum clearance on truth 0.250 m"},
            "observer_bound": {"status": "pass" if mocap else "n/a",
                               "detail": "0 steps above M_b" if mocap else
                               "no eta_f reference (needs /sim/eta_f or mocap)"},
            "tracking_converged": {"status": "pass", "detail": "||e_p|| within 0.1 m from "
                                                              "t = 21.30 s to the end"},
            "overall": {"status": "fail" if commands else "pass",
                        "detail": "failed: commands_match" if commands else "no verdict failed"},
        },
        "skipped": {"nan_steps": 0, "time_jumps": 1, "out_of_order": 0},
        "warnings": ["camera_info missing: intrinsics from [camera] config",
                     "1 time jump > 0.1 s at t = 12.3 s: controller reset"],
    }
    if commands and n:
        d = traces["f"].to_numpy() - traces["f_log"].to_numpy()
        th = summary["commands"]["thrust"]
        th.update(rmse_N=rmse(d), max_abs_N=float(np.max(np.abs(d))), bias_N=float(np.mean(d)),
                  corr=0.999, lag_s=0.0, first_divergence_s=None, rel_rmse=0.0015)
        tq = summary["commands"]["torque"]
        dd = [traces[f"tau_{c}"].to_numpy() - traces[f"tau_log_{c}"].to_numpy() for c in "xyz"]
        tq.update(rmse_Nm=[rmse(x) for x in dd], max_abs_Nm=[float(np.max(np.abs(x))) for x in dd],
                  bias_Nm=[float(np.mean(x)) for x in dd], corr=[0.98, 0.98, 0.97],
                  lag_s=[0.01, 0.01, 0.01], first_divergence_s=[0.5, 0.6, None],
                  rel_rmse=[0.3, 0.3, 0.1])
    if mocap and n:
        clt = traces["clearance_true_m"].to_numpy()
        summary["safety"]["min_clearance_true_m"] = float(np.nanmin(clt))
        summary["safety"]["time_below_gamma_true_s"] = 0.0
    return summary
