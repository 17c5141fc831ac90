"""The vehicle's acceleration from its pose track when the log has no accelerometer, for d_f of
(4b) (docs/equations.md "What-if reconstruction", "d_f without an accelerometer").

Where the pose topic carries a velocity (nav_msgs/Odometry's twist, PX4's
vehicle_local_position vx, vy, vz) it is differentiated once; else the positions twice. Either
way by a Savitzky-Golay differentiator whose window is chosen from the track itself
(:func:`choose_window`): among the windows from the one that keeps 90 % of a sinusoid at the
reconstruction's bandwidth B at the track's rate (:func:`quadlog.whatif.filters.band_window`)
up to ``[whatif] sg_window_s``, the one of the least estimated error after the low-pass at B:
its noise (the track's white noise through the differentiator and the low-pass) plus the
signal it loses against the band window (their difference less what their noises explain). A
fast force keeps a short window, a slow flight with noisy mocap the long one. A window fixed
in seconds kept 13 % of a 3 Hz force from 50 Hz positions differentiated twice over 0.5 s. A
logged velocity that disagrees with the positions' own derivative (a body-frame twist read as
a world one) is not used, and the note says so. Pure numpy / scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadlog.whatif.filters import (
    band_window,
    butter,
    cascade_impulse,
    filt,
    padlen,
    savgol_gain,
    uniform,
    white_sigma,
)

#: a logged velocity is used when its RMS difference from the positions' derivative is at
#: most this [m/s], or this share of the derivative's RMS, whichever is larger: a body-frame
#: velocity of a vehicle yawed by more than 30 degrees differs by more (2 sin(yaw / 2)); PX4's
#: EKF on sample_px4_events.ulg differs by 0.15 m/s RMS (a third: its vz against the
#: derivative of z) and is kept
VELOCITY_AGREE_MPS = 0.1
VELOCITY_AGREE_SHARE = 0.5
#: ... and it covers this share of the pose samples in the window
VELOCITY_COVERAGE = 0.8


@dataclass
class TrackAccel:
    """The vehicle's acceleration ``a`` (M, 3) [m/s^2, world] on the uniform grid ``t`` (M,)
    within the reconstruction's span, and how it was obtained."""

    t: np.ndarray
    a: np.ndarray
    #: the Savitzky-Golay window: samples, seconds, the rate of the differentiated series [Hz]
    window_n: int
    window_s: float
    rate_hz: float
    #: 1: the logged velocity differentiated once; 2: the positions twice
    deriv: int
    #: the differentiator's gain at the bandwidth (1: the band passes whole)
    gain_at_bandwidth: float
    #: "logged <topic>" or "differentiated"
    velocity_source: str
    #: why a logged velocity was not used ("" when used or absent)
    note: str = ""
    #: the estimated noise of the low-passed acceleration [m/s^2] (per axis, RMS)
    noise_mps2: float = 0.0
    #: the band window (the shortest considered) [s]
    band_window_s: float = 0.0

    def smooth(self, x: np.ndarray, polyorder: int) -> np.ndarray:
        """``x`` (M, k) on ``t`` through the same window's smoothing (derivative 0)."""
        from scipy.signal import savgol_filter

        if len(x) < self.window_n:
            return x
        return np.asarray(savgol_filter(x, self.window_n, polyorder, axis=0, mode="interp"))


def choose_window(xg: np.ndarray, h: float, polyorder: int, deriv: int, bandwidth_hz: float,
                  max_window_s: float) -> tuple[int, int, float]:
    """(window n, the band window's n, the estimated noise [per axis, RMS]) for the
    ``deriv``-th derivative of the uniform samples ``xg`` (M, 3), step ``h``: the window of the
    least estimated error after the low-pass at ``bandwidth_hz`` (module docstring). With
    a_n the low-passed derivative of window n, g_n its impulse response and sigma the samples'
    white noise (:func:`quadlog.whatif.filters.white_sigma`), the error of n is estimated as
    sigma^2 |g_n|^2 + max(0, mean |a_band - a_n|^2 - k sigma^2 |g_band - g_n|^2), k = 1 +
    2 sqrt(2 / m_eff) (a loss counts beyond two standard errors of the noises' share)."""
    from scipy.signal import savgol_filter

    n_band, _ = band_window(h, polyorder, deriv, bandwidth_hz, max_window_s)
    n_max = max(n_band, int(round(max_window_s / h)) | 1)
    if len(xg) < n_max + 2 or n_max == n_band:
        return n_band, n_band, 0.0
    sig = white_sigma(xg, max(n_band, polyorder + 4) | 1, polyorder)
    sos, b = butter(bandwidth_hz, h)
    pad = padlen(b, h)
    half = int(max(40.0 / (b * h), 64)) + n_max
    k = slice(n_max, len(xg) - n_max)  # interior: no end effects in the comparison

    def low_passed(n: int) -> np.ndarray:
        a = savgol_filter(xg, n, polyorder, deriv=deriv, delta=h, axis=0, mode="interp")
        return np.asarray(filt(sos, a, pad))[k]

    a_band = low_passed(n_band)
    g_band = cascade_impulse(n_band, polyorder, deriv, h, bandwidth_hz, half)
    # the noises' mean square over the compared samples scatters by sqrt(2 / m_eff) of itself
    # (m_eff: the independent samples of a band-limited series, 2 B per second): a loss is
    # counted only beyond two of those, so that noise does not pass for a lost signal
    m_eff = max(1.0, (len(xg) - 2 * n_max) * h * 2.0 * b)
    margin = 1.0 + 2.0 * math.sqrt(2.0 / m_eff)
    best = (math.inf, n_band, 0.0)
    for n in range(n_band, n_max + 1, 2):
        g = g_band if n == n_band else cascade_impulse(n, polyorder, deriv, h, bandwidth_hz,
                                                       half)
        d2 = float(np.mean((a_band - (a_band if n == n_band else low_passed(n))) ** 2))
        lost2 = max(0.0, d2 - margin * sig * sig * float(np.sum((g_band - g) ** 2)))
        var = sig * sig * float(np.sum(g * g))
        if var + lost2 < best[0]:
            best = (var + lost2, n, math.sqrt(var))
    return best[1], n_band, best[2]


def _in(t: np.ndarray, span: tuple[float, float]) -> np.ndarray:
    return (t > span[0]) & (t <= span[1])


def track_acceleration(tp: np.ndarray, p: np.ndarray, span: tuple[float, float],
                       bandwidth_hz: float, max_window_s: float, polyorder: int,
                       velocity: tuple[np.ndarray, np.ndarray, str] | None = None
                       ) -> TrackAccel:
    """The acceleration of a pose track (``tp`` (M,) [s], ``p`` (M, 3) [m]) within ``span``,
    from ``velocity`` = (t (K,), v (K, 3) [m/s, world], topic) differentiated once when it is
    given, covers the window and agrees with the positions (module docstring), else from the
    positions differentiated twice."""
    from scipy.signal import savgol_filter

    tg, pg, h = uniform(tp, p)
    note = ""
    if velocity is not None:
        tv, v, topic = velocity
        n_pose = int(_in(tp, span).sum())
        n_vel = int(_in(tv, span).sum())
        if len(tv) < 2 or n_vel < VELOCITY_COVERAGE * max(n_pose, 1):
            note = (f"the logged velocity of {topic} covers {n_vel} of the {n_pose} pose "
                    "samples in the window: not used")
        else:
            n1, _ = band_window(h, polyorder, 1, bandwidth_hz, max_window_s)
            vp = (savgol_filter(pg, n1, polyorder, deriv=1, delta=h, axis=0, mode="interp")
                  if len(pg) >= n1 else np.gradient(pg, h, axis=0))
            # like with like: the logged velocity on the pose grid through the same window's
            # smoothing as the positions' derivative
            vl = np.column_stack([np.interp(tg, tv, v[:, i]) for i in range(3)])
            if len(vl) >= n1:
                vl = savgol_filter(vl, n1, polyorder, axis=0, mode="interp")
            k = _in(tg, span) & (tg >= tv[0]) & (tg <= tv[-1])
            diff = math.sqrt(float(np.mean(np.sum((vl[k] - vp[k]) ** 2, axis=1)))) \
                if k.any() else math.inf
            scale = math.sqrt(float(np.mean(np.sum(vp[k] ** 2, axis=1)))) if k.any() else 0.0
            limit = max(VELOCITY_AGREE_MPS, VELOCITY_AGREE_SHARE * scale)
            if diff <= limit:
                tgv, vg, hv = uniform(tv, v)
                n, nb, noise = choose_window(vg, hv, polyorder, 1, bandwidth_hz, max_window_s)
                a = (savgol_filter(vg, n, polyorder, deriv=1, delta=hv, axis=0, mode="interp")
                     if len(vg) >= n else np.gradient(vg, hv, axis=0))
                m = _in(tgv, span)
                return TrackAccel(tgv[m], a[m], n, n * hv, 1.0 / hv, 1,
                                  savgol_gain(n, polyorder, 1, hv, bandwidth_hz),
                                  f"logged {topic}", noise_mps2=noise, band_window_s=nb * hv)
            note = (f"the logged velocity of {topic} differs from the derivative of its "
                    f"positions by {diff:.3g} m/s RMS (more than {limit:.3g}; a body-frame "
                    "velocity read as a world one?): not used")
    n, nb, noise = choose_window(pg, h, polyorder, 2, bandwidth_hz, max_window_s)
    a = (savgol_filter(pg, n, polyorder, deriv=2, delta=h, axis=0, mode="interp")
         if len(pg) >= n else np.gradient(np.gradient(pg, h, axis=0), h, axis=0))
    m = _in(tg, span)
    return TrackAccel(tg[m], a[m], n, n * h, 1.0 / h, 2,
                      savgol_gain(n, polyorder, 2, h, bandwidth_hz), "differentiated", note,
                      noise_mps2=noise, band_window_s=nb * h)
