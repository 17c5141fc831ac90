"""eta_f reconstruction from (7) and the bound statistics."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.metrics.observer import (
    U_applied,
    bound_stats,
    filtered_derivative,
    moving_mean,
    observer_summary,
    reconstruct_eta_f,
)


def test_derivative_exact_on_lines_nonuniform():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 10, 500))
    x = np.stack([3 * t + 1, -2 * t, 0 * t + 4], axis=1)
    d = filtered_derivative(t, x, 0.2)
    ok = np.all(np.isfinite(d), axis=1)
    assert ok.mean() > 0.95
    assert np.allclose(d[ok], [3, -2, 0], atol=1e-8)


def test_derivative_of_sine_and_mean():
    t = np.arange(0, 5, 0.005)
    d = filtered_derivative(t, np.sin(t), 0.05)
    assert np.max(np.abs(d[20:-20] - np.cos(t[20:-20]))) < 1e-3
    m = moving_mean(t, np.ones((t.size, 2)), 0.1)
    assert np.allclose(m, 1.0)


def test_reconstruct_eta_f_recovers_known_disturbance():
    # build e_v by integrating (7) exactly: e_v' = -(f/m) R e3 + g e3 + eta_f
    m, g = 1.5, 9.81
    t = np.arange(0, 4, 0.002)
    eta = np.stack([0.5 * np.cos(t), 0.5 * np.cos(t), 0.5 * np.sin(t)], axis=1)
    f = m * (g + 0.3 * np.sin(2 * t))
    ang = 0.2 * np.sin(t)
    R = np.zeros((t.size, 3, 3))
    R[:, 0, 0] = 1
    R[:, 1, 1] = np.cos(ang)
    R[:, 1, 2] = -np.sin(ang)
    R[:, 2, 1] = np.sin(ang)
    R[:, 2, 2] = np.cos(ang)
    acc = U_applied(f, R, m) + eta
    acc[:, 2] += g
    # trapezoidal integration
    ev = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (acc[1:] + acc[:-1]) * 0.002, axis=0)])
    rec = reconstruct_eta_f(t, ev, f, R, m, g, 0.05)
    inner = slice(50, -50)
    assert np.max(np.abs(rec[inner] - eta[inner])) < 2e-3


def test_bound_stats():
    t = np.arange(5.0)
    out = bound_stats(t, np.array([0.1, 0.5, 2.0, 0.2, np.nan]), np.array([1, 1, 1, 0.1, 1.0]))
    assert out["violations"] == 2
    assert out["max_ratio"] == pytest.approx(2.0) and out["worst_time_s"] == 2.0


def test_observer_summary_none_and_values():
    t = np.arange(3.0)
    eh = np.zeros((3, 3))
    out = observer_summary(t, eh, None, np.array([3, 2, 1.0]), np.array([1, 1, 1.0]), None)
    assert out["eta_f_source"] is None and out["bound_violations"] is None
    assert out["M_b_final"] == 1.0
    ef = np.array([[0, 0, 0.5], [0, 0, 1.5], [0, 0, 0.1]])
    out = observer_summary(t, eh, ef, np.array([3, 2, 1.0]), np.array([1, 1, 1.0]), "truth")
    assert out["eta_f_source"] == "truth"
    assert out["bound_violations"] == 0 and out["tight_bound_violations"] == 1
    assert out["max_error_over_tight_bound"] == pytest.approx(1.5)
