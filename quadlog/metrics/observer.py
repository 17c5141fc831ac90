"""Observer figures: reconstruction of eta_f from truth or mocap and the EEQ bounds (12), (20).

Pure numpy. The visual dynamics (7) give e_v' = -(f/m) R e3 + g e3 + eta_f, so with the logged
(applied) thrust f and attitude R,

    eta_f = de_v/dt - U_applied - g e3,   U_applied = -(f/m) R e3.

de_v/dt is a noisy derivative, so both terms are low-passed by the same centred window
(a local-linear fit for the derivative, a moving mean for U_applied): the reconstruction is then
eta_f averaged over the window, which is what can be compared with eta_hat. The window is
centred (non-causal): this is post-flight analysis, and a causal filter would add a lag that
shows up as spurious observer error.
"""

from __future__ import annotations

import numpy as np


def _windows(t_s: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    # a little slack so that uniform stamps get symmetric windows despite round-off (an
    # asymmetric window biases the slope by x'' times the asymmetry)
    half = 0.5 * window_s * (1 + 1e-9) + 1e-12
    lo = np.searchsorted(t_s, t_s - half, side="left")
    hi = np.searchsorted(t_s, t_s + half, side="right")
    return lo, hi


def _csum(x: np.ndarray) -> np.ndarray:
    return np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)], axis=0)


def moving_mean(t_s: np.ndarray, x: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving mean of ``x`` (N,) or (N, k) over +-window_s/2 around each stamp [s]."""
    t_s = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    lo, hi = _windows(t_s, window_s)
    c = _csum(x)
    n = (hi - lo).astype(float)
    if x.ndim > 1:
        n = n[:, None]
    return (c[hi] - c[lo]) / n


def filtered_derivative(t_s: np.ndarray, x: np.ndarray, window_s: float) -> np.ndarray:
    """Slope of a least-squares line through the samples within +-window_s/2 of each stamp.

    Works on non-uniform stamps [s]; ``x`` is (N,) or (N, k); the result has x's units per
    second. Windows holding fewer than two distinct stamps give NaN. Exact for signals linear in
    t; for a smooth signal the bias is O(window^2 x''') and white noise of std sigma at rate r
    leaves about sigma * sqrt(12 / (r * window^3)).
    """
    t_s = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    lo, hi = _windows(t_s, window_s)
    tc = t_s - (t_s.mean() if t_s.size else 0.0)  # centre t to limit cancellation in S_tt
    xx = x if x.ndim > 1 else x[:, None]
    St, Stt = _csum(tc), _csum(tc * tc)
    Sx, Stx = _csum(xx), _csum(tc[:, None] * xx)
    n = (hi - lo).astype(float)
    st = St[hi] - St[lo]
    stt = Stt[hi] - Stt[lo]
    den = stt - st * st / np.maximum(n, 1.0)
    num = (Stx[hi] - Stx[lo]) - st[:, None] * (Sx[hi] - Sx[lo]) / np.maximum(n, 1.0)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where((n >= 2)[:, None] & (den > 1e-18)[:, None], num / den[:, None], np.nan)
    return d if x.ndim > 1 else d[:, 0]


def U_applied(f_N: np.ndarray, R: np.ndarray, m: float) -> np.ndarray:
    """U_applied = -(f/m) R e3 [m/s^2] (the bracket of (7)): thrust (N,), attitude (N, 3, 3)."""
    f_N = np.asarray(f_N, dtype=float)
    return -(f_N / m)[:, None] * np.asarray(R, dtype=float)[:, :, 2]


def truncated_windows(t_s: np.ndarray, window_s: float) -> np.ndarray:
    """True where the centred window runs off the series (within half a window of its first
    or last stamp): there the window is one-sided and the local-linear slope is biased by
    about x'' window / 4 (0.81 m/s^2 on eta_f in the first and last 0.5 s of a flight)."""
    t = np.asarray(t_s, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=bool)
    half = 0.5 * window_s * (1 - 1e-9)
    return (t - t[0] < half) | (t[-1] - t < half)


def reconstruct_eta_f(t_s: np.ndarray, e_v: np.ndarray, f_N: np.ndarray, R: np.ndarray,
                      m: float, g: float, window_s: float, *,
                      drop_edges: bool = True) -> np.ndarray:
    """eta_f [m/s^2] (N, 3) from the relative velocity e_v (world, m/s), the applied thrust f [N]
    and attitude R (body->world) via (7), both terms filtered by the same centred window.

    ``drop_edges``: rows whose window runs off the given series (:func:`truncated_windows`)
    are NaN (left out of the bound figures), not a one-sided, biased estimate. Pass the whole
    flight (or a block with half a window of context, as the replay's sink does)."""
    dv = filtered_derivative(t_s, e_v, window_s)
    Ua = moving_mean(t_s, U_applied(f_N, R, m), window_s)
    out = dv - Ua
    out[:, 2] -= g
    if drop_edges:
        out[truncated_windows(t_s, window_s)] = np.nan
    return out


def measured_constants(t_s: np.ndarray, eta_f: np.ndarray, eta_hat: np.ndarray) -> dict:
    """The constants of (20) measured on a reference eta_f: E0 = ||eta_f(0) - eta_hat(0)||
    [m/s^2] at the first finite sample and eta2 = max ||d eta_f / dt|| [m/s^3] (finite
    differences between consecutive finite samples). None when fewer than two are finite."""
    t = np.asarray(t_s, dtype=float)
    ef = np.asarray(eta_f, dtype=float).reshape(-1, 3)
    eh = np.asarray(eta_hat, dtype=float).reshape(-1, 3)
    ok = np.all(np.isfinite(ef), axis=1) & np.all(np.isfinite(eh), axis=1) & np.isfinite(t)
    if ok.sum() < 2:
        return {"E0": None, "eta2": None}
    i0 = int(np.flatnonzero(ok)[0])
    tt, e = t[ok], ef[ok]
    dt = np.diff(tt)
    good = dt > 0
    rates = np.linalg.norm(np.diff(e, axis=0)[good], axis=1) / dt[good]
    return {"E0": float(np.linalg.norm(ef[i0] - eh[i0])),
            "eta2": float(rates.max()) if rates.size else None}


def bounds_with(t_s: np.ndarray, alpha: float, eta2: float, E0: float) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """(M_b (20), ERRATA's tight bound) [m/s^2] at t_s [s since the observer started] with the
    constants eta2, E0 (the same formulas the controller uses, quadlog.controllers.observer)."""
    from quadlog.metrics._bounds import bounds

    t = np.asarray(t_s, dtype=float) - float(np.asarray(t_s, dtype=float)[0]) if len(t_s) else \
        np.zeros(0)
    # one compiled loop over the column (a Python call per step was 0.17 s of a 60 s replay's
    # summary under the profiler)
    return bounds(np.ascontiguousarray(t), float(alpha), float(eta2), float(E0))


def bounds_for(t_s: np.ndarray, M_b: np.ndarray, alpha: float, flown: tuple[float, float],
               judged: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(M_b (20), the tight bound) [m/s^2] with the judged constants ``(E0, eta2)`` at the steps
    where the flown controller's bound was ``M_b`` with its constants ``flown``.

    (20) is M_b^2 = E0^2 x + (eta2/alpha)^2 (1 - x) with x = exp(-alpha (t - t_reset)); x is
    recovered from the flown M_b, so the observer's resets (time jumps) are kept. When the flown
    constants make M_b constant (E0 = eta2/alpha) x is unknown: the time since the first step
    is used. Equal constants return the flown bound itself (and its tight one recomputed)."""
    t = np.asarray(t_s, dtype=float)
    mb = np.asarray(M_b, dtype=float)
    E0f, e2f = (float(x) for x in flown)
    E0, e2 = (float(x) for x in judged)
    ssf = (e2f / alpha) ** 2
    den = E0f * E0f - ssf
    if abs(den) > 1e-12 * max(1.0, E0f * E0f) and mb.size == t.size:
        with np.errstate(invalid="ignore"):
            x = np.clip((mb * mb - ssf) / den, 0.0, 1.0)
    else:
        tt = t - t[0] if t.size else t
        x = np.exp(-alpha * tt)
    ss = (e2 / alpha) ** 2
    paper = np.sqrt(E0 * E0 * x + ss * (1.0 - x))
    tight = E0 * x + (e2 / alpha) * (1.0 - x)
    if (E0, e2) == (E0f, e2f) and mb.size == t.size:
        paper = mb
    return paper, tight


def bound_stats(t_s: np.ndarray, err: np.ndarray, bound: np.ndarray) -> dict:
    """Violations of ``err <= bound``: count, worst ratio err/bound and its time [s].

    Steps with a non-finite error or bound are ignored; a zero bound counts as a violation when
    the error is positive (ratio inf -> reported as None with the count still telling).
    """
    t_s = np.asarray(t_s, dtype=float)
    err = np.asarray(err, dtype=float)
    bound = np.asarray(bound, dtype=float)
    ok = np.isfinite(err) & np.isfinite(bound)
    if not ok.any():
        return {"violations": None, "max_ratio": None, "worst_time_s": None}
    e, b, t = err[ok], bound[ok], t_s[ok]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(b > 0, e / b, np.where(e > 0, np.inf, 0.0))
    i = int(np.argmax(ratio))
    r = float(ratio[i])
    return {"violations": int(np.sum(e > b)), "max_ratio": r if np.isfinite(r) else None,
            "worst_time_s": float(t[i])}


def observer_summary(t_s: np.ndarray, eta_hat: np.ndarray, eta_f: np.ndarray | None,
                     M_b: np.ndarray, M_b_tight: np.ndarray, eta_f_source: str | None, *,
                     alpha: float | None = None, assumed: dict | None = None) -> dict:
    """summary.json ``observer``: ||eta_hat - eta_f|| against M_b (20) and the ERRATA bound.

    With ``alpha`` and ``assumed`` ({"E0", "eta2"}: the config's eta_err0_bound and
    eta_dot_bound) and an eta_f from the simulator's truth, the constants are also measured
    (:func:`measured_constants`) and the bounds recomputed with them (``measured`` section).
    From mocap eta2 would be a third derivative of position: reported as n/a."""
    M_b = np.asarray(M_b, dtype=float)
    fin = M_b[np.isfinite(M_b)]
    out: dict = {"eta_f_source": None, "bound_violations": None, "max_error_over_bound": None,
                 "worst_time_s": None, "tight_bound_violations": None,
                 "max_error_over_tight_bound": None,
                 "M_b_final": float(fin[-1]) if fin.size else None,
                 "assumed_constants": dict(assumed) if assumed else None,
                 "measured_constants": None}
    if eta_f is None:
        return out
    e = np.linalg.norm(np.asarray(eta_hat, dtype=float) - np.asarray(eta_f, dtype=float), axis=1)
    a = bound_stats(t_s, e, M_b)
    b = bound_stats(t_s, e, M_b_tight)
    out.update(eta_f_source=eta_f_source, bound_violations=a["violations"],
               max_error_over_bound=a["max_ratio"], worst_time_s=a["worst_time_s"],
               tight_bound_violations=b["violations"], max_error_over_tight_bound=b["max_ratio"],
               n_compared=int(np.sum(np.isfinite(e))))
    if alpha is not None and assumed is not None:
        if eta_f_source == "truth":
            mc = measured_constants(t_s, eta_f, eta_hat)
            meas: dict = {**mc, "source": "truth (the simulator's eta_f)"}
            if mc["E0"] is not None and mc["eta2"] is not None:
                mb, mbt = bounds_with(t_s, alpha, mc["eta2"], mc["E0"])
                a2, b2 = bound_stats(t_s, e, mb), bound_stats(t_s, e, mbt)
                meas.update(bound_violations=a2["violations"],
                            max_error_over_bound=a2["max_ratio"],
                            tight_bound_violations=b2["violations"],
                            max_error_over_tight_bound=b2["max_ratio"])
            out["measured_constants"] = meas
        else:
            out["measured_constants"] = {
                "E0": None, "eta2": None, "source": f"n/a: from {eta_f_source}, eta2 is a "
                "third derivative of position (mocap noise over a 0.2 s window leaves it "
                "uncertain by more than its size)"}
    return out
