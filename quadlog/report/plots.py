"""Plots of a replay's traces for the HTML report (matplotlib, Agg backend).

Each ``plot_*`` function takes a :class:`PlotContext` (the traces plus the few config values the
plots need) and returns a :class:`Plot`: either rendered markup (inline SVG, or a base64 PNG
``<img>``) or the reason it could not be drawn (a missing column, an empty log). No plot raises on
missing or NaN data: the report must always be written.

Panels follow the paper's Fig. 3-5 (Section IV): (a) 3-D trajectories, (b) relative altitude with
the desired altitude and the collision radius gamma, and U / U_c on z, (c) position errors e_p,
(d) attitude errors e_R; plus the replay-specific panels (logged vs recomputed commands, observer
error against the bound M_b of eq. (20) and the tighter ERRATA bound, eta_hat, the CBF (40)-(43)
and a detection timeline).

Frames: traces are in the paper's frames (world z down, body FRD). Following ERRATA ("show users
the relative altitude as -s_z"), altitudes are drawn positive up; the 3-D view uses
(y_w, x_w, -z_w), i.e. east, north, up when the log came from a ROS ENU world.

Speed and size: long logs are decimated for drawing with a min/max-per-bin scheme (every bin keeps
its extreme samples, so a minimum clearance or a spike is never hidden); the caption says when.
SVG coordinates are rounded to 0.1 pt, which is far below a screen or printer pixel.
"""

from __future__ import annotations

import base64
import io
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from quadlog._heap import trim_heap

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType

#: default number of min/max bins per drawn line (two samples each): ~1.5k points on a ~900 px
#: wide axis, i.e. more than one point per pixel column.
DEFAULT_BINS = 750

# Okabe-Ito palette: distinguishable with the common colour-vision deficiencies and in print.
C_BLUE, C_ORANGE, C_GREEN, C_RED = "#0072B2", "#E69F00", "#009E73", "#D55E00"
C_PURPLE, C_SKY, C_YELLOW, C_GREY = "#CC79A7", "#56B4E9", "#F0E442", "#555555"
XYZ_COLOURS = (C_BLUE, C_ORANGE, C_GREEN)
C_DANGER = "#B2182B"  # collision radius and its violations: a true red, apart from vermilion

_RC: dict[RcKeyType, Any] = {
    "figure.dpi": 100,
    "savefig.dpi": 100,
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.1,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "svg.fonttype": "none",  # text stays text: smaller, selectable, searchable
    "svg.hashsalt": "quadlog",  # deterministic ids: the same input gives the same file
    "path.simplify": True,
    "path.simplify_threshold": 0.3,
    "legend.framealpha": 0.85,
}


@dataclass
class Plot:
    """One report figure: ``markup`` (SVG or ``<img>``) or ``missing`` (why it is not drawn)."""

    id: str
    title: str
    caption: str
    alt: str
    markup: str | None = None
    missing: str | None = None
    notes: list[str] = field(default_factory=list)


@dataclass
class PlotContext:
    """What the plots need: traces plus config values (gamma [m], s_d [m], g [m/s^2])."""

    df: pd.DataFrame
    t_s: np.ndarray
    gamma_m: float
    s_d_m: np.ndarray
    g_mps2: float
    fmt: str = "svg"
    bins: int = DEFAULT_BINS
    decimated: bool = False

    @classmethod
    def build(cls, df: pd.DataFrame | None, *, gamma_m: float,
              s_d_m: Sequence[float] | np.ndarray,
              g_mps2: float, fmt: str = "svg", bins: int = DEFAULT_BINS) -> PlotContext:
        """Build a context; the time axis is ``t_s``, else ``stamp_ns`` from its first value,
        else the row index (and a note says so)."""
        if df is None:
            df = pd.DataFrame()
        n = len(df)
        t = col(df, "t_s")
        if t is None and "stamp_ns" in df.columns and n:
            ns = pd.to_numeric(df["stamp_ns"], errors="coerce").to_numpy(dtype=float)
            if np.isfinite(ns).any():
                t = (ns - np.nanmin(ns)) * 1e-9
        if t is None:
            t = np.arange(n, dtype=float)
        if fmt not in ("svg", "png"):
            raise ValueError(f"plot format must be 'svg' or 'png', got {fmt!r}")
        return cls(df=df, t_s=t, gamma_m=float(gamma_m), s_d_m=np.asarray(s_d_m, dtype=float),
                   g_mps2=float(g_mps2), fmt=fmt, bins=bins, decimated=n > 2 * bins)


# ---------------------------------------------------------------------------------------------
# data access


def col(df: pd.DataFrame, name: str) -> np.ndarray | None:
    """Column ``name`` as float64, or None when absent, empty or entirely NaN/non-numeric."""
    if name not in df.columns or len(df) == 0:
        return None
    s = df[name]
    if s.dtype == np.float64:  # the common case: the column itself (read-only), no copy
        a = s.to_numpy()
    else:
        if s.dtype == bool or s.dtype == object:
            s = pd.to_numeric(s.map(_boolish), errors="coerce")
        a = pd.to_numeric(s, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    if not np.isfinite(a).any():
        return None
    return a


def _boolish(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return float(v)
    return v


def vec(df: pd.DataFrame, base: str) -> list[np.ndarray | None]:
    """The three components ``base_x``, ``base_y``, ``base_z`` (each possibly None)."""
    return [col(df, f"{base}_{c}") for c in "xyz"]


def any_present(arrays: Sequence[np.ndarray | None]) -> bool:
    return any(a is not None for a in arrays)


def decimate_minmax(t: np.ndarray, y: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Min/max decimation for drawing: at most ``2 * bins`` samples, in time order.

    The samples are split into ``bins`` consecutive groups of equal count; each group keeps the
    sample with its smallest and the one with its largest finite value, so every extreme of the
    full signal survives. A group with no finite value keeps one NaN, so the gap still breaks
    the drawn line. Signals already short enough are returned unchanged.
    """
    n = len(y)
    if bins <= 0 or n <= 2 * bins:
        return t, y
    w = math.ceil(n / bins)
    nb = math.ceil(n / w)
    pad = nb * w - n
    yp = np.concatenate([y, np.full(pad, np.nan)]).reshape(nb, w)
    finite = np.isfinite(yp)
    has = finite.any(axis=1)
    lo = np.where(finite, yp, np.inf).argmin(axis=1)
    hi = np.where(finite, yp, -np.inf).argmax(axis=1)
    base = np.arange(nb) * w
    first = base + np.minimum(lo, hi)
    second = base + np.maximum(lo, hi)
    idx = np.stack([first, second], axis=1).ravel()
    keep = np.repeat(has, 2)
    # an all-NaN bin: keep its first sample (NaN) once so the line breaks there
    gap = np.flatnonzero(~has)
    idx = np.concatenate([idx[keep], np.minimum(base[gap], n - 1)])
    idx = np.unique(np.minimum(idx, n - 1))
    return t[idx], y[idx]


def intervals(t: np.ndarray, mask: np.ndarray, *, merge_gap_s: float = 0.0,
              max_count: int = 400) -> list[tuple[float, float]]:
    """Time intervals [start, end] where ``mask`` is true (NaN counts as false).

    An interval ends at the time of the first false sample after it (or the last sample), so a
    single true sample still has a width. Intervals closer than ``merge_gap_s`` are merged, and
    the gap is widened until at most ``max_count`` remain (a figure cannot show more anyway).
    """
    m = np.asarray(mask, dtype=float)
    m = np.where(np.isfinite(m), m, 0.0) > 0.5
    if len(m) == 0 or not m.any():
        return []
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)  # index of first false sample after the run
    t_end = np.where(ends < len(t), t[np.minimum(ends, len(t) - 1)], t[-1])
    spans = list(zip(t[starts].tolist(), t_end.tolist(), strict=True))
    gap = merge_gap_s
    while True:
        merged: list[tuple[float, float]] = []
        for a, b in spans:
            if merged and a - merged[-1][1] <= gap:
                merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
            else:
                merged.append((a, b))
        if len(merged) <= max_count:
            return merged
        span = float(t[-1] - t[0]) if len(t) > 1 else 1.0
        gap = max(gap * 2.0, span / (4 * max_count))
        spans = merged


# ---------------------------------------------------------------------------------------------
# rendering


def _mpl() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


_ID_RE = re.compile(r'\bid="([^"]+)"')
_NUM_RE = re.compile(r"(-?\d+\.\d{2,})")


def _round_path(m: re.Match[str]) -> str:
    return f"{float(m.group(1)):.1f}".rstrip("0").rstrip(".")


def _scope_svg(svg: str, prefix: str, title: str) -> str:
    """Make one matplotlib SVG safe to inline next to others and lighter.

    * ids (clip paths, markers) get ``prefix`` so that two inlined SVGs never share an id;
    * the XML prolog and DOCTYPE are dropped (invalid inside HTML);
    * numbers in path data and coordinates are rounded to 0.1 (pt), ~4x smaller files;
    * a ``<title>`` and ``role="img"`` give screen readers a name for the figure.
    """
    start = svg.find("<svg")
    svg = svg[start:]
    ids = set(_ID_RE.findall(svg))
    if ids:
        # Matplotlib's ids are hex-like tokens; replace references and definitions together.
        pat = re.compile(r'(id="|#)(' + "|".join(re.escape(i) for i in sorted(ids, key=len,
                                                                              reverse=True))
                         + r')\b')
        svg = pat.sub(lambda m: f"{m.group(1)}{prefix}-{m.group(2)}", svg)
    # metadata block (creator, date) is noise in a report
    svg = re.sub(r"<metadata>.*?</metadata>", "", svg, flags=re.S)
    svg = re.sub(r'(\sd="[^"]*")', lambda m: _NUM_RE.sub(_round_path, m.group(1)), svg)
    svg = re.sub(r'(\s(?:x|y|x1|x2|y1|y2|width|height|cx|cy)="-?\d+\.\d{2,}")',
                 lambda m: _NUM_RE.sub(_round_path, m.group(1)), svg)
    svg = svg.replace("<svg ", f'<svg role="img" aria-labelledby="{prefix}-title" ', 1)
    head_end = svg.find(">") + 1
    from html import escape

    svg = svg[:head_end] + f'<title id="{prefix}-title">{escape(title)}</title>' + svg[head_end:]
    return svg


def render(fig: Any, fmt: str, plot_id: str, title: str, alt: str, *,
           tight: bool = False) -> str:
    """Render and close ``fig``: inline SVG markup or an ``<img>`` with a base64 PNG.

    Figures are laid out with fixed margins in inches (:func:`_figure`), not with matplotlib's
    constrained layout or ``bbox_inches="tight"``, which double the time per figure; ``tight``
    is for the 3-D view, whose labels stick out of the axes box.
    """
    plt = _mpl()
    buf = io.BytesIO()
    bbox = "tight" if tight else None
    try:
        if fmt == "svg":
            fig.savefig(buf, format="svg", bbox_inches=bbox, metadata={"Date": None})
            return _scope_svg(buf.getvalue().decode("utf-8"), plot_id, title)
        fig.savefig(buf, format="png", bbox_inches=bbox, dpi=100)
        from html import escape

        b64 = base64.b64encode(buf.getvalue()).decode("ascii")
        return f'<img src="data:image/png;base64,{b64}" alt="{escape(alt)}">'
    finally:
        plt.close(fig)


def _figure(nrows: int = 1, ncols: int = 1, *, height_in: float = 3.0, width_in: float = 9.0,
            sharex: bool = True, top_in: float = 0.32, bottom_in: float = 0.48,
            hspace: float = 0.12, wspace: float = 0.22, **kw: Any) -> tuple[Any, Any]:
    """A figure with fixed margins [in]: room for 8-character tick labels plus the y label on
    the left, the title on top and the time axis label at the bottom."""
    plt = _mpl()
    fig, axes = plt.subplots(nrows, ncols, figsize=(width_in, height_in), sharex=sharex,
                             squeeze=False, **kw)
    fig.subplots_adjust(left=0.85 / width_in, right=1.0 - 0.12 / width_in,
                        top=1.0 - top_in / height_in, bottom=bottom_in / height_in,
                        hspace=hspace, wspace=wspace)
    return fig, axes


def _line(ctx: PlotContext, ax: Any, y: np.ndarray | None, label: str, **kw: Any) -> bool:
    """Draw ``y`` against the context's time axis (decimated); False when ``y`` is None."""
    if y is None:
        return False
    t, yy = decimate_minmax(ctx.t_s, y, ctx.bins)
    ax.plot(t, yy, label=label, **kw)
    return True


def _shade(ctx: PlotContext, ax: Any, mask: np.ndarray | None, label: str | None,
           colour: str, alpha: float = 0.15) -> int:
    """Shade the time intervals where ``mask`` is true; returns how many were drawn."""
    if mask is None or len(ctx.t_s) < 2:
        return 0
    span = float(np.nanmax(ctx.t_s) - np.nanmin(ctx.t_s)) or 1.0
    spans = intervals(ctx.t_s, mask, merge_gap_s=span / 1500.0)
    for i, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color=colour, alpha=alpha, lw=0, label=label if i == 0 else None)
    return len(spans)


def _finish(ax: Any, ylabel: str, *, legend: bool = True, ncol: int = 4,
            outside: bool = False) -> None:
    """Label the y axis and add the legend: inside ("best") or, for many entries, in a row
    below the figure so that it never hides data."""
    ax.set_ylabel(ylabel)
    if not legend or not ax.get_legend_handles_labels()[0]:
        return
    if outside:
        ax.figure.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=ncol,
                         bbox_to_anchor=(0.5, 0.0))
    else:
        ax.legend(loc="best", ncol=ncol)


def _xlabel(axes: Any) -> None:
    for ax in axes[-1, :]:
        ax.set_xlabel("t [s] (since first replayed step)")


def _finite_minmax(*arrays: np.ndarray | None) -> tuple[float, float] | None:
    vals = [a[np.isfinite(a)] for a in arrays if a is not None]
    vals = [v for v in vals if v.size]
    if not vals:
        return None
    allv = np.concatenate(vals)
    return float(allv.min()), float(allv.max())


# ---------------------------------------------------------------------------------------------
# the panels

PlotFn = Callable[[PlotContext], Plot]


def _empty(pid: str, title: str, caption: str, why: str) -> Plot:
    return Plot(id=pid, title=title, caption=caption, alt=f"{title}: not available ({why})",
                missing=why)


def _drawn(ctx: PlotContext, fig: Any, pid: str, title: str, caption: str,
           tight: bool = False) -> Plot:
    """A drawn panel: the figure rendered with the caption as its alt text."""
    alt = f"{title}. {caption}"
    return Plot(id=pid, title=title, caption=caption, alt=alt,
                markup=render(fig, ctx.fmt, pid, title, alt, tight=tight))


def _no_rows(ctx: PlotContext) -> str | None:
    return "the replay produced no steps (empty traces)" if len(ctx.df) == 0 else None


def plot_trajectory_3d(ctx: PlotContext) -> Plot:
    """Fig. 3(a)/4(a): 3-D trajectories of vehicle and target (world, altitude up)."""
    pid, title = "plot-trajectory-3d", "3-D trajectories of vehicle and target"
    caption = ("World frame from mocap/truth, drawn as (y_w, x_w, -z_w) = east, north, up for a "
               "ROS ENU world, so up is up. Circles mark the start, squares the end.")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    pv, pt = vec(ctx.df, "p_vehicle"), vec(ctx.df, "p_target")
    relative = False
    if all(a is not None for a in pv):
        pass
    elif all(a is not None for a in vec(ctx.df, "s")):
        relative = True
        pv, pt = vec(ctx.df, "s"), [np.zeros(len(ctx.df))] * 3
        title = "3-D relative trajectory (vehicle about the target)"
        caption = ("No mocap or truth positions in this log, so the world trajectories are not "
                   "known: this is the estimated relative position s = p - p_t with the target "
                   "fixed at the origin, drawn as (s_y, s_x, -s_z) so that up is up.")
    else:
        return _empty(pid, title, caption,
                      "no vehicle/target positions (p_vehicle_*, no mocap) and no relative "
                      "position s_* in the traces")
    plt = _mpl()  # sets the Agg backend before the 3-D toolkit is imported
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the projection)

    fig = plt.figure(figsize=(6.4, 4.8))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    ax.set_title(title)

    def draw(p: list[np.ndarray | None], label: str, colour: str, ls: str = "-") -> None:
        x, y, z = (np.asarray(a) for a in p)
        good = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
        if not good.any():
            return
        # uniform stride, not min/max: extremes of one axis would zig-zag the other two
        idx = np.arange(0, len(z), max(1, math.ceil(len(z) / (2 * ctx.bins))))
        xs, ys, zs = x[idx], y[idx], z[idx]
        ax.plot(ys, xs, -zs, color=colour, ls=ls, label=label)
        i0, i1 = np.flatnonzero(good)[[0, -1]]
        ax.scatter([y[i0]], [x[i0]], [-z[i0]], color=colour, marker="o", s=25)
        ax.scatter([y[i1]], [x[i1]], [-z[i1]], color=colour, marker="s", s=25)

    if relative:
        draw(pv, "vehicle relative to target (estimate)", C_BLUE)
        s_true = vec(ctx.df, "s_true")
        if all(a is not None for a in s_true):
            draw(s_true, "vehicle relative to target (truth)", C_BLUE, "--")
        ax.scatter([0], [0], [0], color=C_RED, marker="X", s=60, label="target")
        ax.set_xlabel("s_y [m]")
        ax.set_ylabel("s_x [m]")
        ax.set_zlabel("-s_z (height above target) [m]")
    else:
        draw(pv, "vehicle", C_BLUE)
        if all(a is not None for a in pt):
            draw(pt, "target", C_RED)
        ax.set_xlabel("y_w (east) [m]")
        ax.set_ylabel("x_w (north) [m]")
        ax.set_zlabel("-z_w (up) [m]")
    from matplotlib.ticker import MaxNLocator

    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))  # the default crowds the slanted tick labels
    ax.legend(loc="upper left")
    p = _drawn(ctx, fig, pid, title, caption, tight=True)
    if not relative and not all(a is not None for a in pt):
        p.notes.append("no target position in the traces: only the vehicle is drawn")
    return p


def plot_altitude(ctx: PlotContext) -> Plot:
    """Fig. 3(b)/4(b): relative altitude -s_z with -s_d_z and the collision radius gamma."""
    pid, title = "plot-altitude", "Relative altitude above the target"
    g = ctx.gamma_m
    caption = (f"Height above the target, -s_z (ERRATA: positive up). Dotted: desired -s_d_z = "
               f"{-ctx.s_d_m[2]:g} m; dashed red: collision radius gamma = {g:g} m (eq. 40); the "
               f"shaded band |s_z| < gamma is where h(s) < 0 (a safety violation).")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    sz, sz_true = col(ctx.df, "s_z"), col(ctx.df, "s_true_z")
    if sz is None and sz_true is None:
        return _empty(pid, title, caption, "no relative position s_z (estimate or truth)")
    fig, axes = _figure(height_in=3.4)
    ax = axes[0, 0]
    ax.set_title(title)
    alt_est = -sz if sz is not None else None
    alt_true = -sz_true if sz_true is not None else None
    # when the collision radius was entered: on truth when present (what physically happened)
    viol = (np.abs(sz_true) < g) if sz_true is not None else np.abs(sz) < g  # type: ignore[arg-type]
    n_viol = _shade(ctx, ax, viol, "|s_z| < gamma " + ("(truth)" if sz_true is not None
                                                        else "(estimate)"), C_DANGER, alpha=0.3)
    _line(ctx, ax, alt_est, "-s_z (estimate)", color=C_BLUE)
    _line(ctx, ax, alt_true, "-s_z (truth)", color=C_GREY, ls="--", lw=1.0)
    ax.axhline(-ctx.s_d_m[2], color=C_ORANGE, ls=":", lw=1.6, label=f"-s_d_z = {-ctx.s_d_m[2]:g} m")
    ax.axhline(g, color=C_DANGER, ls="--", lw=1.2, label=f"gamma = {g:g} m")
    mm = _finite_minmax(alt_est, alt_true) or (0.0, 1.0)
    lo = min(0.0, mm[0], -ctx.s_d_m[2])
    hi = max(mm[1], g, -ctx.s_d_m[2])
    pad = 0.05 * (hi - lo or 1.0)
    if mm[0] < -g * 0.5:  # vehicle went below the target plane: show the lower edge too
        ax.axhline(-g, color=C_DANGER, ls="--", lw=1.2)
    ax.axhspan(max(-g, lo - pad), g, color=C_DANGER, alpha=0.07, lw=0, label="forbidden band")
    ax.set_ylim(lo - pad, hi + pad)
    _finish(ax, "height above target [m]", ncol=3)
    _xlabel(axes)
    if n_viol:
        caption += " Vertical red bands: when the vehicle was inside the collision radius."
    return _drawn(ctx, fig, pid, title, caption)


def plot_u_z(ctx: PlotContext) -> Plot:
    """Fig. 3(b)/4(b): the translational law on z, nominal U (23) and safe U_c (43)."""
    pid, title = "plot-u-z", "Translational control on z: nominal U_z and safe U_c_z"
    caption = (f"Paper world frame, z down: U is the commanded thrust acceleration "
               f"(f = -m U_c^T R e3, eq. 24), so U_z < 0 pushes up and hover is U_z = -g = "
               f"{-ctx.g_mps2:g} m/s^2 (dotted). U is the nominal law (23), U_c the CBF-QP "
               f"output (43); shaded where the CBF constraint is active.")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    u, uc = col(ctx.df, "U_z"), col(ctx.df, "U_c_z")
    if u is None and uc is None:
        return _empty(pid, title, caption, "no U_z / U_c_z columns")
    fig, axes = _figure(height_in=3.0)
    ax = axes[0, 0]
    ax.set_title(title)
    _shade(ctx, ax, col(ctx.df, "cbf_active"), "CBF active", C_PURPLE)
    _line(ctx, ax, u, "U_z (nominal, 23)", color=C_BLUE)
    _line(ctx, ax, uc, "U_c_z (after CBF-QP, 43)", color=C_RED, ls="--")
    ax.axhline(-ctx.g_mps2, color=C_GREY, ls=":", lw=1.0, label="hover (-g)")
    _finish(ax, "U_z [m/s^2] (z down)")
    _xlabel(axes)
    return _drawn(ctx, fig, pid, title, caption)


def _xyz_plot(ctx: PlotContext, pid: str, title: str, caption: str, base: str, ylabel: str,
              overlay: str | None = None, overlay_label: str = "truth") -> Plot:
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    comps = vec(ctx.df, base)
    if not any_present(comps):
        return _empty(pid, title, caption, f"no {base}_x/y/z columns")
    over = vec(ctx.df, overlay) if overlay else [None, None, None]
    has_over = any_present(over)
    fig, axes = _figure(height_in=3.3 if has_over else 3.0, bottom_in=0.78 if has_over else 0.48)
    ax = axes[0, 0]
    ax.set_title(title)
    for c, y, yo, colour in zip("xyz", comps, over, XYZ_COLOURS, strict=True):
        _line(ctx, ax, y, f"{base}_{c}", color=colour)
        _line(ctx, ax, yo, f"{overlay}_{c} ({overlay_label})", color=colour, ls="--", lw=0.9)
    ax.axhline(0.0, color="black", lw=0.6)
    _xlabel(axes)
    if has_over:
        _finish(ax, ylabel, ncol=6, outside=True)
    else:
        _finish(ax, ylabel, ncol=3)
    p = _drawn(ctx, fig, pid, title, caption)
    missing = [f"{base}_{c}" for c, y in zip("xyz", comps, strict=True) if y is None]
    if missing:
        p.notes.append("missing: " + ", ".join(missing))
    return p


def plot_position_errors(ctx: PlotContext) -> Plot:
    """Fig. 3(c)/4(c): position errors e_p."""
    return _xyz_plot(ctx, "plot-position-errors", "Position errors e_p",
                     "Position error e_p = s - s_d in the paper's world frame (z down) on the "
                     "replayed state estimate.", "e_p", "e_p [m]")


def plot_attitude_errors(ctx: PlotContext) -> Plot:
    """Fig. 3(d)/4(d): attitude errors e_R (29)."""
    return _xyz_plot(ctx, "plot-attitude-errors", "Attitude errors e_R",
                     "Attitude error e_R (eq. 29, body FRD) between the IMU attitude and the "
                     "desired R_d of eq. (25).", "e_R", "e_R [rad]")


def plot_thrust(ctx: PlotContext) -> Plot:
    """Logged vs recomputed collective thrust f (24) and their difference."""
    pid, title = "plot-thrust", "Thrust: logged vs recomputed"
    caption = ("Collective thrust f (eq. 24): logged onboard command vs this replay's "
               "recomputation, and the difference recomputed - logged.")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    f, flog = col(ctx.df, "f"), col(ctx.df, "f_log")
    if f is None and flog is None:
        return _empty(pid, title, caption, "no thrust columns (f, f_log)")
    fig, axes = _figure(2, 1, height_in=3.8, gridspec_kw={"height_ratios": [2, 1]})
    ax, axd = axes[0, 0], axes[1, 0]
    ax.set_title(title)
    _line(ctx, ax, flog, "f logged", color=C_GREY, lw=1.6)
    _line(ctx, ax, f, "f recomputed", color=C_BLUE, ls="--")
    _finish(ax, "f [N]")
    p = Plot(id=pid, title=title, caption=caption, alt="")
    if f is not None and flog is not None:
        _line(ctx, axd, f - flog, "recomputed - logged", color=C_RED)
        axd.axhline(0.0, color="black", lw=0.6)
        _finish(axd, "diff [N]")
    else:
        p.notes.append("no logged commands in this log: nothing to compare" if flog is None
                       else "no recomputed thrust in the traces")
        axd.text(0.5, 0.5, "no difference: one side missing", transform=axd.transAxes,
                 ha="center", va="center", color=C_GREY)
    _xlabel(axes)
    p.alt = f"{title}. {caption}"
    p.markup = render(fig, ctx.fmt, pid, title, p.alt)
    return p


def plot_torque(ctx: PlotContext) -> Plot:
    """Logged vs recomputed body torques tau (35), per axis, with the differences."""
    pid, title = "plot-torque", "Torque: logged vs recomputed (body FRD)"
    caption = ("Body torques tau_x, tau_y, tau_z (eq. 35, FRD): left, logged onboard command "
               "(grey) vs recomputed (dashed); right, recomputed - logged.")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    tau, tlog = vec(ctx.df, "tau"), vec(ctx.df, "tau_log")
    if not any_present(tau) and not any_present(tlog):
        return _empty(pid, title, caption, "no torque columns (tau_*, tau_log_*)")
    fig, axes = _figure(3, 2, height_in=5.6, top_in=0.5, wspace=0.2,
                        gridspec_kw={"width_ratios": [3, 2]})
    fig.suptitle(title, fontsize=10)
    compared = False
    for i, c in enumerate("xyz"):
        ax, axd = axes[i, 0], axes[i, 1]
        _line(ctx, ax, tlog[i], f"tau_{c} logged", color=C_GREY, lw=1.6)
        _line(ctx, ax, tau[i], f"tau_{c} recomputed", color=XYZ_COLOURS[i], ls="--")
        _finish(ax, f"tau_{c} [N m]", ncol=2)
        ti, li = tau[i], tlog[i]
        if ti is not None and li is not None:
            compared = True
            _line(ctx, axd, ti - li, f"d tau_{c}", color=C_RED)
            axd.axhline(0.0, color="black", lw=0.6)
            _finish(axd, "diff [N m]", legend=False)
        else:
            axd.text(0.5, 0.5, "one side missing", transform=axd.transAxes, ha="center",
                     va="center", color=C_GREY)
    axes[0, 1].set_title("recomputed - logged")
    _xlabel(axes)
    p = _drawn(ctx, fig, pid, title, caption)
    if not compared:
        p.notes.append("no logged commands in this log: nothing to compare"
                       if not any_present(tlog) else "no recomputed torque in the traces")
    return p


def plot_observer(ctx: PlotContext) -> Plot:
    """Observer error ||eta_hat - eta_f|| against M_b (20) and the tighter ERRATA bound."""
    pid, title = "plot-observer", "Observer error vs its bounds"
    caption = ("||e_eta|| = ||eta_hat - eta_f|| (eta_f reconstructed from mocap or taken from "
               "simulator truth) against the bound M_b of eq. (20) and the tighter ERRATA bound "
               "(||e(0)|| - eta2/alpha) e^{-alpha t} + eta2/alpha. The error must stay below "
               "both.")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    err, mb, mbt = col(ctx.df, "e_eta_norm"), col(ctx.df, "M_b"), col(ctx.df, "M_b_tight")
    if err is None and mb is None and mbt is None:
        return _empty(pid, title, caption, "no e_eta_norm, M_b or M_b_tight columns")
    fig, axes = _figure(height_in=3.2)
    ax = axes[0, 0]
    ax.set_title(title)
    _line(ctx, ax, mb, "M_b (eq. 20)", color=C_RED, ls="--")
    _line(ctx, ax, mbt, "tight bound (ERRATA)", color=C_ORANGE, ls="-.")
    _line(ctx, ax, err, "||eta_hat - eta_f||", color=C_BLUE)
    if err is not None and mb is not None:
        _shade(ctx, ax, err > mb, "error > M_b", C_RED, alpha=0.2)
    # M_b starts large and decays: on a linear axis the error would be a flat line at zero
    vals = [a[np.isfinite(a) & (a > 0)] for a in (err, mb, mbt) if a is not None]
    pos = np.concatenate(vals) if vals else np.zeros(0)
    if pos.size and pos.max() / np.median(pos) > 5:
        ax.set_yscale("log", nonpositive="clip")
        ax.set_ylim(max(float(pos.min()), float(pos.max()) * 1e-4) * 0.8, float(pos.max()) * 1.5)
    _finish(ax, "[m/s^2]")
    _xlabel(axes)
    p = _drawn(ctx, fig, pid, title, caption)
    if err is None:
        p.notes.append("no eta_f reference (no mocap or simulator truth): only the bounds are "
                       "drawn, the error itself is not available")
    if mbt is None:
        p.notes.append("tight bound not in the traces")
    return p


def plot_eta_hat(ctx: PlotContext) -> Plot:
    """The observer's estimate eta_hat (13), with eta_f truth when present."""
    return _xyz_plot(ctx, "plot-eta-hat", "Lumped uncertainty estimate eta_hat",
                     "EEQ observer output eta_hat = z + alpha e_v (eq. 13, world frame, z down); "
                     "dashed: the reference eta_f from mocap/truth when present.",
                     "eta_hat", "eta [m/s^2]", overlay="eta_f_true", overlay_label="ref")


def plot_cbf(ctx: PlotContext) -> Plot:
    """h(s) (40), the QP slack and the size of the CBF correction ||U_c - U|| (43)."""
    pid, title = "plot-cbf", "Safety filter: h(s), QP slack and CBF activity"
    caption = ("Top: barrier h(s) = s_z^2 - gamma^2 (eq. 40), safe when >= 0 (truth computed "
               "from s_true_z when present). Middle: QP constraint slack of (43). Bottom: size "
               "of the correction ||U_c - U||; shaded where the CBF constraint is active.")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    h, slack, active = col(ctx.df, "h"), col(ctx.df, "qp_slack"), col(ctx.df, "cbf_active")
    u, uc = vec(ctx.df, "U"), vec(ctx.df, "U_c")
    corr = None
    if all(a is not None for a in u) and all(a is not None for a in uc):
        corr = np.sqrt(sum((b - a) ** 2 for a, b in zip(u, uc, strict=True)))  # type: ignore[operator]
    sz_true = col(ctx.df, "s_true_z")
    h_true = sz_true ** 2 - ctx.gamma_m ** 2 if sz_true is not None else None
    if h is None and slack is None and corr is None and active is None:
        return _empty(pid, title, caption, "no h, qp_slack, cbf_active or U/U_c columns")
    fig, axes = _figure(3, 1, height_in=5.0)
    a0, a1, a2 = axes[0, 0], axes[1, 0], axes[2, 0]
    a0.set_title(title)
    _line(ctx, a0, h, "h(s) estimate", color=C_BLUE)
    _line(ctx, a0, h_true, "h(s) truth", color=C_GREY, ls="--", lw=0.9)
    a0.axhline(0.0, color=C_RED, ls="--", lw=1.0, label="h = 0")
    _finish(a0, "h [m^2]", ncol=3)
    if not _line(ctx, a1, slack, "QP slack", color=C_GREEN):
        a1.text(0.5, 0.5, "no qp_slack column", transform=a1.transAxes, ha="center",
                va="center", color=C_GREY)
    _finish(a1, "slack", legend=False)
    _shade(ctx, a2, active, "CBF active", C_PURPLE, alpha=0.25)
    _line(ctx, a2, corr, "||U_c - U||", color=C_PURPLE)
    _finish(a2, "[m/s^2]", ncol=2)
    _xlabel(axes)
    p = _drawn(ctx, fig, pid, title, caption)
    if active is not None:
        p.notes.append(f"CBF active on {100.0 * np.nanmean(active > 0.5):.1f} % of the steps")
    return p


def plot_detection(ctx: PlotContext) -> Plot:
    """Detection timeline: tags per frame, stale estimate flags, age of the state estimate."""
    pid, title = "plot-detection", "Detection timeline"
    caption = ("Top: tags detected in the newest frame (n_tags), shaded where the estimate is "
               "stale (no fix for longer than kalman.stale_after_s). Bottom: age of the state "
               "estimate used at each step (input_age_s).")
    if (why := _no_rows(ctx)):
        return _empty(pid, title, caption, why)
    n_tags, stale, age = (col(ctx.df, "n_tags"), col(ctx.df, "vision_stale"),
                          col(ctx.df, "input_age_s"))
    if n_tags is not None:
        # a negative count is the replay's "no detector in this mode" marker, not a count
        n_tags = np.where(n_tags >= 0, n_tags, np.nan)
        if not np.isfinite(n_tags).any():
            n_tags = None
    if n_tags is None and stale is None and age is None:
        return _empty(pid, title, caption,
                      "no n_tags, vision_stale or input_age_s columns (not a vision replay)")
    fig, axes = _figure(2, 1, height_in=3.8)
    a0, a1 = axes[0, 0], axes[1, 0]
    a0.set_title(title)
    _shade(ctx, a0, stale, "estimate stale", C_RED, alpha=0.2)
    if n_tags is not None:
        t, y = decimate_minmax(ctx.t_s, n_tags, ctx.bins)
        a0.step(t, y, where="post", color=C_BLUE, label="n_tags")
        top = np.nanmax(n_tags)
        a0.set_ylim(-0.2, max(1.0, float(top)) + 0.5)
    else:
        a0.text(0.5, 0.5, "no detections in this replay (n_tags absent or < 0: the state "
                "source runs no detector)", transform=a0.transAxes, ha="center",
                va="center", color=C_GREY)
    _finish(a0, "tags", ncol=2)
    if not _line(ctx, a1, age, "input_age_s", color=C_GREEN):
        a1.text(0.5, 0.5, "no input_age_s column", transform=a1.transAxes, ha="center",
                va="center", color=C_GREY)
    _finish(a1, "age [s]", legend=False)
    _xlabel(axes)
    p = _drawn(ctx, fig, pid, title, caption)
    if n_tags is not None:
        p.notes.append(f"frames with no tag: {100.0 * np.nanmean(n_tags < 0.5):.1f} % of steps")
    return p


#: the report's plots, in reading order: the paper's Fig. 3-4 panels first.
PLOTS: tuple[PlotFn, ...] = (
    plot_trajectory_3d,
    plot_altitude,
    plot_u_z,
    plot_position_errors,
    plot_attitude_errors,
    plot_thrust,
    plot_torque,
    plot_observer,
    plot_eta_hat,
    plot_cbf,
    plot_detection,
)

#: ids of every plot figure the report always contains (drawn or marked unavailable)
PLOT_IDS: tuple[str, ...] = (
    "plot-trajectory-3d", "plot-altitude", "plot-u-z", "plot-position-errors",
    "plot-attitude-errors", "plot-thrust", "plot-torque", "plot-observer", "plot-eta-hat",
    "plot-cbf", "plot-detection",
)


def make_plots(ctx: PlotContext) -> list[Plot]:
    """Draw every panel. A panel that fails on unexpected data becomes a 'not available' entry
    naming the error instead of aborting the report (the summary is still worth reading)."""
    import matplotlib

    out: list[Plot] = []
    with matplotlib.rc_context(_RC):
        for fn, pid in zip(PLOTS, PLOT_IDS, strict=True):
            try:
                out.append(fn(ctx))
            except Exception as err:  # noqa: BLE001 - a bad panel must not lose the report
                _mpl().close("all")
                name = (fn.__doc__ or pid).strip().splitlines()[0]
                out.append(_empty(pid, name, "", f"could not be drawn: "
                                  f"{type(err).__name__}: {err}"))
            trim_heap()  # a panel's full-length columns are freed: memory flat in log length
    return out
