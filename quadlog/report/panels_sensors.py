"""The report's panels of the estimation (observer, Kalman filter health), vision (detections,
camera frames), IMU (raw stream, spectra, spectrogram) and the log's own records (messages,
battery). Registered with :func:`quadlog.report.panels.panel`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from quadlog.report.model import (
    C_BLUE,
    C_GREEN,
    C_ORANGE,
    C_RED,
    XYZ,
    Chart,
    Ctx,
    Getter,
    Panel,
    Run,
    Series,
    Shade,
    _cache,
    axes_vs_truth,
    c,
    col,
)
from quadlog.report.panels import panel


@panel
def panel_observer(ctx: Ctx) -> Panel:
    """Observer error vs its bounds."""
    return Panel("plot-observer", "Observer error vs its bounds",
                 "||e_eta|| = ||eta_hat - eta_f|| (eta_f from mocap or simulator truth) against "
                 "the bound M_b of eq. (20) and the tighter ERRATA bound; the error must stay "
                 "below both. Log scale; shaded where the error exceeds M_b.",
                 [Chart("[m/s^2] (log)",
                        [Series("M_b (eq. 20)", c("M_b"), C_RED, dash=True),
                         Series("tight bound (ERRATA)", c("M_b_tight"), C_ORANGE, dash=True),
                         Series("||eta_hat - eta_f||", c("e_eta_norm"), C_BLUE)],
                        shades=[Shade("error > M_b", lambda r: None
                                      if (e := col(r.df, "e_eta_norm")) is None
                                      or (m := col(r.df, "M_b")) is None else e > m, C_RED)],
                        log=True, height=240)], section="estimation")


@panel
def panel_eta_hat(ctx: Ctx) -> Panel:
    """Lumped uncertainty estimate eta_hat."""
    return Panel("plot-eta-hat", "Lumped uncertainty estimate eta_hat vs eta_f",
                 "EEQ observer output eta_hat (eq. 13, world, z down); dark dashed on top: the "
                 "reference eta_f from mocap / truth.",
                 axes_vs_truth("eta_{a} [m/s^2]", "eta_hat", "eta_f_true", "eta_f"),
                 section="estimation")



@panel
def panel_detection(ctx: Ctx) -> Panel:
    """Detection timeline."""
    def tags(r: Run) -> np.ndarray | None:
        a = col(r.df, "n_tags")
        if a is None:
            return None
        a = np.where(a >= 0, a, np.nan)  # < 0: "no detector in this state source"
        return a if np.isfinite(a).any() else None

    return Panel("plot-detection", "Detection timeline",
                 "Tags detected in the newest frame (n_tags), shaded where the estimate is stale "
                 "(no fix for longer than kalman.stale_after_s); age of the state estimate used "
                 "at each step (input_age_s).",
                 [Chart("tags", [Series("n_tags", tags, C_BLUE, step=True)],
                        shades=[Shade("estimate stale", c("vision_stale"), C_RED)], height=170),
                  Chart("age [s]", [Series("input_age_s", c("input_age_s"), C_GREEN)],
                        height=170)], section="vision")


def _imu(ctx: Ctx, run: Run) -> Mapping[str, Any] | None:
    imu = ctx.extras.get("imu")
    if not isinstance(imu, Mapping) or run is not ctx.runs[0]:
        return None
    return imu


def _imu_t(ctx: Ctx) -> Getter:
    def g(r: Run) -> np.ndarray | None:
        imu = _imu(ctx, r)
        if imu is None or imu.get("stamp_ns") is None:
            return None
        ns = np.asarray(imu["stamp_ns"], dtype=np.int64)
        t0 = r.t0_ns if r.t0_ns is not None else int(ns[0]) if len(ns) else 0
        return (ns - t0) * 1e-9
    return _cache(g)


def _imu_get(ctx: Ctx, key: str, j: int) -> Getter:
    def g(r: Run) -> np.ndarray | None:
        imu = _imu(ctx, r)
        if imu is None or imu.get(key) is None:
            return None
        return np.asarray(imu[key], dtype=float)[:, j]
    return g


@panel
def panel_raw_imu(ctx: Ctx) -> Panel:
    """Raw IMU at its own rate."""
    xt = _imu_t(ctx)
    imu = ctx.extras.get("imu") if isinstance(ctx.extras.get("imu"), Mapping) else {}
    rate = imu.get("rate_hz") if isinstance(imu, Mapping) else None
    rtxt = f" ({rate:.0f} Hz)" if isinstance(rate, (int, float)) and math.isfinite(rate) else ""
    missing = None if imu else ("no raw IMU stream was handed to the report (it comes from the "
                                "replay, which reads the IMU at its own rate)")
    return Panel("plot-raw-imu", "Raw sensors: IMU gyro and accelerometer",
                 f"The IMU stream as logged{rtxt}, at its own rate (not the per-step samples the "
                 "controller used), in the paper's body frame FRD. Min/max per drawing bin.",
                 [Chart("gyro [rad/s]", [Series(f"gyro_{a}", _imu_get(ctx, "gyro", i), XYZ[i])
                                         for i, a in enumerate("xyz")], x=xt),
                  Chart("accel [m/s^2]", [Series(f"accel_{a}", _imu_get(ctx, "accel", i), XYZ[i])
                                          for i, a in enumerate("xyz")], x=xt)],
                 missing=missing, section="imu")


@panel
def panel_spectra(ctx: Ctx) -> Panel:
    """IMU vibration spectra (PSD)."""
    sp = ctx.extras.get("spectra")
    notes: list[str] = []
    if isinstance(sp, Mapping) and sp.get("note"):
        notes.append(str(sp["note"]))

    def fx(r: Run) -> np.ndarray | None:
        return None if not isinstance(sp, Mapping) or r is not ctx.runs[0] else \
            np.asarray(sp["f_hz"], dtype=float)

    def psd(key: str, j: int) -> Getter:
        def g(r: Run) -> np.ndarray | None:
            if not isinstance(sp, Mapping) or r is not ctx.runs[0] or sp.get(key) is None:
                return None
            return np.asarray(sp[key], dtype=float)[j]
        return g

    vib = ""
    if isinstance(sp, Mapping) and sp.get("accel_rms") is not None:
        rms = [float(v) for v in sp["accel_rms"]]
        vib = (" Vibration level (accelerometer RMS above the cut-off "
               f"{float(sp.get('hp_cutoff_hz', 0)):g} Hz): x {rms[0]:.3g}, y {rms[1]:.3g}, "
               f"z {rms[2]:.3g} m/s^2.")
    fs = sp.get("rate_hz") if isinstance(sp, Mapping) else None
    return Panel("plot-spectra", "IMU vibration: power spectral density",
                 "Welch PSD of the raw IMU stream at its own rate"
                 + (f" ({float(fs):.0f} Hz)" if isinstance(fs, (int, float)) else "")
                 + ", computed while the replay read it (the per-step zero-order-held samples "
                 "would alias). Log scale." + vib,
                 [Chart("accel PSD [(m/s^2)^2/Hz]",
                        [Series(f"accel_{a}", psd("accel_psd", i), XYZ[i]) for i, a in
                         enumerate("xyz")], x=fx, xlabel="frequency [Hz]", sync="f", log=True),
                  Chart("gyro PSD [(rad/s)^2/Hz]",
                        [Series(f"gyro_{a}", psd("gyro_psd", i), XYZ[i]) for i, a in
                         enumerate("xyz")], x=fx, xlabel="frequency [Hz]", sync="f", log=True)],
                 notes=notes,
                 missing=None if isinstance(sp, Mapping) else
                 "no IMU spectra were handed to the report (the replay computes them from the "
                 "raw IMU stream; too short or no usable IMU rate gives none)", section="imu")



@panel
def panel_frames(ctx: Ctx) -> Panel:
    """Camera frames at key moments."""
    from quadlog.report.frames import frames_html

    frames = ctx.extras.get("frames")
    pid, title = "plot-frames", "Camera frames at key moments"
    caption = ("The camera frame nearest to the minimum clearance and the one with the worst "
               "vision error (estimate vs mocap), with the detected tag corners drawn (green: "
               "corner 0 marked).")
    if not frames:
        why = ctx.extras.get("frames_missing") or "no camera images in this log (or frames " \
            "not extracted by this replay)"
        return Panel(pid, title, caption, missing=str(why), section="vision")
    return Panel(pid, title, caption, html=frames_html(frames), section="vision")
