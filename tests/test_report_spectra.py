"""IMU spectra from the raw stream: the peak where the vibration is, Parseval (the PSD
integrates to the variance), jittered stamps resampled (and said), and what the per-step
zero-order hold would have shown instead (aliasing, the reason to use the raw stream)."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.report.spectra import imu_extras, imu_spectra


def stream(f_hz: float, fs: float = 400.0, dur: float = 20.0, amp: float = 2.0,
           jitter: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(int(dur * fs)) / fs
    t = t + rng.uniform(-jitter, jitter, len(t)) / fs
    acc = np.stack([amp * np.sin(2 * np.pi * f_hz * t), 0.1 * rng.normal(size=len(t)),
                    -9.81 + 0.0 * t], axis=1)
    gyr = np.stack([0.0 * t, 0.5 * np.sin(2 * np.pi * 3.0 * t), 0.0 * t], axis=1)
    return (t * 1e9).astype(np.int64) + 10**18, acc, gyr


def test_peak_frequency_and_parseval() -> None:
    ns, acc, gyr = stream(83.0)
    sp = imu_spectra(ns, acc, gyr)
    assert sp is not None and sp["rate_hz"] == pytest.approx(400.0)
    f, pa, pg = sp["f_hz"], sp["accel_psd"], sp["gyro_psd"]
    assert f[np.argmax(pa[0])] == pytest.approx(83.0, abs=0.5)
    assert f[np.argmax(pg[1])] == pytest.approx(3.0, abs=0.5)
    df = f[1] - f[0]
    assert np.sum(pa[0]) * df == pytest.approx(2.0**2 / 2, rel=0.05)  # variance of the sine
    assert np.sum(pa[1]) * df == pytest.approx(0.01, rel=0.15)  # white noise, sigma 0.1
    # the vibration level: the 83 Hz sine's RMS on x, gravity removed on z
    assert sp["accel_rms"][0] == pytest.approx(2.0 / np.sqrt(2), rel=0.05)
    assert sp["accel_rms"][2] < 1e-6
    assert sp["note"] == ""


def test_the_per_step_hold_would_alias_the_vibration() -> None:
    """Sampled on 100 Hz steps (zero-order hold, as the traces are), the 83 Hz vibration folds
    to 17 Hz: the raw stream's PSD is the one that shows where it really is."""
    ns, acc, gyr = stream(83.0)
    steps = ns[::4]
    sp_held = imu_spectra(steps, acc[::4], gyr[::4])
    assert sp_held is not None
    f = sp_held["f_hz"]
    assert f[np.argmax(sp_held["accel_psd"][0])] == pytest.approx(17.0, abs=0.5)


def test_jittered_stamps_are_resampled_and_said() -> None:
    ns, acc, gyr = stream(40.0, jitter=0.2)
    sp = imu_spectra(ns, acc, gyr)
    assert sp is not None and "resampled" in sp["note"]
    assert sp["f_hz"][np.argmax(sp["accel_psd"][0])] == pytest.approx(40.0, abs=0.5)


def test_short_missing_and_nan_inputs() -> None:
    ns, acc, gyr = stream(40.0)
    assert imu_spectra(ns[:10], acc[:10], gyr[:10]) is None
    assert imu_spectra(ns, None, None) is None
    sp = imu_spectra(ns, None, gyr)
    assert sp is not None and sp["accel_psd"] is None and sp["accel_rms"] is None
    acc2 = acc.copy()
    acc2[100:110] = np.nan
    sp = imu_spectra(ns, acc2, gyr)
    assert sp is not None and "10 accelerometer samples" in sp["note"]


def test_extras_are_small_and_keep_the_extremes() -> None:
    ns, acc, gyr = stream(40.0, dur=60.0)
    acc[12345, 1] = 50.0  # one spike
    ex = imu_extras(ns, acc, gyr, max_points=4000)
    imu = ex["imu"]
    assert len(imu["stamp_ns"]) <= 4002 and imu["accel"].shape == (len(imu["stamp_ns"]), 3)
    assert imu["accel"][:, 1].max() == 50.0
    assert "spectra" in ex
