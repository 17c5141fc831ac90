"""Tracking figures: position, attitude and rate errors (RMSE, max, settling time), vision error
(estimated vs mocap s) and the detection timeline. Pure numpy."""

from __future__ import annotations

import math

import numpy as np


def norm_rows(x: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of (N, 3)."""
    return np.linalg.norm(np.asarray(x, dtype=float).reshape(-1, 3), axis=1)


def rms(x: np.ndarray) -> float | None:
    """RMS of the finite entries of a 1-D array; None when there are none."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return math.sqrt(float(np.mean(x * x))) if x.size else None


def maxf(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else None


def settling_time(t_s: np.ndarray, err: np.ndarray, band: float) -> float | None:
    """First time [s, relative to t_s[0]] after which ``err`` stays within ``band`` to the end.

    0 when it is inside from the start; None when the last finite sample is outside (never
    settled). Non-finite samples are ignored.
    """
    t_s = np.asarray(t_s, dtype=float)
    err = np.asarray(err, dtype=float)
    ok = np.isfinite(err)
    if not ok.any():
        return None
    t, e = t_s[ok], err[ok]
    outside = np.flatnonzero(e > band)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == e.size - 1:
        return None
    return float(t[last + 1] - t_s[0])


def detection_stats(frame_t_s: np.ndarray, n_tags: np.ndarray) -> dict:
    """Per-frame detection rate, number of dropouts (maximal runs of frames without a tag) and
    the longest dropout [s], measured from the last frame with a tag before the run to the first
    one after it (to the last frame when the run lasts to the end)."""
    t = np.asarray(frame_t_s, dtype=float)
    n = np.asarray(n_tags)
    if t.size == 0:
        return {"detection_rate": None, "dropouts": None, "longest_dropout_s": None}
    miss = n <= 0
    edges = np.diff(np.concatenate([[0], miss.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    longest = 0.0
    for a, b in zip(starts, ends, strict=True):
        t0 = t[a - 1] if a > 0 else t[a]
        t1 = t[b] if b < t.size else t[-1]
        longest = max(longest, float(t1 - t0))
    return {"detection_rate": float(np.mean(~miss)), "dropouts": int(starts.size),
            "longest_dropout_s": longest}


def feasible_reference(s_d: np.ndarray, gamma: float, cbf: bool) -> tuple[np.ndarray, bool]:
    """The reference the CBF lets the vehicle reach: ``(s_d_feasible (3,) [m], clamped)``.

    With the CBF on, the safe set is |s_z| >= gamma (h = s_z^2 - gamma^2 >= 0): a reference
    with |s_d_z| < gamma cannot be reached, the QP holds the vehicle at |s_z| = gamma. Its
    feasible counterpart is s_d with z clamped to magnitude gamma, the sign kept (s_d_z = 0
    counts as above the target: -gamma, z down). Otherwise s_d itself (clamped = False).
    """
    sd = np.asarray(s_d, dtype=float).reshape(3).copy()
    if not cbf or abs(sd[2]) >= gamma:
        return sd, False
    sd[2] = math.copysign(gamma, sd[2]) if sd[2] != 0.0 else -gamma
    return sd, True


def settled_mean(t_s: np.ndarray, s: np.ndarray,
                 tail_share: float | None = None) -> np.ndarray | None:
    """The mean of s (N, 3) over the last ``tail_share`` (default STEADY_TAIL_SHARE) of the run's
    finite samples: where a layer without a closed-form equilibrium (the APF) settles."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    x = np.asarray(s, dtype=float).reshape(-1, 3)
    ok = np.all(np.isfinite(x), axis=1) & np.isfinite(t)
    if ok.sum() < 2:
        return None
    t0, t1 = float(t[ok][0]), float(t[ok][-1])
    share = STEADY_TAIL_SHARE if tail_share is None else tail_share
    return np.asarray(np.mean(x[ok & (t >= t1 - share * (t1 - t0))], axis=0))


def reachable_reference(t_s: np.ndarray, s: np.ndarray | None, s_d: np.ndarray, gamma: float,
                        cbf: bool, apf: bool) -> tuple[str, np.ndarray]:
    """The reference the safety layer lets the vehicle reach, the one every tracking figure is
    measured against: ``("cbf_feasible", s_d')`` when the CBF holds |s_z| >= gamma above a
    |s_d_z| < gamma (:func:`feasible_reference`); ``("settled_mean", mean)`` for the APF, whose
    equilibrium has no closed form (:func:`settled_mean` of ``s``); else ``("s_d", s_d)``."""
    if apf and s is not None:
        m = settled_mean(t_s, s)
        if m is not None:
            return "settled_mean", m
    sd_f, clamped = feasible_reference(s_d, gamma, cbf and not apf)
    return ("cbf_feasible" if clamped else "s_d"), sd_f


#: what each reference kind is called in texts
REFERENCE_NAMES = {"s_d": "s_d", "cbf_feasible": "the CBF-feasible s_d'",
                   "settled_mean": "the APF's settled mean"}


def tracking_summary(t_s: np.ndarray, e_p: np.ndarray, e_R: np.ndarray, e_Omega: np.ndarray, *,
                     settle_band_m: float, e_p_true: np.ndarray | None = None,
                     s_est: np.ndarray | None = None, s_true: np.ndarray | None = None,
                     s: np.ndarray | None = None, s_ref: np.ndarray | None = None,
                     reference: str = "s_d") -> dict:
    """summary.json ``tracking`` without the detection figures. Errors are vector norms:
    ||e_p|| [m] (21), ||e_R|| [rad] (29), ||e_Omega|| [rad/s] (30).

    Position figures (whole-run RMSE and max, on the estimate and on truth, and the settling
    time) are against the reachable reference: ``s`` (N, 3) minus ``s_ref`` (3,), of kind
    ``reference`` (:func:`reachable_reference`; "s_d": ||e_p|| itself). The figures against
    the raw s_d keep their own names, ``position_rmse_sd_m``, ``position_max_sd_m``,
    ``position_true_rmse_sd_m`` ("against s_d", unreachable under the CBF)."""
    ep_sd = norm_rows(e_p)
    ep, ref_v = ep_sd, None
    true_sd = norm_rows(e_p_true) if e_p_true is not None else None
    true_ref = true_sd
    if reference != "s_d" and s is not None and s_ref is not None:
        ref_v = np.asarray(s_ref, dtype=float).reshape(3)
        ep = norm_rows(np.asarray(s, dtype=float) - ref_v)
        if s_true is not None:
            true_ref = norm_rows(np.asarray(s_true, dtype=float) - ref_v)
    else:
        reference = "s_d"
    out = {
        "position_rmse_m": rms(ep),
        "position_max_m": maxf(ep),
        "position_true_rmse_m": rms(true_ref) if true_ref is not None else None,
        "position_reference": reference,
        "position_s_ref_m": None if ref_v is None else ref_v.tolist(),
        "position_rmse_sd_m": rms(ep_sd),
        "position_max_sd_m": maxf(ep_sd),
        "position_true_rmse_sd_m": rms(true_sd) if true_sd is not None else None,
        "attitude_rmse_rad": rms(norm_rows(e_R)),
        "attitude_max_rad": maxf(norm_rows(e_R)),
        "omega_rmse_rad_s": rms(norm_rows(e_Omega)),
        "settling_time_s": settling_time(t_s, ep, settle_band_m),
        "settling_reference": reference,
        "settling_s_d_m": None if ref_v is None else ref_v.tolist(),
        "vision_rmse_m": None,
    }
    if s_est is not None and s_true is not None:
        out["vision_rmse_m"] = rms(norm_rows(np.asarray(s_est) - np.asarray(s_true)))
    return out


#: without a settled interval, the steady figures cover this last share of the run
STEADY_TAIL_SHARE = 0.25


def steady_tracking(t_s: np.ndarray, s: np.ndarray, s_ref: np.ndarray | None,
                    band_m: float, *, tail_share: float = STEADY_TAIL_SHARE) -> dict:
    """Steady-state tracking after settling, against a reachable reference.

    Args:
        t_s: (N,) [s]; s: (N, 3) relative position [m] (paper frames, z down).
        s_ref: (3,) the reference the vehicle can reach (:func:`feasible_reference` for the
            CBF, s_d without a safety layer), or None: no closed form (the APF's equilibrium),
            then the mean of s over the last ``tail_share`` of the run is the reference.
        band_m: settling band on ||s - s_ref|| [m].

    Returns ``steady_position_rmse_m`` (RMS of ||s - s_ref|| over the steady window),
    ``steady_window_s`` ([start, end], from the first time t_s[0] + settling time, else the last
    ``tail_share`` of the run), ``steady_window_rule`` ("after settling" | "last 25 % (not
    settled)"), ``settling_time_s`` (relative to t_s[0], None when never settled),
    ``steady_reference`` ("given" | "settled_mean") and ``steady_s_ref_m`` (3,)."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    x = np.asarray(s, dtype=float).reshape(-1, 3)
    out: dict = {"steady_position_rmse_m": None, "steady_window_s": None,
                 "steady_window_rule": None, "settling_time_s": None,
                 "steady_reference": None, "steady_s_ref_m": None}
    ok = np.all(np.isfinite(x), axis=1) & np.isfinite(t)
    if ok.sum() < 2:
        return out
    t0, t1 = float(t[ok][0]), float(t[ok][-1])
    tail = ok & (t >= t1 - tail_share * (t1 - t0))
    if s_ref is None:
        ref = np.mean(x[tail], axis=0)
        kind = "settled_mean"
    else:
        ref = np.asarray(s_ref, dtype=float).reshape(3)
        kind = "given"
    err = norm_rows(x - ref)
    err[~ok] = np.nan
    ts = settling_time(t, err, band_m)
    if ts is not None:
        start, rule = float(t[0]) + ts, "after settling"
    else:
        start, rule = float(t[tail][0]), f"last {100 * tail_share:g} % (not settled)"
    win = ok & (t >= start)
    out.update(steady_position_rmse_m=rms(err[win]), steady_window_s=[start, t1],
               steady_window_rule=rule, settling_time_s=ts, steady_reference=kind,
               steady_s_ref_m=ref.tolist())
    return out


def reachable_steady_tracking(t_s: np.ndarray, s: np.ndarray, reference: str,
                              s_ref: np.ndarray, band_m: float) -> dict:
    """:func:`steady_tracking` against the reachable reference of :func:`reachable_reference`
    (``reference`` its kind, ``s_ref`` its value), as summary.json's ``tracking`` section
    reports it (the replay and the what-if alike). Returns the steady keys to update the
    section with (tracking_summary's settling time, on the same reference, stands)."""
    st = steady_tracking(t_s, s, s_ref, band_m)
    out = {k: v for k, v in st.items() if k != "settling_time_s"}
    if reference == "settled_mean":
        out["steady_reference"] = "settled_mean"
    return out
