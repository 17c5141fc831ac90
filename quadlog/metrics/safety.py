"""Safety margins of the collision-avoidance constraint (40) and CBF-QP (43) activity. Pure numpy.

Frames (ERRATA): world z down, s = p - p_t, so a vehicle above the target has s_z < 0. The
constraint (40) is h(s) = (e3^T s)^2 - gamma^2 >= 0; the clearance reported to users is
|s_z| - gamma [m] (negative inside the collision radius).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def h_of_s(s_z: np.ndarray, gamma: float) -> np.ndarray:
    """Barrier (40): h = s_z^2 - gamma^2 [m^2]."""
    s_z = np.asarray(s_z, dtype=float)
    return s_z * s_z - gamma * gamma


def clearance(s_z: np.ndarray, gamma: float) -> np.ndarray:
    """|s_z| - gamma [m]; negative when the constraint (40) is violated."""
    return np.abs(np.asarray(s_z, dtype=float)) - gamma


def step_durations(t_s: np.ndarray) -> np.ndarray:
    """Duration [s] each sample stands for: dt_k = t_{k+1} - t_k, the last reusing the previous
    one (the replay's rule for the integrator period). A single sample stands for 0 s."""
    t_s = np.asarray(t_s, dtype=float)
    if t_s.size < 2:
        return np.zeros(t_s.size)
    dt = np.diff(t_s)
    return np.append(dt, dt[-1])


def violation_intervals(t_s: np.ndarray, clear_m: np.ndarray, source: str = "estimate",
                        valid: np.ndarray | None = None) -> list[dict]:
    """Maximal runs of consecutive samples with clearance < 0.

    Each interval is ``{source, start_s, end_s, min_clearance_m}`` where ``end_s`` is the stamp
    of the first sample back outside (or the last sample's end when the run lasts to the end).
    Non-finite clearances end a run and never start one.
    """
    t_s = np.asarray(t_s, dtype=float)
    c = np.asarray(clear_m, dtype=float)
    bad = np.isfinite(c) & (c < 0)
    if valid is not None:
        bad &= np.asarray(valid, dtype=bool)
    out: list[dict] = []
    if not bad.any():
        return out
    dur = step_durations(t_s)
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)  # exclusive
    for a, b in zip(starts, ends, strict=True):
        end_s = float(t_s[b]) if b < t_s.size else float(t_s[-1] + dur[-1])
        out.append({"source": source, "start_s": float(t_s[a]), "end_s": end_s,
                    "min_clearance_m": float(np.min(c[a:b]))})
    return out


def below_gamma_time(t_s: np.ndarray, clear_m: np.ndarray) -> tuple[float | None, float | None]:
    """(time [s], fraction of the finite-clearance time) spent with clearance < 0.

    ``(None, None)`` when no clearance is finite.
    """
    c = np.asarray(clear_m, dtype=float)
    dur = step_durations(t_s)
    ok = np.isfinite(c)
    if not ok.any():
        return None, None
    total = float(dur[ok].sum())
    below = float(dur[ok & (c < 0)].sum())
    frac = below / total if total > 0 else float(np.mean(c[ok] < 0))
    return below, frac


def min_with_time(t_s: np.ndarray, x: np.ndarray) -> tuple[float | None, float | None]:
    """(min of the finite values, its time [s]); (None, None) when none is finite."""
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    if not ok.any():
        return None, None
    i = int(np.flatnonzero(ok)[np.argmin(x[ok])])
    return float(x[i]), float(np.asarray(t_s, dtype=float)[i])


def cbf_activity(cbf_active: np.ndarray, U: np.ndarray, U_c: np.ndarray, qp_slack: np.ndarray,
                 qp_status: np.ndarray | list, qp_iter: np.ndarray) -> dict:
    """CBF-QP (43) activity: fraction of steps where the constraint changed U, the size of the
    correction ||U_c - U|| [m/s^2] (max, mean over all steps), the smallest slack B - A U_c,
    status counts and the largest iteration count (0 for the closed form)."""
    act = np.asarray(cbf_active, dtype=bool)
    corr = np.linalg.norm(np.asarray(U_c, dtype=float) - np.asarray(U, dtype=float), axis=1)
    corr_ok = corr[np.isfinite(corr)]
    slack = np.asarray(qp_slack, dtype=float)
    slack = slack[np.isfinite(slack)]
    it = np.asarray(qp_iter, dtype=float)
    it = it[np.isfinite(it)]
    import pandas as pd

    # counted by a hash table (a few distinct texts in thousands of rows), keyed by str();
    # missing values (None, nan: rare) one by one, since the table takes them for one
    counts: dict[str, int] = {}
    st = np.asarray(qp_status, dtype=object).reshape(-1)
    na = np.asarray(pd.isna(st), dtype=bool)
    for k, c in pd.Series(st[~na]).value_counts(sort=False).items():
        counts[str(k)] = counts.get(str(k), 0) + int(c)
    for v in st[na]:
        counts[str(v)] = counts.get(str(v), 0) + 1
    return {
        "cbf_active_fraction": float(act.mean()) if act.size else None,
        "correction_max": float(corr_ok.max()) if corr_ok.size else None,
        "correction_mean": float(corr_ok.mean()) if corr_ok.size else None,
        "qp_slack_min": float(slack.min()) if slack.size else None,
        "qp_status_counts": dict(sorted(counts.items())),
        "qp_iter_max": int(it.max()) if it.size else None,
    }


def safety_summary(t_s: np.ndarray, s_z: np.ndarray, gamma: float,
                   s_z_true: np.ndarray | None = None) -> dict:
    """The clearance part of summary.json ``safety`` (on the estimate, and on truth if given)."""
    c = clearance(s_z, gamma)
    mn, mn_t = min_with_time(t_s, c)
    below, frac = below_gamma_time(t_s, c)
    out: dict[str, Any] = {"min_clearance_m": mn, "min_clearance_time_s": mn_t,
           "min_clearance_true_m": None,
           "time_below_gamma_s": below, "fraction_below_gamma": frac,
           "time_below_gamma_true_s": None,
           "violations": violation_intervals(t_s, c, "estimate")}
    if s_z_true is not None and np.isfinite(np.asarray(s_z_true, dtype=float)).any():
        ct = clearance(s_z_true, gamma)
        out["min_clearance_true_m"] = min_with_time(t_s, ct)[0]
        out["time_below_gamma_true_s"] = below_gamma_time(t_s, ct)[0]
        out["violations"] += violation_intervals(t_s, ct, "truth")
    for k in ("min_clearance_m", "time_below_gamma_s"):
        if out[k] is not None and not math.isfinite(out[k]):
            out[k] = None
    return out
