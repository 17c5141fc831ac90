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

import base64
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from html import escape
from typing import Any

import numpy as np
import pandas as pd

# Okabe-Ito palette: distinguishable with the common colour-vision deficiencies and in print.
C_BLUE, C_ORANGE, C_GREEN, C_RED = "#0072B2", "#E69F00", "#009E73", "#D55E00"
C_PURPLE, C_SKY, C_YELLOW, C_GREY = "#CC79A7", "#56B4E9", "#C9B400", "#555555"
C_DANGER = "#B2182B"
C_TRUTH = "#111111"
XYZ = (C_BLUE, C_ORANGE, C_GREEN)
RUN_COLOURS = ("#333333", C_BLUE, C_RED, C_GREEN, C_PURPLE, C_ORANGE, C_SKY, "#8C564B")

#: size budget of the embedded series [bytes of base64], about 2.3 MB: with the page, uPlot
#: and the tables a 60 s log stays below the 3 MB report target
DATA_BUDGET_BYTES = 2_300_000
#: never fewer min/max bins per series than this (about two per pixel column of a chart)
MIN_BINS = 800


# ---------------------------------------------------------------------------------------------
# data model


@dataclass
class Run:
    """One run drawn in the panels: its traces and time axis [s], summary and divergence."""

    name: str
    df: pd.DataFrame
    t: np.ndarray
    summary: Mapping[str, Any]
    diverged_at_s: float | None = None
    t0_ns: int | None = None  # stamp of the first step (raw-sensor extras are relative to it)


Getter = Callable[[Run], "np.ndarray | None"]


@dataclass
class Series:
    """One line. ``get(run)`` gives its values on the run's x (None: not in this run).

    ``truth``: drawn after the estimates, dark and dashed, so that it stays visible over them;
    ``envelope``: the per-bin mean as the line and the min/max as a light band (a chattering
    signal does not fill the panel); ``step``: drawn as steps (counts, flags)."""

    label: str
    get: Getter
    color: str
    dash: bool = False
    width: float = 1.25
    truth: bool = False
    envelope: bool = False
    step: bool = False


@dataclass
class Shade:
    """Intervals where ``get(run)`` (a boolean mask on the run's steps) is true."""

    label: str
    get: Getter
    color: str


@dataclass
class Chart:
    ylabel: str
    series: list[Series]
    refs: list[tuple[float, str, str]] = field(default_factory=list)  # (y, label, colour)
    shades: list[Shade] = field(default_factory=list)
    log: bool = False
    height: int = 210
    #: x of the chart: None = the run's step time; else a getter of its own x (raw IMU time,
    #: frequency), and ``xlabel`` names it
    x: Getter | None = None
    xlabel: str = "t [s] (since the first replayed step)"
    sync: str = "t"  # charts with the same key share the cursor and the zoom
    ylim: tuple[float | None, float | None] | None = None


@dataclass
class Panel:
    id: str
    title: str
    caption: str
    charts: list[Chart] = field(default_factory=list)
    html: str | None = None
    missing: str | None = None
    notes: list[str] = field(default_factory=list)


@dataclass
class Ctx:
    runs: list[Run]
    gamma_m: float
    s_d_m: np.ndarray
    g_mps2: float
    config: Mapping[str, Any]
    extras: Mapping[str, Any] = field(default_factory=dict)

    @property
    def summary(self) -> Mapping[str, Any]:
        return self.runs[0].summary if self.runs else {}


PanelFn = Callable[[Ctx], Panel]
PANELS: list[PanelFn] = []


def panel(fn: PanelFn) -> PanelFn:
    """Register a panel (reading order = definition order)."""
    PANELS.append(fn)
    return fn


# ---------------------------------------------------------------------------------------------
# data access


def col(df: pd.DataFrame, name: str) -> np.ndarray | None:
    """Column ``name`` as float64, or None when absent, empty or entirely NaN/non-numeric."""
    if name not in df.columns or len(df) == 0:
        return None
    s = df[name]
    if s.dtype == np.float64:
        a = s.to_numpy()
    else:
        if s.dtype == object:
            s = s.map(lambda v: float(v) if isinstance(v, (bool, np.bool_)) else v)
        a = pd.to_numeric(s, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    if not np.isfinite(a).any():
        return None
    return a


def c(name: str) -> Getter:
    return lambda r: col(r.df, name)


def neg(name: str) -> Getter:
    def g(r: Run) -> np.ndarray | None:
        a = col(r.df, name)
        return None if a is None else -a
    return g


def diff(a: str, b: str) -> Getter:
    def g(r: Run) -> np.ndarray | None:
        x, y = col(r.df, a), col(r.df, b)
        return None if x is None or y is None else x - y
    return g


def has(r: Run, *names: str) -> bool:
    return all(n in r.df.columns for n in names)


def time_axis(df: pd.DataFrame) -> np.ndarray:
    """``t_s``; else ``stamp_ns`` from its first value; else the row index."""
    t = col(df, "t_s")
    if t is None and "stamp_ns" in df.columns and len(df):
        ns = pd.to_numeric(df["stamp_ns"], errors="coerce").to_numpy(dtype=float)
        if np.isfinite(ns).any():
            t = (ns - np.nanmin(ns)) * 1e-9
    return t if t is not None else np.arange(len(df), dtype=float)


def intervals(t: np.ndarray, mask: np.ndarray, *, max_count: int = 300
              ) -> list[tuple[float, float]]:
    """[start, end] times where ``mask`` is true (NaN = false); an interval ends at the first
    false sample after it. Neighbours are merged (the gap doubled) until at most ``max_count``
    remain: a chart cannot show more."""
    m = np.asarray(mask, dtype=float)
    m = np.where(np.isfinite(m), m, 0.0) > 0.5
    if len(m) == 0 or not m.any():
        return []
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    t_end = t[np.minimum(ends, len(t) - 1)]
    spans = list(zip(t[starts].tolist(), t_end.tolist(), strict=True))
    span = float(t[-1] - t[0]) if len(t) > 1 else 1.0
    gap = span / 2000.0
    while True:
        merged: list[tuple[float, float]] = []
        for a, b in spans:
            if merged and a - merged[-1][1] <= gap:
                merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
            else:
                merged.append((a, b))
        if len(merged) <= max_count:
            return merged
        gap *= 2.0
        spans = merged


def bins_for(n: int, bins: int) -> tuple[int, int]:
    """(bin width, number of bins) of ``n`` samples in at most ``bins`` bins."""
    w = max(1, math.ceil(n / max(bins, 1)))
    return w, math.ceil(n / w)


def minmax_grid(t: np.ndarray, w: int) -> np.ndarray:
    """The x of :func:`minmax`: each bin's first and last sample time."""
    n = len(t)
    nb = math.ceil(n / w)
    start = np.arange(nb) * w
    end = np.minimum(start + w - 1, n - 1)
    return np.stack([t[start], t[end]], axis=1).ravel()


def _binned(y: np.ndarray, w: int) -> np.ndarray:
    n = len(y)
    nb = math.ceil(n / w)
    return np.concatenate([y.astype(np.float64, copy=False),
                           np.full(nb * w - n, np.nan)]).reshape(nb, w)


def minmax(y: np.ndarray, w: int) -> np.ndarray:
    """Min/max decimation on :func:`minmax_grid`: two values per bin of ``w`` samples, its
    smallest and largest finite value in the order they occur (NaN for an all-NaN bin, so the
    line breaks there). Every extreme of ``y`` is kept."""
    yp = _binned(y, w)
    finite = np.isfinite(yp)
    lo = np.where(finite, yp, np.inf).argmin(axis=1)
    hi = np.where(finite, yp, -np.inf).argmax(axis=1)
    rows = np.arange(len(yp))
    first = yp[rows, np.minimum(lo, hi)]
    second = yp[rows, np.maximum(lo, hi)]
    out = np.stack([first, second], axis=1)
    out[~finite.any(axis=1)] = np.nan
    return out.ravel()


def envelope(y: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, min, max) per bin, each repeated twice to sit on :func:`minmax_grid`."""
    yp = _binned(y, w)
    finite = np.isfinite(yp)
    cnt = finite.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(finite, yp, 0.0).sum(axis=1) / cnt
    lo = np.where(finite, yp, np.inf).min(axis=1)
    hi = np.where(finite, yp, -np.inf).max(axis=1)
    none = cnt == 0
    mean[none] = lo[none] = hi[none] = np.nan
    return tuple(np.repeat(a, 2) for a in (mean, lo, hi))  # type: ignore[return-value]


def b64(a: np.ndarray, dtype: str = "<f4") -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


# ---------------------------------------------------------------------------------------------
# building the page's data


@dataclass
class Built:
    """What html.py embeds: ``spec`` (JSON-able) and the drawn/missing panels."""

    spec: dict[str, Any]
    panels: list[Panel]
    decimated: bool
    points: int


def _events(run: Run) -> list[dict[str, Any]]:
    """Event markers of a run: (t, short label, colour)."""
    from quadlog.report.html import get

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
    from quadlog.report.html import get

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

    # pass 1: evaluate every series on every run (full resolution); runs' x arrays by identity
    Ev = list[list[tuple[int, list["np.ndarray | None"]]]]  # chart -> run -> (x id, ys)
    evaluated: list[Ev] = []
    n_cols: dict[tuple[int, int], int] = {}  # (run, x id) -> columns on that x
    xs: dict[tuple[int, int], np.ndarray] = {}
    for p in panels:
        pe: Ev = []
        for ch in p.charts:
            ce: list[tuple[int, list[np.ndarray | None]]] = []
            for ri, run in enumerate(ctx.runs):
                x = run.t if ch.x is None else ch.x(run)
                xa = None if x is None else np.asarray(x, dtype=float)
                xid = 0 if ch.x is None or xa is None else id(xa)
                ys: list[np.ndarray | None] = []
                for s in ch.series:
                    y = s.get(run) if xa is not None and len(xa) else None
                    if y is not None:
                        y = np.asarray(y, dtype=float)
                        if xa is None or y.shape != xa.shape or not np.isfinite(y).any():
                            y = None
                    ys.append(y)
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
         "color": RUN_COLOURS[i % len(RUN_COLOURS)] if len(ctx.runs) > 1 else None}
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
        drawn_any = False
        p_charts: list[dict[str, Any]] = []
        for ch, ce in zip(p.charts, pe, strict=True):
            series_spec: list[dict[str, Any]] = []
            order = sorted(range(len(ch.series)), key=lambda i: ch.series[i].truth)  # truth last
            for si in order:
                s = ch.series[si]
                per_run: dict[str, Any] = {}
                for ri, (xid, ys) in enumerate(ce):
                    y = ys[si]
                    if y is None:
                        continue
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
            p_charts.append({"ylabel": ch.ylabel, "xlabel": ch.xlabel, "series": series_spec,
                             "refs": [{"y": y, "label": lb, "color": cl} for y, lb, cl in ch.refs
                                      if math.isfinite(y)],
                             "shades": shades, "log": ch.log, "height": ch.height,
                             "sync": ch.sync, "time": ch.x is None or ch.sync == "t",
                             "ylim": list(ch.ylim) if ch.ylim else None})
        if p.charts and not drawn_any and p.missing is None and p.html is None:
            p.missing = _missing_reason(p)
        if p_charts:
            charts_spec.append({"panel": p.id, "charts": p_charts})
    spec = {"runs": runs_data, "panels": charts_spec}
    return Built(spec=spec, panels=panels, decimated=decimated, points=points)


def _missing_reason(p: Panel) -> str:
    labels = [s.label for ch in p.charts for s in ch.series]
    return "no data in the traces for " + ", ".join(dict.fromkeys(labels))[:300]


# ---------------------------------------------------------------------------------------------
# helpers for panels


def xyz_series(base: str, *, truth: str | None = None, envelope: bool = False,
               label: str | None = None) -> list[Series]:
    out = []
    for i, a in enumerate("xyz"):
        out.append(Series(f"{label or base}_{a}", c(f"{base}_{a}"), XYZ[i], envelope=envelope))
    if truth:
        for i, a in enumerate("xyz"):
            out.append(Series(f"{truth}_{a} (truth)", c(f"{truth}_{a}"), XYZ[i], dash=True,
                              width=1.2, truth=True))
    return out


def axes_vs_truth(ylabel: str, est: str, truth: str, truth_label: str | None = None
                  ) -> list[Chart]:
    """One chart per axis: the estimate ``<est>_<a>`` in the axis colour against its truth
    ``<truth>_<a>`` (dark dashed on top, labelled ``<truth_label>_<a> (truth)``); ``ylabel``
    a format with ``{a}``."""
    return [Chart(ylabel.format(a=a),
                  [Series(f"{est}_{a}", c(f"{est}_{a}"), XYZ[i]),
                   Series(f"{truth_label or truth}_{a} (truth)", c(f"{truth}_{a}"), C_TRUTH,
                          dash=True, width=1.2, truth=True)], height=170)
            for i, a in enumerate("xyz")]


def _rot(r: Run, base: str) -> np.ndarray | None:
    cols = [f"{base}_{i}{j}" for i in range(3) for j in range(3)]
    if not has(r, *cols):
        return None
    return r.df[cols].to_numpy(dtype=float).reshape(-1, 3, 3)


def euler_deg(base: str, axis: int) -> Getter:
    """Roll / pitch / yaw [deg] (ZYX) of the rotation ``base`` (body FRD -> world, z down);
    yaw unwrapped."""
    def g(r: Run) -> np.ndarray | None:
        R = _rot(r, base)
        if R is None:
            return None
        if axis == 0:
            a = np.arctan2(R[:, 2, 1], R[:, 2, 2])
        elif axis == 1:
            a = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
        else:
            a = np.arctan2(R[:, 1, 0], R[:, 0, 0])
            ok = np.isfinite(a)
            if ok.any():
                a[ok] = np.unwrap(a[ok])
        return np.degrees(a)
    return g


def motor_thrusts(allocation: Any, f: str, tau: str) -> Callable[[Run], np.ndarray | None]:
    """(n, 4) per-motor thrusts [N] = ``allocation`` (4, 4) @ (f, tau_x, tau_y, tau_z), or None.

    The allocation is the vehicle's mixer inverse, handed over by the caller (the replay
    passes the simulator's quad-X mixer, quadlog.sim.plant.QuadXMixer.A_inv: one
    implementation; the report, an I/O module, does not import the simulator)."""
    A = None if allocation is None else np.asarray(allocation, dtype=float)

    def g(r: Run) -> np.ndarray | None:
        if A is None or A.shape != (4, 4) or not has(r, f, f"{tau}_x", f"{tau}_y", f"{tau}_z"):
            return None
        w = r.df[[f, f"{tau}_x", f"{tau}_y", f"{tau}_z"]].to_numpy(dtype=float)
        return w @ A.T
    return g


def _cache(fn: Callable[[Run], np.ndarray | None]) -> Callable[[Run], np.ndarray | None]:
    memo: dict[int, np.ndarray | None] = {}

    def g(r: Run) -> np.ndarray | None:
        if id(r) not in memo:
            memo[id(r)] = fn(r)
        return memo[id(r)]
    return g


def _pick(fn: Callable[[Run], np.ndarray | None], j: int) -> Getter:
    return lambda r: None if (a := fn(r)) is None else a[:, j]


def _norm_diff(a: str, b: str) -> Getter:
    def g(r: Run) -> np.ndarray | None:
        if not has(r, *(f"{a}_{k}" for k in "xyz"), *(f"{b}_{k}" for k in "xyz")):
            return None
        d = r.df[[f"{b}_{k}" for k in "xyz"]].to_numpy(float) - \
            r.df[[f"{a}_{k}" for k in "xyz"]].to_numpy(float)
        return np.sqrt((d ** 2).sum(axis=1))
    return g


# ---------------------------------------------------------------------------------------------
# the panels, in reading order


@panel
def panel_altitude(ctx: Ctx) -> Panel:
    """Relative altitude above the target."""
    g = ctx.gamma_m
    sdz = float(-ctx.s_d_m[2])

    def inside(r: Run) -> np.ndarray | None:
        sz = col(r.df, "s_true_z")
        sz = sz if sz is not None else col(r.df, "s_z")
        return None if sz is None else np.abs(sz) < g

    return Panel("plot-altitude", "Relative altitude above the target",
                 f"Height above the target -s_z (ERRATA: positive up): estimate, and truth "
                 f"(dark, dashed, drawn on top). Dotted: desired -s_d_z = {sdz:g} m; red: the "
                 f"collision radius gamma = {g:g} m (eq. 40); shaded where |s_z| < gamma "
                 f"(h(s) < 0, a safety violation; on truth when the log has it).",
                 [Chart("height above target [m]",
                        [Series("-s_z (estimate)", neg("s_z"), C_BLUE),
                         Series("-s_z (truth)", neg("s_true_z"), C_TRUTH, dash=True, width=1.2,
                                truth=True)],
                        refs=[(sdz, "-s_d_z", C_ORANGE), (g, "gamma", C_DANGER)],
                        shades=[Shade("|s_z| < gamma", inside, C_DANGER)], height=260)])


@panel
def panel_clearance(ctx: Ctx) -> Panel:
    """Clearance |s_z| - gamma."""
    return Panel("plot-clearance", "Clearance |s_z| - gamma",
                 "The safety margin of (40): >= 0 is safe. Estimate and truth (dark, dashed).",
                 [Chart("clearance [m]",
                        [Series("clearance (estimate)", c("clearance_m"), C_BLUE),
                         Series("clearance (truth)", c("clearance_true_m"), C_TRUTH, dash=True,
                                width=1.5, truth=True)],
                        refs=[(0.0, "0", C_DANGER)])])


@panel
def panel_u_z(ctx: Ctx) -> Panel:
    """Translational control on z."""
    return Panel("plot-u-z", "Translational control on z: nominal U_z and safe U_c_z",
                 f"World frame, z down: U_z < 0 pushes up; hover is U_z = -g = "
                 f"{-ctx.g_mps2:g} m/s^2. U is the nominal law (23), U_c the CBF-QP output (43); "
                 "shaded where the CBF constraint is active.",
                 [Chart("U_z [m/s^2] (z down)",
                        [Series("U_z (nominal, 23)", c("U_z"), C_BLUE),
                         Series("U_c_z (after CBF-QP, 43)", c("U_c_z"), C_RED, dash=True)],
                        refs=[(-ctx.g_mps2, "hover -g", C_GREY)],
                        shades=[Shade("CBF active", c("cbf_active"), C_PURPLE)])])


@panel
def panel_relative_position(ctx: Ctx) -> Panel:
    """Relative position s, estimate and truth."""
    return Panel("plot-relative-position", "Relative position s = p - p_t: estimate vs truth",
                 "World frame (z down). Solid: the state estimate the controller used; dark "
                 "dashed, on top: mocap / simulator truth.",
                 [Chart(f"s_{a} [m]", [Series(f"s_{a}", c(f"s_{a}"), XYZ[i]),
                                       Series(f"s_true_{a} (truth)", c(f"s_true_{a}"), C_TRUTH,
                                              dash=True, width=1.5, truth=True)], height=170)
                  for i, a in enumerate("xyz")])


@panel
def panel_position_errors(ctx: Ctx) -> Panel:
    """Position errors e_p."""
    return Panel("plot-position-errors", "Position errors e_p",
                 "e_p = s - s_d (world, z down) on the replayed estimate.",
                 [Chart("e_p [m]", xyz_series("e_p"), refs=[(0.0, "", "#999999")])])


@panel
def panel_velocity(ctx: Ctx) -> Panel:
    """Relative velocity e_v, estimate and truth."""
    return Panel("plot-velocity", "Relative velocity e_v: estimate vs truth",
                 "World frame (z down); truth dark dashed on top.",
                 axes_vs_truth("e_v_{a} [m/s]", "e_v", "e_v_true"))


@panel
def panel_attitude_errors(ctx: Ctx) -> Panel:
    """Attitude errors e_R."""
    return Panel("plot-attitude-errors", "Attitude errors e_R",
                 "e_R (eq. 29, body FRD) between the IMU attitude and R_d of (25). Line: mean "
                 "per drawing bin; light band: min..max in the bin, so chatter shows as a band "
                 "instead of filling the panel (zoom in for the samples).",
                 [Chart("e_R [rad]", xyz_series("e_R", envelope=True),
                        refs=[(0.0, "", "#999999")])])


@panel
def panel_attitude_setpoints(ctx: Ctx) -> Panel:
    """Attitude setpoint vs actual, per axis."""
    names = ("roll", "pitch", "yaw")
    return Panel("plot-attitude-setpoints", "Attitude: setpoint R_d vs actual R, per axis",
                 "ZYX Euler angles of the desired attitude R_d (25) and the IMU attitude R "
                 "(body FRD to world z down), degrees; yaw unwrapped.",
                 [Chart(f"{names[k]} [deg]",
                        [Series(f"{names[k]} setpoint", euler_deg("R_d", k), C_ORANGE, dash=True),
                         Series(f"{names[k]} actual", euler_deg("R", k), C_BLUE)], height=170)
                  for k in range(3)])


@panel
def panel_rate_setpoints(ctx: Ctx) -> Panel:
    """Body rate setpoint vs actual, per axis."""
    return Panel("plot-rate-setpoints", "Body rates: setpoint Omega_d vs actual Omega, per axis",
                 "Desired body rate Omega_d (from (25) and the differentiator) against the IMU "
                 "rate Omega (body FRD).",
                 [Chart(f"Omega_{a} [rad/s]",
                        [Series(f"Omega_d_{a} setpoint", c(f"Omega_d_{a}"), C_ORANGE, dash=True),
                         Series(f"Omega_{a} actual", c(f"Omega_{a}"), C_BLUE, envelope=True)],
                        height=170) for a in "xyz"])


@panel
def panel_thrust(ctx: Ctx) -> Panel:
    """Thrust: logged vs recomputed."""
    return Panel("plot-thrust", "Thrust: logged vs recomputed",
                 "Collective thrust f (eq. 24): the logged onboard command (grey, wide) and this "
                 "replay's recomputation; below, recomputed - logged.",
                 [Chart("f [N]", [Series("f logged", c("f_log"), C_GREY, width=2.5),
                                  Series("f recomputed", c("f"), C_BLUE, dash=True)]),
                  Chart("diff [N]", [Series("f - f_log", diff("f", "f_log"), C_RED)],
                        refs=[(0.0, "", "#999999")], height=170)])


@panel
def panel_torque(ctx: Ctx) -> Panel:
    """Torque: logged vs recomputed, per axis."""
    charts = []
    for i, a in enumerate("xyz"):
        charts.append(Chart(f"tau_{a} [N m]",
                            [Series(f"tau_{a} logged", c(f"tau_log_{a}"), C_GREY, width=2.5,
                                    envelope=True),
                             Series(f"tau_{a} recomputed", c(f"tau_{a}"), XYZ[i], dash=True,
                                    envelope=True),
                             Series(f"tau_{a} - logged", diff(f"tau_{a}", f"tau_log_{a}"),
                                    C_RED, width=1.0)], height=170))
    return Panel("plot-torque", "Torque: logged vs recomputed (body FRD)",
                 "Body torques tau (eq. 35): logged command (grey, wide), recomputed (dashed) and "
                 "their difference (red). Lines: mean per drawing bin; bands: min..max in the "
                 "bin (RISE chatter shows as a band; zoom in for the samples).", charts)


@panel
def panel_motors(ctx: Ctx) -> Panel:
    """Motor thrusts and saturation."""
    from quadlog.report.html import get

    got = ctx.extras.get("mixer")
    mixer: Mapping[str, Any] = got if isinstance(got, Mapping) else {}
    tmax = mixer.get("motor_thrust_max", get(ctx.config, "vehicle.motor_thrust_max"))
    tmax = float(tmax) if isinstance(tmax, (int, float)) else float("nan")
    tmin = mixer.get("motor_thrust_min", get(ctx.config, "vehicle.motor_thrust_min"))
    tmin = float(tmin) if isinstance(tmin, (int, float)) else 0.0
    alloc = mixer.get("allocation")
    rec = _cache(motor_thrusts(alloc, "f", "tau"))
    logd = _cache(motor_thrusts(alloc, "f_log", "tau_log"))

    def direct(j: int) -> Getter:
        return lambda r: col(r.df, f"motor_{j}")

    def sat(fn: Callable[[Run], np.ndarray | None]) -> Getter:
        def g(r: Run) -> np.ndarray | None:
            if "motor_saturated" in r.df.columns:
                return col(r.df, "motor_saturated")
            T = fn(r)
            return None if T is None else np.asarray(((T < tmin) | (T > tmax)).any(axis=1))
        return g

    names = ("front-right", "back-right", "back-left", "front-left")
    series = [Series(f"motor {j + 1} ({names[j]})", direct(j), RUN_COLOURS[j + 1])
              for j in range(4)]
    series += [Series(f"T{j + 1} from the recomputed wrench", _pick(rec, j), RUN_COLOURS[j + 1])
               for j in range(4)]
    series += [Series(f"T{j + 1} from the logged wrench", _pick(logd, j), RUN_COLOURS[j + 1],
                      dash=True, width=1.0) for j in range(4)]
    missing = None
    if alloc is None and not any("motor_0" in r.df.columns for r in ctx.runs):
        missing = ("no motor outputs in the log and no mixer handed to the report (the replay "
                   "and the what-if pass the vehicle's quad-X allocation)")
    return Panel("plot-motors", "Motor thrusts and saturation",
                 f"Per-motor thrusts: logged motor outputs when the log has them, else allocated "
                 f"from the wrench (f, tau) by the simulator's quad-X mixer "
                 f"(quadlog.sim.plant.QuadXMixer: vehicle.arm_length, yaw_moment_coeff). Red "
                 f"lines: the actuator range [motor_thrust_min = {tmin:g} N, motor_thrust_max = "
                 f"{tmax:g} N]; shaded where a motor would be outside it (saturated).",
                 [Chart("motor thrust [N]", series,
                        refs=[(tmin, "T min", C_DANGER), (tmax, "T max", C_DANGER)],
                        shades=[Shade("saturated (recomputed)", sat(rec), C_DANGER)])],
                 missing=missing)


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
                        log=True, height=240)])


@panel
def panel_eta_hat(ctx: Ctx) -> Panel:
    """Lumped uncertainty estimate eta_hat."""
    return Panel("plot-eta-hat", "Lumped uncertainty estimate eta_hat vs eta_f",
                 "EEQ observer output eta_hat (eq. 13, world, z down); dark dashed on top: the "
                 "reference eta_f from mocap / truth.",
                 axes_vs_truth("eta_{a} [m/s^2]", "eta_hat", "eta_f_true", "eta_f"))


@panel
def panel_cbf(ctx: Ctx) -> Panel:
    """Safety filter: h(s), QP slack and CBF activity."""
    def h_true(r: Run) -> np.ndarray | None:
        sz = col(r.df, "s_true_z")
        return None if sz is None else sz ** 2 - ctx.gamma_m ** 2

    return Panel("plot-cbf", "Safety filter: h(s), QP slack and CBF correction",
                 "Top: barrier h(s) = s_z^2 - gamma^2 (eq. 40), safe when >= 0. Middle: slack "
                 "B - A U_c of the QP constraint A U_c <= B of (43), in m^2/s^2 (0 when the "
                 "constraint is active). Bottom: size of the correction ||U_c - U||; shaded where "
                 "the CBF is active.",
                 [Chart("h [m^2]", [Series("h(s) estimate", c("h"), C_BLUE),
                                    Series("h(s) truth", h_true, C_TRUTH, dash=True, truth=True)],
                        refs=[(0.0, "h = 0", C_DANGER)]),
                  Chart("QP slack [m^2/s^2]", [Series("slack B - A U_c", c("qp_slack"),
                                                      C_GREEN)], height=170),
                  Chart("||U_c - U|| [m/s^2]", [Series("||U_c - U||", _norm_diff("U", "U_c"),
                                                       C_PURPLE)],
                        shades=[Shade("CBF active", c("cbf_active"), C_PURPLE)], height=170)])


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
                        height=170)])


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
                 missing=missing)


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
                 "raw IMU stream; too short or no usable IMU rate gives none)")


@panel
def panel_top_view(ctx: Ctx) -> Panel:
    """Trajectories seen from above."""
    pid, title = "plot-top-view", "Trajectories from above (vehicle and target)"
    paths: list[tuple[str, np.ndarray, np.ndarray, str, bool]] = []
    relative = False
    for i, r in enumerate(ctx.runs):
        colour = RUN_COLOURS[i % len(RUN_COLOURS)] if len(ctx.runs) > 1 else C_BLUE
        px, py = col(r.df, "p_vehicle_x"), col(r.df, "p_vehicle_y")
        if px is not None and py is not None:
            paths.append((f"vehicle ({r.name})" if len(ctx.runs) > 1 else "vehicle", py, px,
                          colour, False))
            tx, ty = col(r.df, "p_target_x"), col(r.df, "p_target_y")
            if tx is not None and ty is not None and i == 0:
                paths.append(("target", ty, tx, C_RED, True))
        else:
            sx, sy = col(r.df, "s_x"), col(r.df, "s_y")
            if sx is not None and sy is not None:
                relative = True
                paths.append((f"s ({r.name})" if len(ctx.runs) > 1 else "s (estimate)", sy, sx,
                              colour, False))
    if not paths:
        return Panel(pid, title, "", missing="no vehicle positions p_vehicle_* (no mocap or "
                     "truth) and no relative position s_*")
    caption = ("World frame from mocap / truth seen from above: east (y_w) to the right, north "
               "(x_w) up for a ROS ENU world. Circle: start, square: end."
               if not relative else
               "No world positions in this log: the estimated relative position s seen from "
               "above, target fixed at the origin (s_y right, s_x up).")
    return Panel(pid, title, caption, html=_svg_paths(paths, relative))


def _svg_paths(paths: Sequence[tuple[str, np.ndarray, np.ndarray, str, bool]],
               relative: bool, size: int = 420) -> str:
    xs = np.concatenate([p[1][np.isfinite(p[1])] for p in paths])
    ys = np.concatenate([p[2][np.isfinite(p[2])] for p in paths])
    if relative:
        xs, ys = np.append(xs, 0.0), np.append(ys, 0.0)
    if not xs.size:
        return '<p class="note">no finite positions</p>'
    x0, x1, y0, y1 = float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())
    span = max(x1 - x0, y1 - y0, 1e-3) * 1.08
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    m = 40

    def px(x: np.ndarray) -> np.ndarray:
        return m + (x - cx + span / 2) / span * (size - 2 * m)

    def py(y: np.ndarray) -> np.ndarray:
        return size - m - (y - cy + span / 2) / span * (size - 2 * m)

    parts = [f'<svg class="topview" viewBox="0 0 {size} {size}" width="{size}" height="{size}" '
             'role="img" aria-label="trajectories from above">',
             f'<rect x="{m}" y="{m}" width="{size - 2 * m}" height="{size - 2 * m}" fill="none" '
             'stroke="#d1d9e0"/>']
    legend = []
    for k, (label, x, y, colour, dash) in enumerate(paths):
        ok = np.isfinite(x) & np.isfinite(y)
        if not ok.any():
            continue
        idx = np.flatnonzero(ok)
        idx = idx[:: max(1, len(idx) // 1500)]
        pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(px(x[idx]), py(y[idx]), strict=True))
        da = ' stroke-dasharray="5 3"' if dash else ""
        parts.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" '
                     f'stroke-width="1.4"{da}/>')
        a, b = px(x[idx[0]]), py(y[idx[0]])
        e, f = px(x[idx[-1]]), py(y[idx[-1]])
        parts.append(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="4" fill="{colour}"/>')
        parts.append(f'<rect x="{e - 4:.1f}" y="{f - 4:.1f}" width="8" height="8" '
                     f'fill="{colour}"/>')
        legend.append(f'<text x="{m + 4}" y="{m + 14 + 14 * k}" fill="{colour}" '
                      f'font-size="12">{escape(label)}</text>')
    if relative:
        parts.append(f'<text x="{px(np.array(0.0)):.1f}" y="{py(np.array(0.0)):.1f}" '
                     f'fill="{C_RED}" font-size="16" text-anchor="middle" '
                     'dominant-baseline="middle">\u2716</text>')
    xl = "s_y [m]" if relative else "east y_w [m]"
    yl = "s_x [m]" if relative else "north x_w [m]"
    parts.append(f'<text x="{size / 2}" y="{size - 8}" font-size="12" text-anchor="middle">'
                 f'{xl}: {x0:.2f} .. {x1:.2f}</text>')
    parts.append(f'<text x="12" y="{size / 2}" font-size="12" text-anchor="middle" '
                 f'transform="rotate(-90 12 {size / 2})">{yl}: {y0:.2f} .. {y1:.2f}</text>')
    parts.extend(legend)
    parts.append("</svg>")
    return "".join(parts)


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
        return Panel(pid, title, caption, missing=str(why))
    return Panel(pid, title, caption, html=frames_html(frames))
