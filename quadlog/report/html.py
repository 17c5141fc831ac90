"""The self-contained replay report, ``report.html``.

One HTML file with everything inline: the page's CSS, the vendored uPlot (quadlog/report/vendor,
51 KB, MIT) and the report's own script (report.js), and the data as base64 float32 in a JSON
block; no network reference (the Content-Security-Policy forbids any), so the file opens
offline, from a mail attachment or an archive. The page is in sections with a sticky
navigation (quadlog.report.page): Summary (the verdicts, the key figures, the warnings and what
was skipped: what a flight-test engineer needs first), then Safety, Tracking, Control,
Actuators, Estimation, Vision, IMU and Log with their interactive charts (quadlog.report.panels:
zoom, pan, a cursor linked across every chart with a value readout in each legend, legend
toggles, event markers, the flight's phases as bands), and Config (the parameters with the
non-default values highlighted). Every value that is missing, null or NaN in the summary is
shown as "n/a" rather than failing: the report must exist even for a log with no commands, no
mocap and no images, and says what was missing.

Without script (print, a locked-down viewer) the tables and captions remain; the charts need
JavaScript. The what-if comparison page is :mod:`quadlog.report.compare`.

Input contracts: docs/INTERFACES.md "summary.json" (``summary``) and "Traces" (``traces``).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from html import escape
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog.errors import QuadlogError
from quadlog.report import page as PG
from quadlog.report import panels as PN
from quadlog.report import sections as SC
from quadlog.report.fmt import (  # noqa: F401 - re-exported (the report's formatting)
    _config_value,
    _log_name,
    fmt_num,
    fmt_pct,
    get,
    status_cell,
)

REPORT_NAME = "report.html"

#: the state sources whose estimate comes from the Kalman filter of Remark 1
FILTER_SOURCES = ("vision", "detections")


def _reference(summary: Mapping[str, Any], extra: list[str]) -> tuple[float, np.ndarray, float]:
    """gamma [m], s_d [m], g [m/s^2] from the summary's config (defaults, and a note, when
    missing or unreadable)."""
    from quadlog.config import ControllerConfig, VehicleConfig

    used_defaults: list[str] = []
    req = summary.get("requirements") if isinstance(summary.get("requirements"), Mapping) \
        else None
    gamma = (req["gamma_m"] if req is not None and req.get("gamma_m") is not None else
             _config_value(summary, "controller.gamma", ControllerConfig().gamma, used_defaults))
    s_d = _config_value(summary, "controller.s_d", ControllerConfig().s_d, used_defaults)
    g = _config_value(summary, "vehicle.g", VehicleConfig().g, used_defaults)
    try:
        s_d_arr = np.asarray(s_d, dtype=float).reshape(3)
        gamma, g = float(gamma), float(g)
    except (TypeError, ValueError):
        used_defaults.append("controller.s_d/gamma, vehicle.g (unreadable)")
        s_d_arr = np.asarray(ControllerConfig().s_d, dtype=float)
        gamma, g = ControllerConfig().gamma, VehicleConfig().g
    if used_defaults:
        extra.append("the summary has no " + ", ".join(f"config.{k}" for k in used_defaults)
                     + ": the plots' reference lines use the default configuration")
    return gamma, s_d_arr, g


def _run(name: str, df: pd.DataFrame | None, summary: Mapping[str, Any] | None,
         diverged_at_s: float | None = None) -> PN.Run:
    d = df if isinstance(df, pd.DataFrame) else pd.DataFrame()
    summ = summary if isinstance(summary, Mapping) else {}
    t0 = None
    if "stamp_ns" in d.columns and len(d) and d["stamp_ns"].dtype.kind in "iu":
        t0 = int(d["stamp_ns"].iloc[0])
    div = diverged_at_s if diverged_at_s is not None else PN.diverged_at(summ, d)
    return PN.Run(name=name, df=d, t=PN.time_axis(d), summary=summ, diverged_at_s=div, t0_ns=t0)


def time_label(run: PN.Run) -> str:
    """The time axis' label: t = 0 at the first replayed step (the controller's origin: M_b
    and every time in the summary count from it) and, when the traces or the summary tell,
    where that is on the log's clock (seconds since the log's first message: ``quadlog
    detect``'s t_s and the flight phases), so that a time read there maps onto the charts."""
    off = PN.log_offset_s(run)
    if off is None:
        return PN.TIME_LABEL
    return f"t [s] from the first replayed step (= log time - {off:.3f} s)"


def filter_line(summary: Mapping[str, Any], df: pd.DataFrame) -> str:
    """One line for the Estimation section when no Kalman filter ran in this replay."""
    src = get(summary, "state_source")
    if "kf_nis" in df.columns or src in FILTER_SOURCES:
        return ""
    what = {"logged": "the onboard estimate as logged", "mocap": "OptiTrack truth"}.get(
        str(src), "no filter")
    return (f"No Kalman filter ran in this replay: the state source is {src or 'unknown'} "
            f"({what}); innovations, NIS and covariance exist for the vision and detections "
            "sources only.")


def render_report(summary: Mapping[str, Any] | None, traces: pd.DataFrame | None, *,
                  extras: Mapping[str, Any] | None = None,
                  budget_bytes: int = PN.DATA_BUDGET_BYTES) -> str:
    """The report as one HTML string (see :func:`write_report`)."""
    summary = summary if isinstance(summary, Mapping) else {}
    # (the replay passes a DataFrame of file-backed columns, quadlog._spill)
    df = traces if isinstance(traces, pd.DataFrame) else pd.DataFrame()
    extra: list[str] = []
    gamma, s_d, g = _reference(summary, extra)
    run = _run(_log_name(summary), df, summary)
    cfg = get(summary, "config", {})
    ctx = PN.Ctx(runs=[run], gamma_m=gamma, s_d_m=s_d, g_mps2=g,
                 config=cfg if isinstance(cfg, Mapping) else {}, extras=dict(extras or {}),
                 time_label=time_label(run))
    built = PN.build(ctx, budget_bytes=budget_bytes)
    if len(df) == 0:
        extra.append("the traces are empty: the replay produced no steps, so nothing is plotted")
    if "t_s" not in df.columns and len(df):
        extra.append("traces have no t_s column: plots use "
                     + ("stamp_ns" if "stamp_ns" in df.columns else "the step index"))
    if run.diverged_at_s is not None:
        extra.append(f"the run diverged at t = {run.diverged_at_s:.3f} s: everything after it is "
                     "shaded in the plots and is not a valid replay of the flight")
    n = len(df)
    name = _log_name(summary)
    blocks: dict[str, list[str]] = {
        "summary": ['<div class="summary-grid"><div>' + SC._verdicts(summary)
                    + "</div><div>" + SC._key_figures(summary) + "</div></div>",
                    SC._notices(summary, extra), PG.decimation_note(built, n)],
        "safety": [SC._violations(summary)],
        "control": [SC._commands_table(summary)],
        "config": [SC._config(summary)],
    }
    leads = {"estimation": filter_line(summary, df)}
    main = [PG.nav()] + [
        PG.section_html(k, t, [b for b in blocks.get(k, []) if b],
                        [p for p in PG.by_section(built.panels)[k] if not p.omit], built.spec,
                        leads.get(k, ""))
        for k, t in PG.SECTIONS]
    footer = (f"Generated by quadlog {escape(str(get(summary, 'quadlog_version', '')))} "
              f"(schema {escape(str(get(summary, 'schema', 'n/a')))}). Frames: paper world z "
              "down, body FRD; altitudes are shown positive up (-s_z). Charts: uPlot 1.6.32 "
              "(MIT), inlined.")
    return PG.page(f"quadlog replay: {name}", SC._header(summary, n), main, built.spec, footer)


def atomic_write(target: Path, text: str, what: str) -> Path:
    """Write ``text`` to a temporary name beside ``target`` and rename it into place."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise QuadlogError(f"cannot create the {what} folder: {err.strerror}",
                           path=target.parent) from None
    try:
        fd, tmp = tempfile.mkstemp(prefix=".report-", suffix=".html", dir=target.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it owner-only; a report is meant to be shared
        os.replace(tmp, target)
    except OSError as err:
        raise QuadlogError(f"cannot write the {what}: {err.strerror}", path=target) from None
    return target


def write_report(out_dir: str | os.PathLike[str], summary: Mapping[str, Any] | None,
                 traces: pd.DataFrame | None, *, extras: Mapping[str, Any] | None = None,
                 budget_bytes: int = PN.DATA_BUDGET_BYTES) -> Path:
    """Write ``out_dir/report.html`` and return its path.

    Args:
        out_dir: output folder (created when missing).
        summary: the summary.json dict (docs/INTERFACES.md); any key may be missing or null.
        traces: one row per replay step (docs/INTERFACES.md "Traces"); may be empty or None.
        extras: what the replay computed beside the traces: ``"spectra"`` (the raw-IMU PSD of
            :func:`quadlog.report.spectra.imu_spectra`), ``"imu"`` (``stamp_ns``, ``gyro``,
            ``accel`` arrays at the IMU's rate, drawn as raw-sensor panels), ``"mixer"``
            (``{"allocation": (4, 4) motor thrusts per (f, tau), "motor_thrust_max": N}``, the
            simulator's quad-X mixer) and ``"frames"`` (camera frames with detected corners,
            :mod:`quadlog.report.frames`). Panels whose extra is absent say so.
        budget_bytes: size budget of the embedded chart data.

    The file is written to a temporary name and renamed, so a crash never leaves half a
    report. Raises :class:`~quadlog.errors.QuadlogError` when the folder cannot be written.
    """
    text = render_report(summary, traces, extras=extras, budget_bytes=budget_bytes)
    return atomic_write(Path(out_dir) / REPORT_NAME, text, "report")
