"""Plot helpers: min/max decimation keeps every extreme, interval extraction, SVG id scoping,
column access on missing / NaN / non-numeric data, the time axis fallbacks."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quadlog.report import plots as P

floats = st.one_of(st.floats(-1e6, 1e6), st.just(np.nan))


@settings(max_examples=150, deadline=None)
@given(y=arrays(np.float64, st.integers(0, 3000), elements=floats), bins=st.integers(1, 200))
def test_decimation_keeps_extremes_and_order(y: np.ndarray, bins: int) -> None:
    t = np.arange(len(y), dtype=float) * 0.005
    td, yd = P.decimate_minmax(t, y, bins)
    assert len(td) == len(yd)
    if len(y) <= 2 * bins:
        assert td is t and yd is y
        return
    # a subset of the original samples, in strictly increasing time
    assert np.all(np.diff(td) > 0)
    idx = np.rint(td / 0.005).astype(int)
    np.testing.assert_array_equal(yd, y[idx])
    # at most two samples per bin plus one NaN marker for an empty bin
    w = int(np.ceil(len(y) / bins))
    nb = int(np.ceil(len(y) / w))
    assert len(td) <= 2 * nb
    finite = np.isfinite(y)
    if finite.any():
        # the global extremes survive, and so does the extreme of every bin
        assert np.nanmax(yd) == np.nanmax(y) and np.nanmin(yd) == np.nanmin(y)
        for b in range(nb):
            seg = y[b * w:(b + 1) * w]
            sel = yd[(idx >= b * w) & (idx < (b + 1) * w)]
            if np.isfinite(seg).any():
                assert np.nanmax(sel) == np.nanmax(seg)
                assert np.nanmin(sel) == np.nanmin(seg)
            else:
                assert len(sel) == 1 and np.isnan(sel[0])  # the gap still breaks the line


def test_decimation_reduces_a_long_signal() -> None:
    t = np.linspace(0, 60, 12000)
    y = np.sin(t)
    y[6000] = 5.0  # a one-sample spike must survive
    td, yd = P.decimate_minmax(t, y, 750)
    assert len(td) <= 1500
    assert 5.0 in yd


def test_intervals_basic_and_merge() -> None:
    t = np.arange(10, dtype=float)
    m = np.array([0, 1, 1, 0, 0, 1, 0, 0, 1, 1], dtype=bool)
    assert P.intervals(t, m) == [(1.0, 3.0), (5.0, 6.0), (8.0, 9.0)]
    # the gaps (3 -> 5, 6 -> 8) are 2 s long
    assert P.intervals(t, m, merge_gap_s=1.9) == [(1.0, 3.0), (5.0, 6.0), (8.0, 9.0)]
    assert P.intervals(t, m, merge_gap_s=2.0) == [(1.0, 9.0)]
    assert P.intervals(t, np.zeros(10, bool)) == []
    assert P.intervals(t[:0], np.zeros(0, bool)) == []
    # NaN is not "true"
    assert P.intervals(t[:3], np.array([np.nan, 1.0, np.nan])) == [(1.0, 2.0)]


def test_intervals_are_capped() -> None:
    t = np.arange(20000) * 0.005
    m = (np.arange(20000) % 2) == 0  # toggles every step: 10000 runs
    spans = P.intervals(t, m, max_count=100)
    assert 0 < len(spans) <= 100
    assert spans[0][0] == 0.0 and spans[-1][1] == pytest.approx(t[-1])


def test_col_handles_missing_nan_bool_and_junk() -> None:
    df = pd.DataFrame({"a": [1.0, np.nan], "b": [np.nan, np.nan], "c": [True, False],
                       "d": ["x", "y"], "e": pd.array([True, None], dtype=object)})
    np.testing.assert_array_equal(P.col(df, "a"), [1.0, np.nan])
    assert P.col(df, "b") is None
    assert P.col(df, "zz") is None
    np.testing.assert_array_equal(P.col(df, "c"), [1.0, 0.0])
    assert P.col(df, "d") is None
    np.testing.assert_array_equal(P.col(df, "e"), [1.0, np.nan])
    assert P.col(df.iloc[0:0], "a") is None


def test_time_axis_fallbacks() -> None:
    df = pd.DataFrame({"stamp_ns": np.array([5_000_000_000, 5_010_000_000], dtype=np.int64)})
    ctx = P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81)
    np.testing.assert_allclose(ctx.t_s, [0.0, 0.01])
    ctx = P.PlotContext.build(pd.DataFrame({"x": [1, 2, 3]}), gamma_m=0.7, s_d_m=[0, 0, -1],
                              g_mps2=9.81)
    np.testing.assert_array_equal(ctx.t_s, [0, 1, 2])
    with pytest.raises(ValueError):
        P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81, fmt="gif")


def test_scope_svg_prefixes_every_id_and_reference() -> None:
    svg = ('<?xml version="1.0"?>\n<!DOCTYPE svg>\n<svg xmlns="http://www.w3.org/2000/svg" '
           'width="10pt"><metadata>junk</metadata><defs><clipPath id="p1a"><rect x="0.123456"/>'
           '</clipPath><path id="m2b" d="M 0.123456 1.987654 L 3 4"/></defs>'
           '<g clip-path="url(#p1a)"><use xlink:href="#m2b" x="1.55555"/></g></svg>')
    out = P._scope_svg(svg, "plot-x", "A <title>")
    assert out.startswith("<svg ")
    assert "<?xml" not in out and "DOCTYPE" not in out and "metadata" not in out
    assert 'id="plot-x-p1a"' in out and "url(#plot-x-p1a)" in out
    assert 'id="plot-x-m2b"' in out and 'href="#plot-x-m2b"' in out
    assert 'd="M 0.1 2 L 3 4"' in out
    assert 'x="1.6"' in out
    assert '<title id="plot-x-title">A &lt;title&gt;</title>' in out
    assert 'role="img" aria-labelledby="plot-x-title"' in out


def test_each_plot_returns_markup_or_a_reason() -> None:
    from quadlog.report.synthetic import synthetic_traces

    df = synthetic_traces(4.0, 200.0)
    ctx = P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81)
    plots = P.make_plots(ctx)
    assert [p.id for p in plots] == list(P.PLOT_IDS)
    for p in plots:
        assert p.markup and not p.missing, p.id
        assert p.title and p.caption and p.alt
        assert re.search(r"\[[^\]]+\]", p.markup), f"{p.id}: no unit in the axis labels"
    # drop a group of columns: only those panels become unavailable
    ctx2 = P.PlotContext.build(df.drop(columns=["n_tags", "vision_stale", "input_age_s"]),
                               gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81)
    by_id = {p.id: p for p in P.make_plots(ctx2)}
    assert by_id["plot-detection"].missing
    assert all(by_id[i].markup for i in P.PLOT_IDS if i != "plot-detection")


def test_negative_n_tags_means_no_detector() -> None:
    from quadlog.report.synthetic import synthetic_traces

    df = synthetic_traces(2.0, 200.0)
    df["n_tags"] = -1  # replay's marker in logged/mocap modes
    ctx = P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81)
    p = P.plot_detection(ctx)
    assert p.markup and "no detections in this replay" in p.markup
    assert not any("frames with no tag" in n for n in p.notes)
    df["n_tags"] = 2
    p = P.plot_detection(P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81))
    assert "no detections" not in (p.markup or "")
    assert "frames with no tag: 0.0 % of steps" in p.notes


def test_altitude_marks_when_gamma_was_entered() -> None:
    from quadlog.report.synthetic import synthetic_traces

    df = synthetic_traces(4.0, 200.0, mocap=False)
    ctx = P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81)
    assert "Vertical red bands" not in P.plot_altitude(ctx).caption  # never below gamma
    df.loc[100:150, "s_z"] = -0.3  # 0.3 m above the target, inside gamma = 0.7 m
    p = P.plot_altitude(P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81))
    assert "Vertical red bands" in p.caption and "|s_z| &lt; gamma (estimate)" in p.markup
