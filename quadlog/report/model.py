"""The report's data model (runs, series, charts, panels, the context a panel reads) and the
getters panels use to pull a series out of a run's traces.

Frames: traces are in the paper's frames (world z down, body FRD); altitudes are drawn positive
up (-s_z, ERRATA).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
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

#: colour of each flight phase's band (quadlog.metrics.phases spans)
PHASE_COLOURS = {"airborne": "#56B4E9", "on_ground": "#C9A227", "disarmed": "#9AA0A6",
                 "unknown": "#DDDDDD"}
PHASE_LABELS = {"airborne": "airborne", "on_ground": "on the ground (armed)",
                "disarmed": "disarmed", "unknown": "phases unknown"}


#: the time axis of every time chart (quadlog.replay.loop: t = 0 at the first replayed step)
TIME_LABEL = "t [s] since the first replayed step"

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
    #: values only at some steps (NaN between: the Kalman updates): drawn as points joined
    #: across the gaps
    sparse: bool = False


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
    xlabel: str = TIME_LABEL
    sync: str = "t"  # charts with the same key share the cursor and the zoom
    ylim: tuple[float | None, float | None] | None = None


@dataclass
class Panel:
    """What a panel draws: charts (or ready ``html``), or ``missing`` (why not: the section
    lists it once). ``section``: the page section it belongs to (quadlog.report.page.SECTIONS);
    ``wide``: spans the whole width of the section's grid; ``chart_cols``: its charts side by
    side (small multiples); ``omit``: left out without a line (its section says why once)."""

    id: str
    title: str
    caption: str
    charts: list[Chart] = field(default_factory=list)
    html: str | None = None
    missing: str | None = None
    notes: list[str] = field(default_factory=list)
    section: str = "control"
    wide: bool = False
    chart_cols: int = 1
    omit: bool = False


@dataclass
class Ctx:
    runs: list[Run]
    gamma_m: float
    s_d_m: np.ndarray
    g_mps2: float
    config: Mapping[str, Any]
    extras: Mapping[str, Any] = field(default_factory=dict)
    #: the x label of the time charts: the time origin and its offset to the log's start
    time_label: str = TIME_LABEL

    @property
    def summary(self) -> Mapping[str, Any]:
        return self.runs[0].summary if self.runs else {}



# ---------------------------------------------------------------------------------------------
# data access


#: columns already converted while a page is built ({(id(df), name): array}): panels read the
#: same columns several times (the cache is filled and cleared by quadlog.report.panels.build;
#: the arrays are read-only views, nobody writes into them)
COL_CACHE: dict[tuple[int, str], np.ndarray | None] = {}
COL_CACHE_ON = [False]


def col(df: pd.DataFrame, name: str) -> np.ndarray | None:
    """Column ``name`` as float64, or None when absent, empty or entirely NaN/non-numeric."""
    if COL_CACHE_ON[0]:
        key = (id(df), name)
        if key not in COL_CACHE:
            COL_CACHE[key] = _col(df, name)
        a = COL_CACHE[key]
        return None if a is None else a.copy()
    return _col(df, name)


def _col(df: pd.DataFrame, name: str) -> np.ndarray | None:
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
    parts = [col(r.df, k) for k in cols]
    if any(p is None for p in parts):
        return None
    return np.stack(parts, axis=1).reshape(-1, 3, 3)  # type: ignore[arg-type]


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

