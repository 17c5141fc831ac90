"""The report's panels: a registry of small functions, each declaring what it draws.

A panel function takes the :class:`Ctx` (the runs: traces, summary, divergence time, plus the
extras the replay hands over: raw-IMU spectra, camera frames) and returns a :class:`Panel`:
charts of series (how to get each series from a run), reference lines, shaded intervals, or
ready HTML (tables, an SVG, images). Adding a panel is adding one function decorated with
:func:`panel`. A chart is drawn only when one of its series has data in some run; a panel none
of whose charts has data is listed as "not available" with the reason, so every panel of every
log is accounted for.

The same panels draw one run (report.html) or several overlaid (the what-if comparison: logged,
baseline re-flight, candidates): with several runs each run has its own colour and each series
of a chart its own dash. :func:`build` turns the panels into the JSON the page's script
(``report.js``, with the vendored uPlot) draws:

* time series are decimated for drawing by min/max per bin on a grid shared by a run's series
  (each bin keeps its smallest and largest sample, in their order, so a peak or a minimum
  clearance is never hidden); the bin count is as large as the size budget allows, and a log
  short enough is embedded at full resolution, so zooming shows every sample;
* values travel as base64 little-endian float32 (time as float64): a fifth of the size of JSON
  numbers and decoded without parsing;
* events (minimum clearance, first CBF activation, divergence, settling) are vertical markers
  on every time chart; a diverged run is shaded after its divergence time and its legend says
  so.

Frames: traces are in the paper's frames (world z down, body FRD); altitudes are drawn positive
up (-s_z, ERRATA).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from quadlog.report.decimate import (  # noqa: F401 - re-exported
    b64,
    bins_for,
    envelope,
    intervals,
    minmax,
    minmax_grid,
)
from quadlog.report.fmt import get
from quadlog.report.model import (  # noqa: F401 - re-exported
    C_BLUE,
    C_DANGER,
    C_GREEN,
    C_GREY,
    C_ORANGE,
    C_PURPLE,
    C_RED,
    C_SKY,
    C_TRUTH,
    C_YELLOW,
    DATA_BUDGET_BYTES,
    MIN_BINS,
    PHASE_COLOURS,
    PHASE_LABELS,
    RUN_COLOURS,
    TIME_LABEL,
    XYZ,
    Chart,
    Ctx,
    Getter,
    Panel,
    Run,
    Series,
    Shade,
    _cache,
    _norm_diff,
    _pick,
    _rot,
    axes_vs_truth,
    c,
    col,
    diff,
    euler_deg,
    has,
    motor_thrusts,
    neg,
    time_axis,
    xyz_series,
)

PanelFn = Callable[[Ctx], Panel]
PANELS: list[PanelFn] = []


def panel(fn: PanelFn) -> PanelFn:
    """Register a panel (reading order = definition order)."""
    PANELS.append(fn)
    return fn


# ---------------------------------------------------------------------------------------------
# building the page's data


@dataclass
class Built:
    """What html.py embeds: ``spec`` (JSON-able) and the drawn/missing panels."""

    spec: dict[str, Any]
    panels: list[Panel]
    decimated: bool
    points: int


def log_offset_s(run: Run) -> float | None:
    """Seconds from the log's start to the run's t = 0: the median of ``t_log_s - t`` (traces'
    ``t_log_s``, quadlog.replay.sink), else from ``log_ns`` and the summary's
    ``log.start_ns``; None when neither is there."""
    tl = col(run.df, "t_log_s")
    if tl is None:
        start = get(run.summary, "log.start_ns")
        ln = col(run.df, "log_ns")
        if ln is None or not isinstance(start, int) or isinstance(start, bool):
            return None
        tl = (ln - float(start)) * 1e-9
    d = tl - run.t
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else None


def phase_bands(run: Run) -> dict[str, Any] | None:
    """The flight's phases (summary ``phases``: on the log's clock) on the run's time axis:
    ``spans`` [start, end, phase] and ``modes`` [start, end, mode], for the band at the top of
    every time chart; None when the summary has no phases or the offset is unknown."""
    ph = get(run.summary, "phases")
    if not isinstance(ph, Mapping):
        return None
    off = log_offset_s(run)
    if off is None:
        return None

    def num(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    spans = [[float(sp["start_s"]) - off, float(sp["end_s"]) - off, str(sp.get("phase"))]
             for sp in ph.get("spans") or [] if isinstance(sp, Mapping)
             and num(sp.get("start_s")) and num(sp.get("end_s"))]
    modes = [[float(m["start_s"]) - off, float(m["end_s"]) - off, str(m.get("mode"))]
             for m in ph.get("modes") or [] if isinstance(m, Mapping)
             and num(m.get("start_s")) and num(m.get("end_s"))]
    if not spans and not modes:
        return None
    return {"spans": spans, "modes": modes, "source": str(ph.get("source") or ""),
            "colors": PHASE_COLOURS}


def _events(run: Run) -> list[dict[str, Any]]:
    """Event markers of a run: (t, short label, colour)."""
    s = run.summary
    ev: list[dict[str, Any]] = []

    def add(t: Any, label: str, colour: str) -> None:
        if isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t):
            ev.append({"t": float(t), "label": label, "color": colour})

    add(get(s, "safety.min_clearance_time_s"), "min clearance", C_DANGER)
    act = col(run.df, "cbf_active")
    if act is not None and (act > 0.5).any():
        add(float(run.t[int(np.argmax(act > 0.5))]), "CBF on", C_PURPLE)
    add(get(s, "tracking.settling_time_s"), "settled", C_GREEN)
    # the first time recomputed and logged commands differ by more than the replay tolerance
    fd = [v for v in [get(s, "commands.thrust.first_divergence_s"),
                      *(get(s, "commands.torque.first_divergence_s") or [])]
          if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    if fd:
        add(min(fd), "commands differ", C_ORANGE)
    add(run.diverged_at_s, "diverged", "#000000")
    return ev


def diverged_at(summary: Mapping[str, Any], df: pd.DataFrame | None = None) -> float | None:
    """The time [s] a run diverged, when its summary or traces say so: ``diverged_at_s``,
    ``commands.diverged_t_s`` or ``diverged_t_s`` in the summary, else the first true row of
    a ``diverged`` trace column."""
    for k in ("diverged_at_s", "commands.diverged_t_s", "diverged_t_s", "sim.diverged_at_s"):
        v = get(summary, k)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            return float(v)
    if df is not None and "diverged" in df.columns and len(df):
        m = col(df, "diverged")
        if m is not None and (m > 0.5).any():
            return float(time_axis(df)[int(np.argmax(m > 0.5))])
    return None


def build(ctx: Ctx, *, budget_bytes: int = DATA_BUDGET_BYTES) -> Built:
    """Evaluate every registered panel on every run and pack the charts' data."""
    from quadlog.report import model

    model.COL_CACHE.clear()
    model.COL_CACHE_ON[0] = True
    try:
        return _build(ctx, budget_bytes)
    finally:
        model.COL_CACHE_ON[0] = False
        model.COL_CACHE.clear()


def _build(ctx: Ctx, budget_bytes: int) -> Built:
    panels: list[Panel] = []
    for fn in PANELS:
        try:
            p = fn(ctx)
        except Exception as err:  # noqa: BLE001 - a bad panel must not lose the report
            name = (fn.__doc__ or fn.__name__).strip().splitlines()[0]
            p = Panel(id="plot-" + fn.__name__.removeprefix("panel_").replace("_", "-"),
                      title=name, caption="",
                      missing=f"could not be drawn: {type(err).__name__}: {err}")
        panels.append(p)

    # pass 1: evaluate every series on every run (full resolution) to know which are drawn
    # and on which x (runs' x arrays by identity); only whether each is drawn is kept: pass 2
    # evaluates it again, so that one series at a time is held, not every one (the copies of
    # every column held at once were the replay's memory peak: +626 MB for a 60 min log)
    Ev = list[list[tuple[int, list[bool]]]]  # chart -> run -> (x id, drawn per series)
    evaluated: list[Ev] = []
    n_cols: dict[tuple[int, int], int] = {}  # (run, x id) -> columns on that x
    xs: dict[tuple[int, int], np.ndarray] = {}
    from quadlog._heap import trim_heap

    for p in panels:
        trim_heap()  # the previous panel's series, and the pages of the columns it read
        pe: Ev = []
        for ch in p.charts:
            ce: list[tuple[int, list[bool]]] = []
            for ri, run in enumerate(ctx.runs):
                x = run.t if ch.x is None else ch.x(run)
                xa = None if x is None else np.asarray(x, dtype=float)
                xid = 0 if ch.x is None or xa is None else id(xa)
                ys: list[bool] = []
                for s in ch.series:
                    y = s.get(run) if xa is not None and len(xa) else None
                    if y is not None:
                        y = np.asarray(y, dtype=float)
                        if xa is None or y.shape != xa.shape or not np.isfinite(y).any():
                            y = None
                    ys.append(y is not None)
                    if y is not None and xa is not None:
                        xs.setdefault((ri, xid), xa)
                        n_cols[(ri, xid)] = n_cols.get((ri, xid), 0) + (3 if s.envelope else 1)
                ce.append((xid, ys))
            pe.append(ce)
        evaluated.append(pe)

    total_cols = sum(n_cols.values()) or 1
    # points per column the budget allows (float32 in base64: 16/3 bytes a point)
    per_col = int(budget_bytes * 3 / 16 / total_cols)
    grids: dict[tuple[int, int], tuple[int, str]] = {}  # -> (bin width, x key)
    runs_data: list[dict[str, Any]] = [
        {"name": r.name, "cols": {}, "diverged_at_s": r.diverged_at_s, "events": _events(r),
         "color": RUN_COLOURS[i % len(RUN_COLOURS)] if len(ctx.runs) > 1 else None,
         "phases": phase_bands(r)}
        for i, r in enumerate(ctx.runs)]
    decimated = False
    points = 0
    for (ri, xid), xa in xs.items():
        n = len(xa)
        w = 1 if n <= per_col else bins_for(n, max(per_col // 2, MIN_BINS))[0]
        decimated |= w > 1
        key = f"x{len(grids)}"
        grids[(ri, xid)] = (w, key)
        xv = xa if w == 1 else minmax_grid(xa, w)
        runs_data[ri]["cols"][key] = b64(xv, "<f8")
        points += len(xv)

    charts_spec: list[dict[str, Any]] = []
    ncol = 0
    for p, pe in zip(panels, evaluated, strict=True):
        trim_heap()  # the previous panel's series, and the pages of the columns it read
        drawn_any = False
        p_charts: list[dict[str, Any]] = []
        for ch, ce in zip(p.charts, pe, strict=True):
            series_spec: list[dict[str, Any]] = []
            order = sorted(range(len(ch.series)), key=lambda i: ch.series[i].truth)  # truth last
            for si in order:
                s = ch.series[si]
                per_run: dict[str, Any] = {}
                for ri, (xid, ys) in enumerate(ce):
                    if not ys[si]:
                        continue
                    y = np.asarray(s.get(ctx.runs[ri]), dtype=float)  # as pass 1 had it
                    w, xkey = grids[(ri, xid)]
                    keys = []
                    arrs: tuple[np.ndarray, ...]
                    if s.envelope:
                        arrs = envelope(y, w) if w > 1 else (y, y, y)
                    else:
                        arrs = (minmax(y, w) if w > 1 else y,)
                    for a in arrs:
                        k = f"c{ncol}"
                        ncol += 1
                        runs_data[ri]["cols"][k] = b64(a)
                        keys.append(k)
                    per_run[str(ri)] = {"x": xkey, "y": keys}
                if per_run:
                    series_spec.append({"label": s.label, "color": s.color, "dash": s.dash,
                                        "width": s.width, "truth": s.truth,
                                        "envelope": s.envelope, "step": s.step,
                                        "sparse": s.sparse,
                                        "runs": per_run})
            if not series_spec:
                continue
            drawn_any = True
            shades: list[dict[str, Any]] = []
            for sh in ch.shades:
                for ri, run in enumerate(ctx.runs):
                    m = sh.get(run) if ch.x is None else None
                    if m is None:
                        continue
                    iv = intervals(run.t, m)
                    if iv:
                        shades.append({"label": sh.label + (f" ({run.name})" if len(ctx.runs) > 1
                                                            else ""),
                                       "color": sh.color, "run": ri, "iv": iv})
            p_charts.append({"ylabel": ch.ylabel,
                             "xlabel": ctx.time_label if ch.x is None
                             or ch.xlabel == TIME_LABEL else ch.xlabel,
                             "series": series_spec,
                             "refs": [{"y": y, "label": lb, "color": cl} for y, lb, cl in ch.refs
                                      if math.isfinite(y)],
                             "shades": shades, "log": ch.log, "height": ch.height,
                             "sync": ch.sync, "time": ch.x is None or ch.sync == "t",
                             "ylim": list(ch.ylim) if ch.ylim else None})
        if p.charts and not drawn_any and p.missing is None and p.html is None:
            p.missing = _missing_reason(p)
        if p_charts:
            charts_spec.append({"panel": p.id, "charts": p_charts})
    if runs_data:  # the log's warnings and errors, marked on every time chart
        from quadlog.report.panels_sensors import LEVEL_COLOURS, message_marks

        marks = message_marks(ctx)
        if marks:
            runs_data[0]["messages"] = marks
            runs_data[0]["level_colors"] = {str(k): v for k, v in LEVEL_COLOURS.items()}
    spec = {"runs": runs_data, "panels": charts_spec}
    return Built(spec=spec, panels=panels, decimated=decimated, points=points)


def _missing_reason(p: Panel) -> str:
    labels = [s.label for ch in p.charts for s in ch.series]
    return "no data in the traces for " + ", ".join(dict.fromkeys(labels))[:300]


# the panels register themselves on import (reading order within a section = import order)
from quadlog.report import panels_flight, panels_sensors  # noqa: E402, F401
