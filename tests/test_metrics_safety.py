"""Safety margins (40) and CBF activity from hand-built traces."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.metrics.safety import (
    below_gamma_time,
    cbf_activity,
    clearance,
    h_of_s,
    safety_summary,
    step_durations,
    violation_intervals,
)


def test_h_and_clearance_signs_and_evenness():
    s_z = np.array([-1.0, -0.7, -0.5, 0.5, 1.0])
    assert np.allclose(h_of_s(s_z, 0.7), s_z**2 - 0.49)
    assert np.allclose(clearance(s_z, 0.7), [0.3, 0.0, -0.2, -0.2, 0.3])
    # h >= 0 exactly when clearance >= 0
    assert np.array_equal(h_of_s(s_z, 0.7) >= 0, clearance(s_z, 0.7) >= 0)


def test_step_durations_rule():
    assert np.allclose(step_durations(np.array([0.0, 0.1, 0.3])), [0.1, 0.2, 0.2])
    assert step_durations(np.array([2.0])).tolist() == [0.0]


def test_violation_intervals_and_time_below():
    t = np.arange(10) * 0.1
    c = np.array([0.2, 0.1, -0.1, -0.3, 0.1, 0.2, -0.05, 0.3, -0.2, -0.1])
    iv = violation_intervals(t, c, "estimate")
    assert [(round(i["start_s"], 9), round(i["end_s"], 9)) for i in iv] == [
        (0.2, 0.4), (0.6, 0.7), (0.8, 1.0)]
    assert [i["min_clearance_m"] for i in iv] == [-0.3, -0.05, -0.2]
    below, frac = below_gamma_time(t, c)
    assert below == pytest.approx(0.5) and frac == pytest.approx(0.5)


def test_nan_breaks_runs_and_is_ignored():
    t = np.arange(5.0)
    c = np.array([-1.0, np.nan, -1.0, 1.0, 1.0])
    assert len(violation_intervals(t, c)) == 2
    below, frac = below_gamma_time(t, c)
    assert below == pytest.approx(2.0) and frac == pytest.approx(0.5)


def test_safety_summary_truth_and_estimate():
    t = np.linspace(0, 1, 11)
    s_est = -np.linspace(1.0, 0.8, 11)
    s_true = -np.linspace(1.0, 0.6, 11)
    out = safety_summary(t, s_est, 0.7, s_true)
    assert out["min_clearance_m"] == pytest.approx(0.1)
    assert out["min_clearance_time_s"] == pytest.approx(1.0)
    assert out["min_clearance_true_m"] == pytest.approx(-0.1)
    assert out["time_below_gamma_s"] == 0.0
    assert out["time_below_gamma_true_s"] > 0
    assert all(v["source"] == "truth" for v in out["violations"])


def test_cbf_activity():
    U = np.zeros((4, 3))
    U_c = np.array([[0, 0, 0], [0, 0, -1.0], [0, 0, -3.0], [0, 0, 0]])
    out = cbf_activity([False, True, True, False], U, U_c, [1.0, 0.0, 0.0, 2.0],
                       ["closed_form"] * 3 + ["solved"], [0, 0, 0, 12])
    assert out["cbf_active_fraction"] == 0.5
    assert out["correction_max"] == 3.0 and out["correction_mean"] == 1.0
    assert out["qp_slack_min"] == 0.0
    assert out["qp_status_counts"] == {"closed_form": 3, "solved": 1}
    assert out["qp_iter_max"] == 12
