"""IMU vibration: power spectral densities and vibration levels of the raw IMU stream.

Pure (numpy / scipy): the replay hands it the IMU as read, at the IMU's own rate, before the
stream is sampled onto the controller steps. The per-step samples are a zero-order hold of the
IMU at the command stamps, whose PSD is aliased (anything above half the step rate folds down)
and smeared by the hold's sinc; the raw stream is not.

Method: the stamps are checked for a usable, nearly uniform rate (median period); samples are
put on that uniform grid by linear interpolation when the stamps jitter by more than 1 % (the
note says so), then Welch's method (Hann window, 50 % overlap, segments of about 2 s, linear
detrend per segment) gives a one-sided PSD per axis. The vibration level is the RMS of the
accelerometer after removing its motion content: the signal minus its 0.1 s moving mean (a
~10 Hz high-pass), the same idea as PX4 Flight Review's "raw acceleration" panel.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: high-pass cut-off of the vibration level [Hz] (moving mean over 1 / cutoff seconds)
HP_CUTOFF_HZ = 10.0


class _Stamps:
    """The rate check shared by :func:`imu_spectra` and :func:`imu_spectrogram`: the stamps'
    median period of the increasing steps, the sample times from the first stamp, and which
    samples of a sensor can be used."""

    def __init__(self, t_ns: np.ndarray, dt: np.ndarray, period: float) -> None:
        self.t_ns, self.dt, self.period = t_ns, dt, period
        self.n = len(t_ns)
        self.fs = 1.0 / period
        self.t = (t_ns - t_ns[0]) * 1e-9

    @staticmethod
    def check(stamp_ns: np.ndarray) -> _Stamps | None:
        """None when fewer than 64 samples, fewer than 32 increasing steps or no positive
        median period."""
        t_ns = np.asarray(stamp_ns, dtype=np.int64)
        if len(t_ns) < 64:
            return None
        dt = np.diff(t_ns).astype(float) * 1e-9
        ok_dt = dt[dt > 0]
        if ok_dt.size < 32:
            return None
        period = float(np.median(ok_dt))
        if not period > 0:
            return None
        return _Stamps(t_ns, dt, period)

    def good(self, a: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(the samples as float (n, 3), the mask of finite, non-repeated ones), or None when
        the sensor is absent, has another shape or fewer than 64 usable samples."""
        if a is None:
            return None
        a = np.asarray(a, dtype=float)
        if a.shape != (self.n, 3):
            return None
        ok = np.isfinite(a).all(axis=1) & np.concatenate([[True], self.dt > 0])
        if ok.sum() < 64:
            return None
        return a, ok


def imu_spectra(stamp_ns: np.ndarray, accel: np.ndarray | None, gyro: np.ndarray | None, *,
                segment_s: float = 2.0) -> dict[str, Any] | None:
    """PSD of the raw IMU stream.

    Args:
        stamp_ns: (n,) int64 sample stamps [ns], increasing.
        accel: (n, 3) specific force [m/s^2] (any frame; the report says FRD), or None.
        gyro: (n, 3) body rates [rad/s], or None.
        segment_s: Welch segment length [s] (frequency resolution ~ 1 / segment_s).

    Returns None when fewer than 64 samples or no usable rate; else a dict with ``f_hz`` (m,),
    ``accel_psd`` / ``gyro_psd`` (3, m) [(unit)^2/Hz] (None when that sensor is absent or not
    finite), ``rate_hz``, ``n``, ``accel_rms`` (3,) vibration level [m/s^2] above
    ``hp_cutoff_hz``, and ``note`` (what was assumed: resampling, NaN samples dropped).
    """
    from scipy.signal import welch

    st = _Stamps.check(stamp_ns)
    if st is None:
        return None
    n, dt, t, period, fs = st.n, st.dt, st.t, st.period, st.fs
    ok_dt = dt[dt > 0]
    notes: list[str] = []
    jitter = float(np.percentile(np.abs(ok_dt - period), 95)) / period
    uniform = jitter <= 0.01 and ok_dt.size == dt.size
    grid = t if uniform else np.arange(0.0, t[-1], period)
    if not uniform:
        notes.append(f"IMU stamps jitter ({100 * jitter:.1f} % of the {1e3 * period:.2f} ms "
                     "period at the 95th percentile) or repeat: resampled linearly onto a "
                     "uniform grid before the PSD")
    nper = int(min(len(grid), max(64, 2 ** round(np.log2(max(segment_s * fs, 64))))))

    def prep(a: np.ndarray | None, what: str) -> np.ndarray | None:
        g = st.good(a)
        if g is None:
            return None
        a, good = g
        if not good.all():
            notes.append(f"{int((~good).sum())} {what} samples not finite or repeated: "
                         "interpolated over")
        if uniform and good.all():
            return a
        return np.stack([np.interp(grid, t[good], a[good, j]) for j in range(3)], axis=1)

    acc = prep(accel, "accelerometer")
    gyr = prep(gyro, "gyro")
    if acc is None and gyr is None:
        return None
    f = None
    out: dict[str, Any] = {"rate_hz": fs, "n": n, "segment": nper, "hp_cutoff_hz": HP_CUTOFF_HZ}
    for key, a in (("accel_psd", acc), ("gyro_psd", gyr)):
        if a is None:
            out[key] = None
            continue
        f, p = welch(a, fs=fs, window="hann", nperseg=nper, noverlap=nper // 2,
                     detrend="linear", axis=0, scaling="density")
        out[key] = p.T  # (3, m)
    out["f_hz"] = f
    out["accel_rms"] = None
    if acc is not None:
        k = max(1, int(round(fs / HP_CUTOFF_HZ)))
        kern = np.ones(k) / k
        hp = np.stack([acc[:, j] - np.convolve(acc[:, j], kern, mode="same") for j in range(3)],
                      axis=1)
        core = hp[k:-k] if len(hp) > 2 * k + 8 else hp  # the moving mean's edges are biased
        out["accel_rms"] = np.sqrt(np.mean(core ** 2, axis=0))
    out["note"] = "; ".join(notes)
    return out


#: the spectrogram's segment [s] (frequency resolution ~ 1 / SPEC_SEGMENT_S) and its most
#: time columns (longer logs get longer hops: the image stays small)
SPEC_SEGMENT_S = 0.5
SPEC_MAX_COLUMNS = 600


def imu_spectrogram(stamp_ns: np.ndarray, accel: np.ndarray | None, gyro: np.ndarray | None,
                    *, segment_s: float = SPEC_SEGMENT_S, max_columns: int = SPEC_MAX_COLUMNS
                    ) -> dict[str, Any] | None:
    """PSD over time of the raw IMU stream (Flight Review's spectrogram), per sensor the sum
    of the three axes' PSD (the vibration power whatever its direction).

    Same rate check and resampling as :func:`imu_spectra`; Hann segments of ``segment_s``
    with at least 50 % overlap (more hop for long logs, at most ``max_columns`` segments).
    Returns None when too short (fewer than four segments) or no usable rate; else a dict:
    ``t_ns`` (k,) segment centres [ns, on the IMU's stamps], ``f_hz`` (m,), ``accel_psd`` /
    ``gyro_psd`` (m, k) [(unit)^2/Hz, summed over x, y, z] (None when that sensor is
    absent), ``rate_hz``, ``segment_s``."""
    from scipy.signal import spectrogram

    st = _Stamps.check(stamp_ns)
    if st is None:
        return None
    t_ns, t, period, fs = st.t_ns, st.t, st.period, st.fs
    grid = np.arange(0.0, t[-1], period)
    nper = int(max(32, 2 ** round(np.log2(max(segment_s * fs, 32)))))
    if len(grid) < 4 * nper:
        return None
    hop = max(nper // 2, int(np.ceil((len(grid) - nper) / max(max_columns - 1, 1))))
    out: dict[str, Any] = {"rate_hz": fs, "segment_s": nper / fs}
    f = seg_t = None
    for key, a in (("accel_psd", accel), ("gyro_psd", gyro)):
        out[key] = None
        g = st.good(a)
        if g is None:
            continue
        a, good = g
        u = np.stack([np.interp(grid, t[good], a[good, j]) for j in range(3)], axis=0)
        f, seg_t, sxx = spectrogram(u, fs=fs, window="hann", nperseg=nper,
                                    noverlap=nper - hop, detrend="linear", axis=-1,
                                    scaling="density")
        out[key] = sxx.sum(axis=0)  # (m, k): the three axes' power
    if f is None or seg_t is None:
        return None
    out["f_hz"] = f
    out["t_ns"] = (t_ns[0] + np.round(np.asarray(seg_t) * 1e9)).astype(np.int64)
    return out


def imu_extras(stamp_ns: np.ndarray, accel: np.ndarray | None, gyro: np.ndarray | None,
               *, max_points: int = 6000) -> dict[str, Any]:
    """What the report needs of the raw IMU, small enough to keep after the streams are
    freed: ``spectra`` (:func:`imu_spectra`), ``spectrogram`` (:func:`imu_spectrogram`) and
    ``imu`` (the stream min/max-decimated to at
    most ``max_points`` samples per axis, every extreme kept, for the raw-sensor panel)."""
    from quadlog.report.panels import bins_for, minmax, minmax_grid

    out: dict[str, Any] = {}
    sp = imu_spectra(stamp_ns, accel, gyro)
    if sp is not None:
        out["spectra"] = sp
    sg = imu_spectrogram(stamp_ns, accel, gyro)
    if sg is not None:
        out["spectrogram"] = sg
    ns = np.asarray(stamp_ns, dtype=np.int64)
    n = len(ns)
    if n < 2:
        return out
    w, _ = bins_for(n, max_points // 2)
    imu: dict[str, Any] = {"rate_hz": sp["rate_hz"] if sp else None}
    t = ns.astype(np.float64)
    imu["stamp_ns"] = (minmax_grid(t, w) if w > 1 else t).astype(np.int64)
    for key, a in (("accel", accel), ("gyro", gyro)):
        if a is None:
            continue
        a = np.asarray(a, dtype=float)
        if a.shape != (n, 3):
            continue
        imu[key] = np.stack([minmax(a[:, j], w) if w > 1 else a[:, j].copy() for j in range(3)],
                            axis=1)
    out["imu"] = imu
    return out
