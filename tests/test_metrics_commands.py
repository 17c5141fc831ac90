"""Command comparison from independent computations and limit cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlog.metrics.commands import best_lag, compare_channel, compare_commands, pearson


def test_identical_signals_are_exact():
    t = np.arange(200) * 0.005
    x = np.sin(3 * t) + 5
    c = compare_channel(t, x, x.copy(), tol=1e-6, max_lag_s=0.05)
    assert c.rmse == 0 and c.max_abs == 0 and c.bias == 0 and c.rel_rmse == 0
    assert c.lag_s == 0 and c.first_divergence_s is None
    assert c.corr == pytest.approx(1.0)


def test_constant_offset_gives_bias_rmse_and_first_divergence():
    t = np.arange(100) * 0.01
    log = np.cos(t)
    rec = log + 0.3
    rec[:10] = log[:10]  # diverges from t = 0.10
    c = compare_channel(t, log, rec, tol=0.1, max_lag_s=0.0)
    err = rec - log
    assert c.rmse == pytest.approx(math.sqrt(np.mean(err**2)))
    assert c.bias == pytest.approx(err.mean())
    assert c.max_abs == pytest.approx(0.3)
    assert c.first_divergence_s == pytest.approx(0.10)
    assert c.rel_rmse == pytest.approx(c.rmse / math.sqrt(np.mean(log**2)))


def test_lag_recovered_with_sign():
    t = np.arange(1000) * 0.005
    rec = np.sin(2 * math.pi * 1.3 * t)
    k = 7
    log = np.empty_like(rec)
    log[k:] = rec[:-k]  # logged(t) = recomputed(t - 7 dt): logged lags
    log[:k] = rec[0]
    assert best_lag(t, log, rec, 0.1) == pytest.approx(k * 0.005)
    assert best_lag(t, rec, log, 0.1) == pytest.approx(-k * 0.005)
    # a lag outside the search range is not found
    assert abs(best_lag(t, log, rec, 0.02)) <= 0.02 + 1e-12


def test_nan_pairs_are_ignored():
    t = np.arange(10.0)
    a = np.arange(10.0)
    b = a + 1
    b[3] = np.nan
    c = compare_channel(t, a, b, tol=5, max_lag_s=0)
    assert c.n == 9 and c.rmse == pytest.approx(1.0) and c.bias == pytest.approx(1.0)


def test_pearson_matches_numpy_and_constant_is_none():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=50), rng.normal(size=50)
    assert pearson(a, b) == pytest.approx(np.corrcoef(a, b)[0, 1])
    assert pearson(np.ones(10), b[:10]) is None


def test_zero_logged_channel_relative_rmse():
    t = np.arange(5.0)
    assert compare_channel(t, np.zeros(5), np.zeros(5), tol=1, max_lag_s=0).rel_rmse == 0.0
    assert compare_channel(t, np.zeros(5), np.ones(5), tol=1, max_lag_s=0).rel_rmse is None


def test_compare_commands_shape_and_keys():
    t = np.arange(50) * 0.01
    f = 14.7 + np.sin(t)
    tau = np.stack([np.sin(t), np.cos(t), 0.1 * t], axis=1)
    out = compare_commands(t, f, tau, f + 0.01, tau * 1.1, thrust_tol_N=0.05,
                           torque_tol_Nm=0.01, max_lag_s=0.02)
    assert out["n_compared"] == 50
    assert out["thrust"]["rmse_N"] == pytest.approx(0.01)
    assert out["thrust"]["first_divergence_s"] is None
    assert len(out["torque"]["rmse_Nm"]) == 3
    assert out["torque"]["rmse_Nm"][0] == pytest.approx(0.1 * math.sqrt(np.mean(np.sin(t) ** 2)))
    assert out["torque"]["rel_rmse"][1] == pytest.approx(0.1)
