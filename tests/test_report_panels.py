"""The report panels' data helpers: min/max decimation (every extreme kept), envelopes,
intervals, column access and the time axis."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quadlog.report import panels as P

floats = st.one_of(st.floats(-1e6, 1e6), st.just(np.nan))


@settings(max_examples=150, deadline=None)
@given(y=arrays(np.float64, st.integers(1, 3000), elements=floats), bins=st.integers(1, 200))
def test_minmax_keeps_every_bins_extremes_in_order(y: np.ndarray, bins: int) -> None:
    t = np.arange(len(y), dtype=float) * 0.005
    w, nb = P.bins_for(len(y), bins)
    x = P.minmax_grid(t, w)
    yd = P.minmax(y, w)
    assert len(x) == len(yd) == 2 * nb <= 2 * bins + 2
    assert np.all(np.diff(x) >= 0)
    for b in range(nb):
        seg = y[b * w:(b + 1) * w]
        pair = yd[2 * b:2 * b + 2]
        assert x[2 * b] == t[b * w] and x[2 * b + 1] == t[min((b + 1) * w, len(y)) - 1]
        if np.isfinite(seg).any():
            assert set(pair) == {np.nanmin(seg), np.nanmax(seg)}
            i_lo, i_hi = np.nanargmin(seg), np.nanargmax(seg)
            assert pair[0] == seg[min(i_lo, i_hi)]  # in the order they occur
        else:
            assert np.isnan(pair).all()  # the gap still breaks the line


def test_a_one_sample_spike_survives() -> None:
    y = np.sin(np.linspace(0, 60, 30000))
    y[12345] = 5.0
    w, _ = P.bins_for(len(y), 800)
    assert 5.0 in P.minmax(y, w)


def test_envelope_mean_min_max() -> None:
    y = np.array([1.0, 3.0, np.nan, 5.0, np.nan, np.nan])
    mean, lo, hi = P.envelope(y, 2)
    np.testing.assert_array_equal(mean, [2, 2, 5, 5, np.nan, np.nan])
    np.testing.assert_array_equal(lo, [1, 1, 5, 5, np.nan, np.nan])
    np.testing.assert_array_equal(hi, [3, 3, 5, 5, np.nan, np.nan])


def test_intervals_basic_and_capped() -> None:
    t = np.arange(10, dtype=float)
    m = np.array([0, 1, 1, 0, 0, 1, 0, 0, 1, 1], dtype=bool)
    assert P.intervals(t, m) == [(1.0, 3.0), (5.0, 6.0), (8.0, 9.0)]
    assert P.intervals(t, np.zeros(10, bool)) == []
    assert P.intervals(t[:0], np.zeros(0, bool)) == []
    assert P.intervals(t[:3], np.array([np.nan, 1.0, np.nan])) == [(1.0, 2.0)]
    t = np.arange(20000) * 0.005
    spans = P.intervals(t, (np.arange(20000) % 2) == 0, max_count=100)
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
    np.testing.assert_allclose(P.time_axis(df), [0.0, 0.01])
    np.testing.assert_array_equal(P.time_axis(pd.DataFrame({"x": [1, 2, 3]})), [0, 1, 2])


def test_euler_angles_of_a_known_rotation() -> None:
    from quadlog.sim.plant import rpy_to_R

    R = rpy_to_R(0.1, -0.2, 2.5)
    df = pd.DataFrame({f"R_{i}{j}": [R[i, j]] for i in range(3) for j in range(3)})
    run = P.Run("r", df, np.zeros(1), {})
    got = [float(P.euler_deg("R", k)(run)[0]) for k in range(3)]  # type: ignore[index]
    np.testing.assert_allclose(got, np.degrees([0.1, -0.2, 2.5]), atol=1e-9)


def test_motor_thrusts_use_the_simulators_mixer() -> None:
    from quadlog.config import VehicleConfig
    from quadlog.sim.plant import QuadXMixer

    df = pd.DataFrame({"f": [14.7, 10.0], "tau_x": [0.1, 0.0], "tau_y": [0.0, -0.2],
                       "tau_z": [0.01, 0.0]})
    mixer = QuadXMixer(VehicleConfig())
    T = P.motor_thrusts(mixer.A_inv, "f", "tau")(P.Run("r", df, np.zeros(2), {}))
    assert P.motor_thrusts(None, "f", "tau")(P.Run("r", df, np.zeros(2), {})) is None
    np.testing.assert_allclose(T[0], mixer.motor_thrusts(14.7, [0.1, 0.0, 0.01]))  # type: ignore[index]
    np.testing.assert_allclose(T.sum(axis=1), df["f"])  # type: ignore[union-attr]
