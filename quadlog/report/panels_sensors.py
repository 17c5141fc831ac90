"""The report's panels of the estimation (observer, Kalman filter health), vision (detections,
camera frames), IMU (raw stream, spectra, spectrogram) and the log's own records (messages,
battery). Registered with :func:`quadlog.report.panels.panel`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from quadlog.report.fmt import get
from quadlog.report.model import (
    C_BLUE,
    C_GREEN,
    C_GREY,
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


#: the 95 % two-sided band of a chi-square with 3 degrees of freedom (the NIS of a 3-D
#: position update when the filter's noises are right), scipy.stats.chi2.ppf(0.025 / 0.975, 3)
NIS_BAND = (0.2158, 9.3484)


@panel
def panel_kalman(ctx: Ctx) -> Panel:
    """Kalman filter health: innovations, NIS, covariance."""
    pid, title = "plot-kalman", "Kalman filter health: innovations, NIS and covariance"
    if not any("kf_nis" in r.df.columns or "kf_P_pos" in r.df.columns for r in ctx.runs):
        src = get(ctx.summary, "state_source")
        if src in ("logged", "mocap"):  # the section says once that no filter ran
            return Panel(pid, title, "", omit=True, section="estimation")
        return Panel(pid, title, "", missing="no filter-health columns (kf_innov_*, kf_nis, "
                     "kf_P_*) in the traces: they are recorded where the replay runs the "
                     "Kalman filter (the vision and detections sources)", section="estimation")
    notes = []
    for r in ctx.runs:
        nis = col(r.df, "kf_nis")
        if nis is None:
            continue
        v = nis[np.isfinite(nis)]
        inside = float(np.mean((v >= NIS_BAND[0]) & (v <= NIS_BAND[1])))
        mean = float(np.mean(v))
        verdict = ("consistent" if 0.5 * 3 <= mean <= 2 * 3 and inside >= 0.8 else
                   "too small: the filter's noises (kalman.position_noise, accel_noise) are "
                   "larger than the measurements' and the motion's (over-cautious)"
                   if mean < 1.5 else
                   "too large: the filter is over-confident (its noises are smaller than the "
                   "measurements' or the motion's)")
        who = f"{r.name}: " if len(ctx.runs) > 1 else ""
        notes.append(f"{who}{len(v)} position updates; mean NIS {mean:.3g} (3 expected), "
                     f"{100 * inside:.1f} % inside the 95 % band (95 % expected): {verdict}.")
    return Panel(pid, title,
                 "The relative-position Kalman filter of Remark 1 as it ran in this replay. "
                 "Innovations y = Z - H X_{k,k-1} of each position update [m] (world, z "
                 "down); normalised innovation squared NIS = y^T S^-1 y (S = H P H^T + O), "
                 f"which is chi-square with 3 degrees of freedom when the filter's noises are "
                 f"right: its 95 % band [{NIS_BAND[0]:g}, {NIS_BAND[1]:g}] in red, log scale; "
                 "the traces of the position and velocity covariance at every step (they grow "
                 "in a dropout and drop at an update).",
                 [Chart("innovation [m]", [Series(f"y_{a}", c(f"kf_innov_{a}"), XYZ[i], sparse=True)
                                           for i, a in enumerate("xyz")],
                        refs=[(0.0, "", "#999999")], height=170),
                  Chart("NIS (log)", [Series("NIS", c("kf_nis"), C_BLUE, sparse=True)],
                        refs=[(NIS_BAND[0], "2.5 %", C_RED), (3.0, "3 (mean)", C_GREY),
                              (NIS_BAND[1], "97.5 %", C_RED)], log=True, height=170),
                  Chart("tr P_ss [m^2] (log)", [Series("tr P (position)", c("kf_P_pos"),
                                                       C_GREEN)], log=True, height=170),
                  Chart("tr P_vv [m^2/s^2] (log)", [Series("tr P (velocity)", c("kf_P_vel"),
                                                           C_ORANGE)], log=True, height=170)],
                 notes=notes, section="estimation", wide=True, chart_cols=2)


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



#: anchors of the spectrogram's colour map (viridis: perceptually uniform, readable in grey)
_VIRIDIS = np.array([[68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142],
                     [38, 130, 142], [31, 158, 137], [53, 183, 121], [110, 206, 88],
                     [181, 222, 43], [253, 231, 37]], dtype=float)
#: dynamic range of the spectrogram image [dB below its maximum]
SPEC_RANGE_DB = 60.0


def colour_map(v: np.ndarray) -> np.ndarray:
    """(h, w) values in [0, 1] (NaN: white) -> (h, w, 3) uint8 viridis."""
    x = np.clip(np.nan_to_num(v, nan=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    k = np.minimum(x.astype(int), len(_VIRIDIS) - 2)
    f = (x - k)[..., None]
    rgb = _VIRIDIS[k] * (1 - f) + _VIRIDIS[k + 1] * f
    rgb[~np.isfinite(v)] = 255.0
    return rgb.astype(np.uint8)


def spectrogram_svg(t0: float, t1: float, f_max: float, psd: np.ndarray, label: str,
                    unit: str) -> str:
    """One spectrogram as an SVG: the PSD image (dB, SPEC_RANGE_DB below its maximum),
    frequency up, time along the report's time axis, ticks and a colour bar in dB."""
    import base64

    from quadlog.report.frames import png_bytes

    with np.errstate(divide="ignore"):
        db = 10.0 * np.log10(np.where(psd > 0, psd, np.nan))
    top = float(np.nanmax(db)) if np.isfinite(db).any() else 0.0
    img = colour_map((db - (top - SPEC_RANGE_DB)) / SPEC_RANGE_DB)[::-1]  # high f on top
    uri = "data:image/png;base64," + base64.b64encode(png_bytes(img)).decode("ascii")
    W, H, L, B, T = 640, 200, 58, 30, 8
    pw, ph = W - L - 70, H - B - T
    parts = [f'<svg class="specgram" viewBox="0 0 {W} {H}" role="img" '
             f'aria-label="{label} spectrogram" preserveAspectRatio="xMinYMin meet">',
             f'<image x="{L}" y="{T}" width="{pw}" height="{ph}" preserveAspectRatio="none" '
             f'style="image-rendering:pixelated" href="{uri}"/>',
             f'<rect x="{L}" y="{T}" width="{pw}" height="{ph}" fill="none" stroke="#888"/>']
    span = max(t1 - t0, 1e-9)
    step = [v for v in (0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1200)
            if span / v <= 10][0]
    t = math.ceil(t0 / step) * step
    while t <= t1 + 1e-9:
        x = L + (t - t0) / span * pw
        parts.append(f'<line x1="{x:.1f}" y1="{T + ph}" x2="{x:.1f}" y2="{T + ph + 4}" '
                     f'stroke="#555"/><text x="{x:.1f}" y="{T + ph + 15}" font-size="10" '
                     f'text-anchor="middle">{t:g}</text>')
        t += step
    fstep = [v for v in (1, 2, 5, 10, 20, 25, 50, 100, 200, 250, 500, 1000)
             if f_max / v <= 6][0]
    f = 0.0
    while f <= f_max + 1e-9:
        y = T + ph - f / f_max * ph
        parts.append(f'<line x1="{L - 4}" y1="{y:.1f}" x2="{L}" y2="{y:.1f}" stroke="#555"/>'
                     f'<text x="{L - 6}" y="{y + 3:.1f}" font-size="10" text-anchor="end">'
                     f"{f:g}</text>")
        f += fstep
    parts.append(f'<text x="12" y="{T + ph / 2}" font-size="11" font-weight="600" '
                 f'text-anchor="middle" transform="rotate(-90 12 {T + ph / 2})">{label} '
                 "f [Hz]</text>")
    parts.append(f'<text x="{L + pw / 2}" y="{H - 2}" font-size="10" text-anchor="middle">'
                 "t [s] from the first replayed step</text>")
    bar = colour_map(np.linspace(1, 0, 64)[:, None] * np.ones((1, 4)))
    buri = "data:image/png;base64," + base64.b64encode(png_bytes(bar)).decode("ascii")
    bx = L + pw + 12
    parts.append(f'<image x="{bx}" y="{T}" width="10" height="{ph}" preserveAspectRatio="none" '
                 f'href="{buri}"/>')
    for k, v in ((0, top), (1, top - SPEC_RANGE_DB / 2), (2, top - SPEC_RANGE_DB)):
        parts.append(f'<text x="{bx + 14}" y="{T + 8 + k * (ph - 8) / 2:.1f}" font-size="9">'
                     f"{v:.0f} dB</text>")
    parts.append(f'<text x="{bx + 14}" y="{T + ph + 15}" font-size="8">re 1 {unit}</text>')
    parts.append("</svg>")
    return "".join(parts)


@panel
def panel_spectrogram(ctx: Ctx) -> Panel:
    """IMU spectrogram: PSD over time."""
    sg = ctx.extras.get("spectrogram")
    pid, title = "plot-spectrogram", "IMU spectrogram: vibration power over time"
    if not isinstance(sg, Mapping) or sg.get("f_hz") is None or not ctx.runs:
        return Panel(pid, title, "", missing="no IMU spectrogram was handed to the report (the "
                     "replay computes it from the raw IMU stream; shorter than four 0.5 s "
                     "segments or no usable IMU rate gives none)", section="imu")
    run = ctx.runs[0]
    t_ns = np.asarray(sg["t_ns"], dtype=np.int64)
    t0_ns = run.t0_ns if run.t0_ns is not None else int(t_ns[0])
    tc = (t_ns - t0_ns) * 1e-9
    half = 0.5 * float(sg.get("segment_s") or 0.0)
    t0, t1 = float(tc[0]) - half, float(tc[-1]) + half
    f = np.asarray(sg["f_hz"], dtype=float)
    body = []
    for key, label, unit in (("gyro_psd", "gyro", "(rad/s)^2/Hz"),
                             ("accel_psd", "accel", "(m/s^2)^2/Hz")):
        if sg.get(key) is not None:
            body.append(spectrogram_svg(t0, t1, float(f[-1]), np.asarray(sg[key], float),
                                        label, unit))
    if not body:
        return Panel(pid, title, "", missing="the IMU stream has neither gyro nor accelerometer "
                     "samples", section="imu")
    fs = sg.get("rate_hz")
    return Panel(pid, title,
                 "Power spectral density over time of the raw IMU stream"
                 + (f" ({float(fs):.0f} Hz)" if isinstance(fs, (int, float)) else "")
                 + f", summed over the three axes (body FRD), in Hann segments of "
                 f"{2 * half:.2g} s; colour: dB below the strongest cell ({SPEC_RANGE_DB:g} dB "
                 "range). A vibration is a horizontal line (its frequency), a motor-speed "
                 "change a sloped one; same time origin as the time charts.",
                 html='<div class="specgrams">' + "".join(body) + "</div>", section="imu",
                 wide=True)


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


def _log_t(ctx: Ctx, rec: Mapping[str, Any]) -> np.ndarray | None:
    """A log record's times on the first run's chart axis (its ``t_log_s`` minus the run's
    offset to the log start), or None when the offset is unknown."""
    from quadlog.report.panels import log_offset_s

    if not ctx.runs or rec.get("t_log_s") is None:
        return None
    off = log_offset_s(ctx.runs[0])
    return None if off is None else np.asarray(rec["t_log_s"], dtype=float) - off


#: severity colours of the messages' markers (syslog levels)
LEVEL_COLOURS = {0: "#B2182B", 1: "#B2182B", 2: "#B2182B", 3: "#D55E00", 4: "#E69F00",
                 5: "#0072B2", 6: "#555555", 7: "#999999"}


def message_marks(ctx: Ctx) -> list[list[Any]]:
    """[t, level, text] of the log's messages at warning level or worse, on the chart axis:
    drawn as marks along the bottom of every time chart (the table lists them all)."""
    msgs = ctx.extras.get("log_messages")
    if not isinstance(msgs, Mapping):
        return []
    t = _log_t(ctx, msgs)
    if t is None:
        return []
    lv = np.asarray(msgs["level"], dtype=int)
    return [[float(t[i]), int(lv[i]), str(msgs["text"][i])[:120]]
            for i in np.flatnonzero(lv <= 4)[:300]]


@panel
def panel_log_messages(ctx: Ctx) -> Panel:
    """The log's own messages."""
    from html import escape

    from quadlog.report.logrecords import LEVEL_NAMES

    pid, title = "plot-log-messages", "The log's own messages"
    msgs = ctx.extras.get("log_messages")
    if not isinstance(msgs, Mapping) or not len(msgs.get("text") or []):
        return Panel(pid, title, "", missing="no text messages in this log (ULog logged "
                     "messages, rosout, mavros / PX4 status text: role log_messages)",
                     section="log")
    t = _log_t(ctx, msgs)
    tl = msgs.get("t_log_s")
    rows = []
    for i, text in enumerate(msgs["text"]):
        lv = int(msgs["level"][i])
        name = LEVEL_NAMES.get(lv, str(lv))
        tc = f"{t[i]:.3f}" if t is not None else "n/a"
        tlog = f"{tl[i]:.3f}" if tl is not None else "n/a"
        who = msgs["name"][i] if msgs.get("name") else ""
        rows.append(f'<tr class="lv{lv}"><td class="num">{tc}</td><td class="num">{tlog}</td>'
                    f'<td><span style="color:{LEVEL_COLOURS.get(lv, "#555")}">●</span> '
                    f"{escape(name)}</td><td>{escape(str(who))}</td>"
                    f"<td>{escape(str(text))}</td></tr>")
    notes = [str(n) for n in ctx.extras.get("log_records_notes") or []]
    n_warn = int(np.sum(np.asarray(msgs["level"], dtype=int) <= 4))
    table = ('<div class="msgwrap"><table class="msgs" id="log-messages"><thead><tr>'
             '<th scope="col">t [s]</th><th scope="col">log time [s]</th><th scope="col">'
             'level</th><th scope="col">from</th><th scope="col">message</th></tr></thead>'
             "<tbody>" + "".join(rows) + "</tbody></table></div>")
    return Panel(pid, title,
                 f"{len(rows)} messages from {msgs.get('source', 'the log')}, in time order; "
                 "t on the charts' axis (from the first replayed step), log time from the "
                 f"log's start. The {n_warn} at warning level or worse are marked along the "
                 "bottom of every time chart (▲, coloured by severity).",
                 html=table, notes=notes, section="log", wide=True)


@panel
def panel_battery(ctx: Ctx) -> Panel:
    """Battery voltage and current."""
    bat = ctx.extras.get("battery")
    pid, title = "plot-battery", "Battery: voltage, current and remaining charge"
    if not isinstance(bat, Mapping):
        return Panel(pid, title, "", missing="no battery topic in this log (role battery: "
                     "sensor_msgs/BatteryState, PX4 battery_status)", section="log")

    def x(r: Run) -> np.ndarray | None:
        return _log_t(ctx, bat) if r is ctx.runs[0] else None

    def field(key: str) -> Getter:
        return lambda r: (np.asarray(bat[key], dtype=float) if r is ctx.runs[0]
                          and bat.get(key) is not None else None)

    def pct(r: Run) -> np.ndarray | None:
        a = field("remaining")(r)
        return None if a is None else 100.0 * a

    return Panel(pid, title,
                 f"As logged ({bat.get('source', 'battery topic')}), on the charts' time axis; "
                 "a voltage sag under load and the current show how hard the motors work.",
                 [Chart("voltage [V]", [Series("voltage", field("voltage_v"), C_BLUE)], x=x,
                        height=160),
                  Chart("current [A]", [Series("current", field("current_a"), C_ORANGE)], x=x,
                        height=160),
                  Chart("remaining [%]", [Series("remaining", pct, C_GREEN)], x=x,
                        height=160)], section="log", chart_cols=2, wide=True)
