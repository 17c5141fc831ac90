"""The what-if reconstruction's filters (docs/equations.md, "What-if reconstruction"): the
uniform resampling, the zero-phase Butterworth low-pass with its odd-extension padding and
noise gains, and the Savitzky-Golay smoothing differentiator of mocap tracks. Pure numpy /
scipy."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.errors import QuadlogError


def uniform(t: np.ndarray, x: np.ndarray, h: float | None = None
             ) -> tuple[np.ndarray, np.ndarray, float]:
    """Linear resampling of samples (t (M,) increasing, x (M, k)) on a uniform grid of step h
    (default: the median sample spacing). Returns (grid, values, h)."""
    if h is None:
        d = np.diff(t)
        d = d[d > 0]
        h = float(np.median(d)) if d.size else 1.0
    n = max(int(math.floor((t[-1] - t[0]) / h + 1e-9)) + 1, 1)
    tg = t[0] + h * np.arange(n)
    xg = np.column_stack([np.interp(tg, t, x[:, i]) for i in range(x.shape[1])])
    return tg, xg, h


def butter(bandwidth_hz: float, h: float) -> tuple[Any, float]:
    from scipy.signal import butter

    fs = 1.0 / h
    b = min(float(bandwidth_hz), 0.45 * fs)
    return butter(2, b, fs=fs, output="sos"), b


def filt(sos: Any, x: np.ndarray, pad: int, fit: int | None = None) -> np.ndarray:
    """Forward-backward filtering with an odd extension of ``pad`` samples at each end about
    the end value of a least-squares line through the ``fit`` end samples (default pad/3).
    The odd extension continues a linear trend, so the filter's start-up transient dies in the
    padding; taking the line's end value rather than the last sample keeps that sample's noise
    from being doubled into the extension."""
    from scipy.signal import sosfiltfilt

    n = x.shape[0]
    if n < 2:
        return x.copy()
    p = min(n - 1, pad)
    m = max(2, min(n, fit if fit is not None else max(p // 3, 2)))
    k = np.arange(m, dtype=float)

    def end_value(seg: np.ndarray) -> np.ndarray:  # the line's value at seg[0]
        A = np.column_stack([np.ones(m), k])
        coef, *_ = np.linalg.lstsq(A, seg, rcond=None)
        return np.asarray(coef[0])

    a0 = end_value(x[:m])
    a1 = end_value(x[::-1][:m])
    left = 2.0 * a0 - x[p:0:-1]
    right = 2.0 * a1 - x[-2:-p - 2:-1]
    xe = np.concatenate([left, x, right], axis=0)
    y = sosfiltfilt(sos, xe, axis=0, padtype=None)
    return np.asarray(y[p:p + n])


def padlen(bandwidth_hz: float, h: float) -> int:
    """The extension of :func:`filt`: 3/B seconds in samples (many time constants of the
    filter, whose impulse response has decayed within ~1/B)."""
    return int(math.ceil(3.0 / (bandwidth_hz * h)))


def noise_gain(sos: Any, h: float, bandwidth_hz: float, derivative: bool = False) -> float:
    """sqrt(sum h_k^2) of the forward-backward filter: the std of its output for unit white
    input noise; ``derivative``: of the time derivative of its output (np.gradient) [1/s]."""
    n = int(max(40.0 / (bandwidth_hz * h), 64))
    d = np.zeros((2 * n + 1, 1))
    d[n, 0] = 1.0
    y = filt(sos, d, padlen(bandwidth_hz, h))
    if derivative:
        y = np.gradient(y, h, axis=0)
    return float(np.sqrt(np.sum(y * y)))


def lowpass(t_s: np.ndarray, x: np.ndarray, bandwidth_hz: float,
            t_out: np.ndarray | None = None, h: float | None = None) -> np.ndarray:
    """The reconstruction's low-pass: samples (t_s (M,), x (M, k)) resampled linearly on a
    uniform grid (step h, default the median spacing), filtered by a 2nd-order Butterworth at
    ``bandwidth_hz`` forward and backward (zero phase, -6 dB at bandwidth_hz), and interpolated
    at ``t_out`` (default t_s). The definition of "low-passed" for d_f and d_tau, and for the
    truth they are tested against."""
    t_s = np.asarray(t_s, dtype=float)
    x2 = np.asarray(x, dtype=float).reshape(len(t_s), -1)
    tg, xg, hh = uniform(t_s, x2, h)
    sos, b_used = butter(bandwidth_hz, hh)
    yg = filt(sos, xg, padlen(b_used, hh))
    tq = t_s if t_out is None else np.asarray(t_out, dtype=float)
    out = np.column_stack([np.interp(tq, tg, yg[:, i]) for i in range(yg.shape[1])])
    return out.reshape((len(tq),) + np.asarray(x).shape[1:])


@dataclass
class Smooth:
    """Savitzky-Golay position, velocity, acceleration of a mocap track on a uniform grid."""

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    sigma_p: float  # estimated mocap position noise [m]
    noise: tuple[float, float, float]  # std of the smoothed p, v, a [m, m/s, m/s^2]
    edge_noise: tuple[float, float, float]  # the same at the first and last samples
    short: str = ""  # set when the track was shorter than the window (then shortened)

    def at(self, tq: np.ndarray, which: str) -> np.ndarray:
        """``which`` ("p", "v", "a") at tq; beyond the track the position continues with the
        end velocity, velocity and acceleration are held."""
        x = getattr(self, which)
        out = np.column_stack([np.interp(tq, self.t, x[:, i]) for i in range(3)])
        if which == "p":
            out += beyond(tq, self.t, self.v)
        return out


def beyond(tq: np.ndarray, t: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """(M, 3) the linear continuation dx(end) (tq - end) for tq outside [t_0, t_-1], else 0."""
    out = np.zeros((len(tq), 3))
    lo, hi = tq < t[0], tq > t[-1]
    out[lo] = dx[0] * (tq[lo] - t[0])[:, None]
    out[hi] = dx[-1] * (tq[hi] - t[-1])[:, None]
    return out


def savgol(t: np.ndarray, p: np.ndarray, window_s: float, polyorder: int,
            what: str) -> Smooth:
    from scipy.signal import savgol_coeffs, savgol_filter

    tg, pg, h = uniform(t, p)
    n = int(round(window_s / h)) | 1
    n = max(n, (polyorder + 1) | 1 if (polyorder + 1) % 2 else polyorder + 2)
    short = ""
    if len(tg) < n:
        n_min = polyorder + 2 if polyorder % 2 else polyorder + 1
        if len(tg) < n_min:
            raise QuadlogError(f"{what}: {len(tg)} samples over {tg[-1] - tg[0]:.3g} s, fewer "
                               f"than a Savitzky-Golay fit of order {polyorder} needs")
        n_new = len(tg) if len(tg) % 2 else len(tg) - 1
        short = (f"{what}: {len(tg)} samples, fewer than one Savitzky-Golay window "
                 f"({window_s:g} s = {n} samples at {1 / h:.4g} Hz): the window was shortened "
                 f"to {n_new} samples (noisier)")
        n = n_new
    sp = savgol_filter(pg, n, polyorder, deriv=0, delta=h, axis=0, mode="interp")
    sv = savgol_filter(pg, n, polyorder, deriv=1, delta=h, axis=0, mode="interp")
    sa = savgol_filter(pg, n, polyorder, deriv=2, delta=h, axis=0, mode="interp")
    c0 = savgol_coeffs(n, polyorder, deriv=0)
    c1 = savgol_coeffs(n, polyorder, deriv=1, delta=h)
    c2 = savgol_coeffs(n, polyorder, deriv=2, delta=h)
    # residual (I - S) n of a projection: var = sigma^2 (1 - c0[mid]); interior samples only
    k = n // 2
    r = (pg - sp)[k:len(pg) - k] if len(pg) > 2 * k + 2 else pg - sp
    sig = float(np.sqrt(np.mean(r * r)) / math.sqrt(max(1.0 - c0[k], 1e-6)))
    noise = (sig * float(np.linalg.norm(c0)), sig * float(np.linalg.norm(c1)),
             sig * float(np.linalg.norm(c2)))
    edge = tuple(sig * float(np.linalg.norm(savgol_coeffs(n, polyorder, deriv=d, delta=h,
                                                          pos=0)))
                 for d in (0, 1, 2))
    return Smooth(tg, sp, sv, sa, sig, noise, (edge[0], edge[1], edge[2]), short)


def robust_std(r: np.ndarray) -> float:
    """Std of the noise in residuals r (M, k) per component, averaged: 1.4826 x the median
    absolute deviation (robust to the transients of a flight's first instants)."""
    mad = np.median(np.abs(r - np.median(r, axis=0)), axis=0)
    return float(np.sqrt(np.mean((1.4826 * mad) ** 2)))


def derivative_lowpassed(t: np.ndarray, integ: np.ndarray, B: float, t_out: np.ndarray
                          ) -> tuple[np.ndarray, float]:
    """(d/dt of the low-passed ``integ`` at t_out, its estimated noise std): ``integ`` (M, 3)
    sampled at t, resampled on a uniform grid, low-passed (:func:`lowpass`'s filter), then
    differentiated (np.gradient; L and d/dt commute, so this is the low-passed derivative).
    Noise: the robust std of integ - L[integ] (white: the gyro noise times J) times the
    derivative gain of the filter."""
    tg, xg, h = uniform(t, integ)
    sos, b_used = butter(B, h)
    # odd extension about the end samples themselves: a line fitted to an integral's curved
    # ends would put a step into it, and its derivative would show it
    yg = filt(sos, xg, padlen(b_used, h), fit=2)
    dg = np.gradient(yg, h, axis=0)
    sig = robust_std(xg - yg)
    out = np.column_stack([np.interp(t_out, tg, dg[:, i]) for i in range(3)])
    return out, sig * noise_gain(sos, h, b_used, derivative=True)


def lowpassed_with_noise(t: np.ndarray, raw: np.ndarray, B: float, t_out: np.ndarray
                          ) -> tuple[np.ndarray, float]:
    """(the low-passed series at t_out, its estimated noise std): the raw samples' residual
    against their low-passed version (robust std), scaled by the filter's white-noise gain
    (an upper estimate: the residual also holds the signal's content above B)."""
    tg, xg, h = uniform(t, raw)
    sos, b_used = butter(B, h)
    yg = filt(sos, xg, padlen(b_used, h))
    sig = robust_std(xg - yg)
    gain = noise_gain(sos, h, b_used)
    out = np.column_stack([np.interp(t_out, tg, yg[:, i]) for i in range(3)])
    return out, sig * gain


#: the Savitzky-Golay differentiator of a track without an accelerometer keeps at least this
#: share of a sinusoid at the reconstruction's bandwidth (the low-pass then sets the band)
BAND_GAIN = 0.9


def savgol_gain(n: int, polyorder: int, deriv: int, h: float, f_hz: float) -> float:
    """|response| of the centred Savitzky-Golay ``deriv``-th derivative (``n`` samples, step
    ``h``) to a sinusoid of ``f_hz``, relative to the true derivative's, (2 pi f)^deriv."""
    from scipy.signal import savgol_coeffs

    c = savgol_coeffs(n, polyorder, deriv=deriv, delta=h, use="dot")
    w = 2.0 * math.pi * f_hz
    k = np.arange(n) - n // 2
    return float(abs(np.sum(c * np.exp(1j * w * k * h))) / w ** deriv)


def band_window(h: float, polyorder: int, deriv: int, bandwidth_hz: float, max_window_s: float,
                min_gain: float = BAND_GAIN) -> tuple[int, float]:
    """(n samples, its gain at ``bandwidth_hz``): the longest odd Savitzky-Golay window, at most
    ``max_window_s`` and at least the fit's minimum, whose ``deriv``-th derivative keeps
    ``min_gain`` of a sinusoid at ``bandwidth_hz`` on samples ``h`` apart (the minimum when none
    does: the samples are too sparse for that band; the gain says how much is lost). A window
    fixed in seconds keeps less the more it differentiates: 0.5 s of 50 Hz positions
    differentiated twice keeps 13 % of a 3 Hz force; 0.1 s keeps 95 %."""
    n_min = polyorder + 2 if polyorder % 2 else polyorder + 1
    n_max = max(n_min, int(round(max_window_s / h)) | 1)
    best = n_min
    for n in range(n_min, n_max + 1, 2):
        if savgol_gain(n, polyorder, deriv, h, bandwidth_hz) >= min_gain:
            best = n
        else:
            break  # the gain falls with the window
    return best, savgol_gain(best, polyorder, deriv, h, bandwidth_hz)


def cascade_impulse(n: int, polyorder: int, deriv: int, h: float, bandwidth_hz: float,
                    half: int) -> np.ndarray:
    """(2 half + 1,) the impulse response of the ``deriv``-th Savitzky-Golay derivative
    (``n`` samples, step ``h``) then low-passed at ``bandwidth_hz`` (:func:`lowpass`'s
    filter); its norm is the std of the output for unit white input noise [1/s^deriv]."""
    from scipy.signal import savgol_coeffs

    sos, b = butter(bandwidth_hz, h)
    d = np.zeros(2 * half + 1)
    d[half] = 1.0
    y = np.convolve(d, savgol_coeffs(n, polyorder, deriv=deriv, delta=h), mode="same")
    return np.asarray(filt(sos, y[:, None], padlen(b, h))[:, 0])


def cascade_noise_gain(n: int, polyorder: int, deriv: int, h: float,
                       bandwidth_hz: float) -> float:
    """The norm of :func:`cascade_impulse`: the noise of d_f from a track of unit noise."""
    half = int(max(40.0 / (min(bandwidth_hz, 0.45 / h) * h), 64)) + n
    return float(np.linalg.norm(cascade_impulse(n, polyorder, deriv, h, bandwidth_hz, half)))


def white_sigma(x: np.ndarray, n: int, polyorder: int) -> float:
    """The std of the white noise on uniform samples ``x`` (M, k): the residual against a
    Savitzky-Golay smoothing of ``n`` samples, interior samples, scaled as a projection's
    (:func:`savgol`)."""
    from scipy.signal import savgol_coeffs, savgol_filter

    if len(x) < n + 2:
        return 0.0
    sm = savgol_filter(x, n, polyorder, axis=0, mode="interp")
    k = n // 2
    r = (x - sm)[k:len(x) - k]
    c0 = savgol_coeffs(n, polyorder)[k]
    return float(np.sqrt(np.mean(r * r)) / math.sqrt(max(1.0 - c0, 1e-6)))
