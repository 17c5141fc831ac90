"""The mocap clock's offset against the onboard clock (the IMU's and the commands'): one fit and
one rule, used by the what-if reconstruction (quadlog.whatif.reconstruct) and by the replay's
figures against mocap (quadlog.replay), so that both agree on time.

A mocap sample stamped s holds p(s - delta) ~ p(s) - v(s) delta. With the IMU's prediction of
the position (:class:`quadlog.estimation.inertial.InertialModel`: p = p0 + v0 t + P - M b_a),
delta joins the least-squares fit of p0, v0 and the accelerometer bias b_a with the regressor
-v (the fitted velocity), iterated to convergence (docs/equations.md, "Mocap clock").

What the fit must not be fooled by: the residual p_mocap - P is not white. The IMU's noise,
integrated twice, is a smooth random curve (spectrum ~ S_a / w^4) that a plain least squares
confuses with -v delta, and the formal standard error of a plain fit, which takes the residual
for white, is then tens of times too small (a 12 s landing read -23, +18.5, +22.5 ms of offset
for three seeds at +-0.7 ms, on stamps without one). So:

* the fit is a generalised least squares: the data and every regressor go through the causal
  2nd-order Butterworth high-pass at the frequency w_c where the two noises' spectra cross,
  (S_a / S_m)^(1/4) (S_a the IMU's world acceleration noise, S_m the mocap position noise, both
  measured from the data): |H|^2 = w^4 / (w^4 + w_c^4) is exactly the inverse of the residual's
  spectrum (S_m + S_a / w^4, up to a constant), so the filtered residual is white;
* what correlation remains is counted: the standard error is scaled by the AR(1) factor
  sqrt((1 + rho) / (1 - rho)) of the filtered residual's lag-one autocorrelation rho;
* the span is cut into SEGMENTS segments of SEGMENT_MIN_S..SEGMENT_MAX_S (any log of 6-21 s
  gets three, a 60 s one ten), each with its own p0, v0, b_a; their inverse-variance mean is
  the fit, and its standard error is scaled up by the segments' Birge ratio (their spread
  against their errors) when that exceeds one.

The rule (:func:`decide`): the fitted offset is removed only when it is significant (beyond
MIN_SIGMAS standard errors and MIN_OFFSET_S), plausible (at most MAX_OFFSET_S and MAX_SHARE of
the log) and lowers the residual of the fit without delta; it is reported either way.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from quadlog.estimation.inertial import InertialModel, Lerp

#: the fitted offset is removed only beyond this many standard errors...
MIN_SIGMAS = 3.0
#: ...and this many seconds (below it the shift is immaterial at the flights' speeds)
MIN_OFFSET_S = 0.002
#: a plausible offset: at most this [s] and this share of the log (a larger one is a fit
#: fooled by something else: two streams on one clock, a pose stream that is an EKF's output)
MAX_OFFSET_S = 0.2
MAX_SHARE = 0.02
#: the segments: the span divided into SEGMENTS, each within [SEGMENT_MIN_S, SEGMENT_MAX_S]
#: (three: with four, a simulated 12 s landing with a 5x noisier IMU read -4.0 +- 1.9 ms on
#: true stamps, the extra p0, v0, b_a eating the information; benchmarks/validate_clock_fit.py)
SEGMENTS = 3
SEGMENT_MIN_S = 2.0
SEGMENT_MAX_S = 6.0
#: mocap samples a segment needs to be fitted
MIN_SAMPLES = 50
#: the whitening high-pass's corner is kept within [WC_MIN_HZ, WC_MAX_SHARE x the mocap rate]
WC_MIN_HZ = 0.05
WC_MAX_SHARE = 0.2
#: the window of the mocap velocity that is delta's regressor [s]
VELOCITY_WINDOW_S = 0.2
#: the AR(1) factor's autocorrelation is capped here (rho -> 1: no information left)
RHO_MAX = 0.98


@dataclass
class ClockFit:
    """A mocap clock fit and the rule's decision (a sample stamped s was taken at
    s - offset_s on the onboard clock)."""

    measured: bool = False
    applied: bool = False
    offset_s: float = 0.0  # the fitted offset, removed or not
    sigma_s: float = 0.0  # its standard error (correlation counted)
    n_segments: int = 0
    segment_s: float = 0.0
    corner_hz: float = 0.0  # the whitening high-pass's corner
    why: str = "not fitted"  # the rule's reason, one clause

    @property
    def removed_s(self) -> float:
        """The offset removed from the mocap stamps (0: none)."""
        return self.offset_s if self.applied else 0.0

    def text(self) -> str:
        """One sentence for a reconstruction's ``sources["mocap_clock"]``."""
        if not self.measured:
            return f"not fitted ({self.why})"
        return (f"{1e3 * self.offset_s:+.2f} ms +- {1e3 * self.sigma_s:.2f} against the IMU's "
                f"clock ({self.n_segments} segments of {self.segment_s:.3g} s, fitted with the "
                f"bias), {'removed' if self.applied else 'not removed'}: {self.why}")


def segment_length(span_s: float) -> float:
    """The length of the fit's segments for a span [s] (SEGMENTS of it, within bounds)."""
    return min(SEGMENT_MAX_S, max(SEGMENT_MIN_S, span_s / SEGMENTS))


def _robust(x: np.ndarray) -> float:
    """1.4826 x the median absolute deviation, pooled over columns."""
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    mad = np.median(np.abs(x - np.median(x, axis=0)), axis=0)
    return float(np.sqrt(np.mean((1.4826 * mad) ** 2)))


def corner_hz(t_imu: np.ndarray, a_world: np.ndarray, t_m: np.ndarray, p_m: np.ndarray
              ) -> float:
    """The whitening corner f_c = (S_a / S_m)^(1/4) / (2 pi) [Hz]: S = sigma^2 h for each white
    noise, sigma_a from the first differences of the IMU's world acceleration (/sqrt 2), sigma_m
    from the second differences of the mocap positions (/sqrt 6; both robust, the flights'
    motion is slow against either rate). Within [WC_MIN_HZ, WC_MAX_SHARE x the mocap rate]."""
    h_i = float(np.median(np.diff(t_imu))) if len(t_imu) > 1 else 0.0
    h_m = float(np.median(np.diff(t_m))) if len(t_m) > 1 else 0.0
    if not (h_i > 0 and h_m > 0) or len(t_m) < 4 or len(t_imu) < 3:
        return WC_MIN_HZ
    s_a = _robust(np.diff(a_world, axis=0)) / math.sqrt(2.0)
    s_m = _robust(np.diff(p_m, n=2, axis=0)) / math.sqrt(6.0)
    hi = WC_MAX_SHARE / h_m
    if not s_m > 0:
        return hi
    if not s_a > 0:
        return WC_MIN_HZ
    wc = ((s_a * s_a * h_i) / (s_m * s_m * h_m)) ** 0.25
    return float(min(hi, max(WC_MIN_HZ, wc / (2.0 * math.pi))))


def mocap_velocity(t: np.ndarray, p: np.ndarray, window_s: float = VELOCITY_WINDOW_S
                   ) -> np.ndarray:
    """(n, 3) the mocap's own velocity at its stamps: Savitzky-Golay (order 2, ``window_s``) on
    a uniform resampling. The regressor of delta: the IMU's integrated velocity would carry the
    integrated IMU noise, whose integral is in the residual itself (a regressor correlated with
    the error biases the fit, by -2 ms at 5x the IMU noise on a 12 s landing)."""
    from scipy.signal import savgol_filter

    h = float(np.median(np.diff(t)))
    n = max(int(math.floor((t[-1] - t[0]) / h + 1e-9)) + 1, 1)
    tg = t[0] + h * np.arange(n)
    pg = np.column_stack([np.interp(tg, t, p[:, i]) for i in range(3)])
    w = max(5, int(round(window_s / h)) | 1)
    if n < w:
        return np.gradient(p, t, axis=0) if len(t) > 1 else np.zeros_like(p)
    vg = savgol_filter(pg, w, 2, deriv=1, delta=h, axis=0, mode="interp")
    return np.column_stack([np.interp(t, tg, vg[:, i]) for i in range(3)])


def _whiten(fc: float, h: float) -> Callable[[np.ndarray], np.ndarray]:
    """The causal 2nd-order Butterworth high-pass at fc on samples h apart (zero initial
    state: the filter is linear, so it may be applied to the data and to each regressor)."""
    from scipy.signal import butter, sosfilt

    sos = butter(2, min(fc, 0.45 / h), btype="highpass", fs=1.0 / h, output="sos")

    def w(x: np.ndarray) -> np.ndarray:
        return np.asarray(sosfilt(sos, x, axis=0))

    return w


@dataclass
class _SegFit:
    delta: float
    sigma: float
    n: int


def fit_offset(model: InertialModel, tv: np.ndarray, p: np.ndarray, *,
               a_world: np.ndarray, t_imu: np.ndarray, log_span_s: float | None = None
               ) -> ClockFit:
    """Fit the mocap clock's offset (module docstring) and apply the rule.

    Args:
        model: the IMU's position prediction on its grid.
        tv, p: the mocap samples' stamps [s, the model's clock] and positions (n, 3).
        a_world, t_imu: the IMU's world acceleration (n_i, 3) and its stamps, for the noise
            levels that set the whitening.
        log_span_s: the log's length for the plausibility share (default: the mocap span).
    """
    G0, G1 = model.span()
    inside = (tv >= G0) & (tv <= G1)
    if int(inside.sum()) < MIN_SAMPLES:
        return ClockFit(why=f"{int(inside.sum())} mocap samples within the IMU's span, fewer "
                            f"than {MIN_SAMPLES}")
    t_in, p_in = tv[inside], p[inside]
    span = float(t_in[-1] - t_in[0])
    h = float(np.median(np.diff(t_in)))
    fc = corner_hz(t_imu, a_world, t_in, p_in)
    white = _whiten(fc, h)
    L_seg = segment_length(span)
    n_seg = max(1, int(round(span / L_seg)))
    cuts = np.linspace(t_in[0], t_in[-1], n_seg + 1)

    v_m = mocap_velocity(tv, p)

    def select(delta: float, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
        tc = tv - delta
        k = (tc >= max(G0, lo)) & (tc <= min(G1, hi))
        return tc[k], p[k]

    def vsel(delta: float, lo: float, hi: float) -> np.ndarray:
        tc = tv - delta
        return v_m[(tc >= max(G0, lo)) & (tc <= min(G1, hi))]

    def solve(tm: np.ndarray, pm: np.ndarray, vreg: np.ndarray | None, L: Lerp | None = None
              ) -> tuple[np.ndarray, float, float, Lerp]:
        """(solution, its delta's standard error (AR(1)-scaled), whitened SSR, L)."""
        A9, Pm, L = model.design(tm, L)
        A = A9 if vreg is None else np.concatenate([A9, -vreg[:, :, None]], axis=2)
        k = A.shape[2]
        Aw = white(A)  # along time, each axis and column
        yw = white(pm - Pm)
        Af, yf = Aw.reshape(-1, k), yw.reshape(-1)
        # the normal equations with the columns scaled to unit norm (10 unknowns, thousands
        # of rows: numpy's SVD least squares took 30 ms a call, 1.5 s of a 60 s log's fit)
        sc = np.linalg.norm(Af, axis=0)
        sc[sc == 0] = 1.0
        As = Af / sc
        N = As.T @ As
        Ni = np.linalg.pinv(N)
        sol = (Ni @ (As.T @ yf)) / sc
        res = (yf - Af @ sol).reshape(-1, 3)
        ssr = float(np.sum(res * res))
        sigma = 0.0
        if vreg is not None:
            s2 = ssr / max(res.size - k, 1)
            cov = Ni / np.outer(sc, sc) * s2
            num = float(np.sum(res[1:] * res[:-1]))
            den = float(np.sum(res * res))
            rho = min(RHO_MAX, max(0.0, num / den)) if den > 0 else 0.0
            sigma = float(math.sqrt(max(cov[k - 1, k - 1], 0.0))
                          * math.sqrt((1.0 + rho) / (1.0 - rho)))
        return np.asarray(sol), sigma, ssr, L

    def seg(lo: float, hi: float) -> _SegFit | None:
        tm, pm = select(0.0, lo, hi)
        if len(tm) < MIN_SAMPLES:
            return None
        sol, _, _, L = solve(tm, pm, None)
        delta, sig = 0.0, 0.0
        for _ in range(6):
            sol, sig, _, L = solve(tm, pm, vsel(delta, lo, hi), L)
            step = float(sol[9])
            delta += step
            if not (math.isfinite(delta) and abs(delta) < max(1.0, span)):
                return None  # a fit that runs away holds no offset
            tm, pm = select(delta, lo, hi)
            if len(tm) < MIN_SAMPLES:
                return None
            L = Lerp(model.G, tm)
            if abs(step) < 1e-7:
                break
        return _SegFit(delta, sig, len(tm))

    fits = [f for f in (seg(cuts[i], cuts[i + 1]) for i in range(n_seg)) if f is not None]
    if not fits:
        return ClockFit(why=f"no segment of {L_seg:.3g} s holds {MIN_SAMPLES} mocap samples "
                            f"({len(t_in)} in {span:.3g} s) with a converging fit",
                        n_segments=0, segment_s=L_seg, corner_hz=fc)
    d = np.array([f.delta for f in fits])
    s = np.array([max(f.sigma, 1e-9) for f in fits])
    w = 1.0 / (s * s)
    delta = float(np.sum(w * d) / np.sum(w))
    sigma = float(1.0 / math.sqrt(float(np.sum(w))))
    if len(fits) >= 3:  # the segments' spread against their errors (Birge ratio)
        chi2 = float(np.sum(w * (d - delta) ** 2)) / (len(fits) - 1)
        sigma *= math.sqrt(max(1.0, chi2))
    fit = ClockFit(measured=True, offset_s=delta, sigma_s=sigma, n_segments=len(fits),
                   segment_s=L_seg, corner_hz=fc)

    def ssr_at(dl: float) -> float:
        tot = 0.0
        for i in range(n_seg):
            tm, pm = select(dl, cuts[i] - dl, cuts[i + 1] - dl)
            if len(tm) >= MIN_SAMPLES:
                tot += solve(tm, pm, None)[2] / len(tm)
        return tot

    decide(fit, log_span_s if log_span_s is not None else span,
           lambda: ssr_at(delta) < ssr_at(0.0))
    return fit


def decide(fit: ClockFit, log_span_s: float, lowers: Callable[[], bool]) -> ClockFit:
    """The rule (module docstring): sets ``fit.applied`` and ``fit.why``. ``lowers``: whether
    removing the offset lowers the residual (evaluated only when the rest holds)."""
    d, sg = abs(fit.offset_s), fit.sigma_s
    limit = min(MAX_OFFSET_S, MAX_SHARE * log_span_s)
    fit.applied = False
    if d <= MIN_SIGMAS * sg or d < MIN_OFFSET_S:
        fit.why = (f"within {MIN_SIGMAS:g} standard errors" if d <= MIN_SIGMAS * sg
                   else f"below {1e3 * MIN_OFFSET_S:g} ms")
    elif d > limit:
        fit.why = (f"implausible: beyond {1e3 * limit:.4g} ms (at most {1e3 * MAX_OFFSET_S:g} "
                   f"ms and {100 * MAX_SHARE:g} % of the {log_span_s:.3g} s log)")
    elif not lowers():
        fit.why = "removing it does not lower the residual"
    else:
        fit.applied = True
        fit.why = (f"significant ({d / sg:.1f} standard errors), plausible and lowering the "
                   "residual")
    return fit
