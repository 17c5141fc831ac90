"""Tracking figures: steady-state RMSE after settling, against the reachable reference of every
safety layer.

Findings: tracking.position_rmse_m covers the whole run, transient included, against an s_d the
CBF cannot reach; the reachable-reference clamp was applied only with the CBF on, so sim_c
(CBF) passed and sim_c_apf failed although both settle at s_z ~ -0.722 m.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.metrics.tracking import steady_tracking


def test_steady_rmse_after_settling_against_a_given_reference():
    t = np.linspace(0, 10, 1001)
    z = -0.7 - 0.5 * np.exp(-2 * t) + 0.01 * np.sin(7 * t)
    s = np.column_stack([0 * t, 0 * t, z])
    d = steady_tracking(t, s, np.array([0.0, 0.0, -0.7]), 0.1)
    assert d["steady_reference"] == "given" and d["steady_window_rule"] == "after settling"
    assert d["settling_time_s"] == pytest.approx(np.log(5) / 2, abs=0.06)
    assert d["steady_window_s"][0] == pytest.approx(d["settling_time_s"], abs=1e-9)
    w = t >= d["steady_window_s"][0]
    expect = np.sqrt(np.mean((z[w] + 0.7) ** 2))  # the decaying tail and the ripple
    assert d["steady_position_rmse_m"] == pytest.approx(expect, rel=1e-9)
    whole = np.sqrt(np.mean((z + 0.7) ** 2))
    assert d["steady_position_rmse_m"] < 0.25 * whole  # the transient is out


def test_settled_mean_when_there_is_no_closed_form():
    t = np.linspace(0, 10, 1001)
    z = -0.722 - 0.5 * np.exp(-2 * t)
    s = np.column_stack([0 * t, 0 * t, z])
    d = steady_tracking(t, s, None, 0.1)
    assert d["steady_reference"] == "settled_mean"
    assert d["steady_s_ref_m"][2] == pytest.approx(-0.722, abs=1e-4)
    assert d["settling_time_s"] is not None
    never = steady_tracking(t, s + np.column_stack([t, 0 * t, 0 * t]), np.zeros(3), 0.1)
    assert never["settling_time_s"] is None and "not settled" in never["steady_window_rule"]


@pytest.mark.slow
def test_apf_run_is_judged_against_where_it_settles(tmp_path):
    from quadlog.replay import replay
    from quadlog.sim import get_scenario, simulate_to_log

    path = tmp_path / "apf.mcap"
    simulate_to_log(get_scenario("sim_c_apf").replace(duration_s=10.0), path, fmt="mcap",
                    images="none")
    r = replay(path, state_source="logged", report=False, overlay=False)
    tk = r.summary.tracking
    assert tk["settling_reference"] == "settled_mean"
    assert tk["steady_s_ref_m"][2] == pytest.approx(-0.72, abs=0.02)
    assert r.summary.verdicts["tracking_converged"]["status"] == "pass"
    assert "APF" in r.summary.verdicts["tracking_converged"]["detail"]
    assert tk["steady_position_rmse_m"] < tk["position_rmse_m"]
    # noisy_truth: not a vision estimate, so no vision error is reported
    assert tk["vision_rmse_m"] is None and tk["estimate_rmse_m"] is not None
    assert r.summary.safety["true_source"] == "simulator truth"
