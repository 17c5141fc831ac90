"""Tracking figures and verdicts."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.metrics.tracking import detection_stats, settling_time, tracking_summary
from quadlog.metrics.verdicts import verdicts


def test_settling_time():
    t = np.arange(10) * 0.5 + 2.0
    e = np.array([1, 0.5, 0.05, 0.2, 0.05, 0.01, 0.01, 0.0, 0.0, 0.0])
    assert settling_time(t, e, 0.1) == pytest.approx(2.0)  # from t[4] - t[0]
    assert settling_time(t, np.zeros(10), 0.1) == 0.0
    e2 = e.copy()
    e2[-1] = 1.0
    assert settling_time(t, e2, 0.1) is None


def test_detection_stats():
    t = np.arange(10) * 0.05
    n = np.array([1, 1, 0, 0, 1, 0, 1, 1, 0, 0])
    d = detection_stats(t, n)
    assert d["detection_rate"] == pytest.approx(0.5)
    assert d["dropouts"] == 3
    assert d["longest_dropout_s"] == pytest.approx(0.15)  # frame 1 -> frame 4
    assert detection_stats(np.array([]), np.array([]))["detection_rate"] is None


def test_tracking_summary_norms():
    t = np.arange(4.0)
    e_p = np.array([[3.0, 4, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])
    out = tracking_summary(t, e_p, np.zeros((4, 3)), np.ones((4, 3)), settle_band_m=0.1,
                           s_est=np.zeros((4, 3)), s_true=np.full((4, 3), 2.0))
    assert out["position_rmse_m"] == pytest.approx(2.5)
    assert out["position_max_m"] == 5.0
    assert out["omega_rmse_rad_s"] == pytest.approx(np.sqrt(3))
    assert out["vision_rmse_m"] == pytest.approx(np.sqrt(12))
    assert out["settling_time_s"] == 1.0
    assert out["position_true_rmse_m"] is None


def _summary(th=0.01, min_true=0.2, viol=0, settle=3.0):
    return {"commands": {"present": True, "n_compared": 10,
                         "thrust": {"rmse_N": th}, "torque": {"rmse_Nm": [0.0, 0.0, 0.0]}},
            "safety": {"min_clearance_m": 0.5, "min_clearance_true_m": min_true},
            "observer": {"eta_f_source": "truth", "bound_violations": viol,
                         "max_error_over_bound": 0.5},
            "tracking": {"position_rmse_m": 0.3, "settling_time_s": settle}}


def test_verdicts():
    kw = dict(gamma=0.7, thrust_tol_N=0.05, torque_tol_Nm=0.01, settle_band_m=0.1)
    v = verdicts(_summary(), **kw)
    assert {k: x["status"] for k, x in v.items()} == {
        "commands_match": "pass", "safety": "pass", "observer_bound": "pass",
        "tracking_converged": "pass", "overall": "pass"}
    v = verdicts(_summary(th=1.0, min_true=-0.1, viol=3, settle=None), **kw)
    assert v["overall"]["status"] == "fail"
    assert all(v[k]["status"] == "fail" for k in ("commands_match", "safety", "observer_bound",
                                                   "tracking_converged"))
    v = verdicts({"commands": {"present": False}}, **kw)
    assert v["commands_match"]["status"] == "n/a" and v["overall"]["status"] == "n/a"


def test_commands_verdict_notes_open_loop_sources():
    kw = dict(gamma=0.7, thrust_tol_N=0.05, torque_tol_Nm=0.01, settle_band_m=0.1)
    s = _summary(th=1.0)
    s["state_source"] = "vision"
    v = verdicts(s, **kw)["commands_match"]
    assert v["status"] == "fail" and any("open-loop" in x for x in v["details"])
    s["state_source"] = "logged"
    assert "open-loop" not in verdicts(s, **kw)["commands_match"]["detail"]


def test_feasible_reference_clamps_only_with_cbf_inside_gamma():
    from quadlog.metrics.tracking import feasible_reference

    sd, c = feasible_reference(np.array([0.1, 0.0, -0.4]), 0.7, True)
    assert c and sd.tolist() == [0.1, 0.0, -0.7]
    sd, c = feasible_reference(np.array([0.0, 0.0, 0.3]), 0.7, True)  # below: sign kept
    assert c and sd[2] == 0.7
    sd, c = feasible_reference(np.array([0.0, 0.0, 0.0]), 0.7, True)  # on the target: above
    assert c and sd[2] == -0.7
    for args in ((np.array([0.0, 0.0, -0.4]), 0.7, False), (np.array([0.0, 0.0, -1.0]), 0.7,
                                                              True)):
        sd, c = feasible_reference(*args)
        assert not c and sd.tolist() == args[0].tolist()


def test_settling_against_cbf_feasible_reference():
    """A vehicle held at |s_z| = gamma by the CBF, reference 0.4 m above: ||e_p|| = 0.3 m never
    settles in a 0.1 m band, ||s - s_d'|| does; the verdict says which reference it used."""
    from quadlog.metrics.tracking import feasible_reference

    gamma, band = 0.7, 0.1
    t = np.linspace(0.0, 5.0, 501)
    z = -gamma - 0.5 * np.exp(-t)  # descends onto the CBF boundary
    s = np.stack([np.zeros_like(t), np.zeros_like(t), z], axis=1)
    s_d = np.array([0.0, 0.0, -0.4])
    e_p = s - s_d
    plain = tracking_summary(t, e_p, np.zeros((t.size, 3)), np.zeros((t.size, 3)),
                             settle_band_m=band)
    assert plain["settling_time_s"] is None and plain["settling_reference"] == "s_d"
    sd_f, clamped = feasible_reference(s_d, gamma, True)
    out = tracking_summary(t, e_p, np.zeros((t.size, 3)), np.zeros((t.size, 3)),
                           settle_band_m=band, s=s, s_ref=sd_f, reference="cbf_feasible")
    t_expect = float(t[np.flatnonzero(0.5 * np.exp(-t) > band)[-1] + 1])  # 0.5 e^-t = band
    assert clamped and out["settling_time_s"] == pytest.approx(t_expect)
    assert out["settling_time_s"] == pytest.approx(np.log(0.5 / band), abs=0.011)
    assert out["settling_reference"] == "cbf_feasible" and out["settling_s_d_m"][2] == -gamma
    kw = dict(gamma=gamma, thrust_tol_N=0.05, torque_tol_Nm=0.01, settle_band_m=band)
    summ = _summary()
    summ["tracking"] = out
    v = verdicts(summ, **kw)["tracking_converged"]
    assert v["status"] == "pass" and "s_d'" in v["detail"] and "-0.7" in v["detail"]
    assert any("CBF" in x for x in v["details"])
    summ["tracking"] = plain
    v = verdicts(summ, **kw)["tracking_converged"]
    assert v["status"] == "fail" and "s_d'" not in v["detail"]


def test_every_position_figure_is_against_the_reachable_reference():
    """A vehicle held on the CBF boundary |s_z| = gamma under s_d 0.4 m above: against s_d'
    the whole-run RMSE and max are the transient's only, against the raw s_d they keep the
    constant 0.3 m offset, under their own names (Sim B: 0.414 m vs 0.123 m)."""
    from quadlog.metrics.tracking import reachable_reference

    gamma = 0.7
    t = np.linspace(0.0, 5.0, 501)
    z = np.full_like(t, -gamma)
    s = np.stack([np.zeros_like(t), np.zeros_like(t), z], axis=1)
    s_d = np.array([0.0, 0.0, -0.4])
    kind, ref = reachable_reference(t, s, s_d, gamma, cbf=True, apf=False)
    assert kind == "cbf_feasible" and ref[2] == -gamma
    out = tracking_summary(t, s - s_d, np.zeros((t.size, 3)), np.zeros((t.size, 3)),
                           settle_band_m=0.1, s_true=s, e_p_true=s - s_d, s_est=s, s=s,
                           s_ref=ref, reference=kind)
    assert out["position_rmse_m"] == 0.0 and out["position_max_m"] == 0.0
    assert out["position_true_rmse_m"] == 0.0
    assert out["position_rmse_sd_m"] == pytest.approx(0.3)
    assert out["position_true_rmse_sd_m"] == pytest.approx(0.3)
    assert out["settling_time_s"] == 0.0 and out["position_reference"] == "cbf_feasible"
    # the APF: the settled mean; no safety layer: s_d itself
    kind, ref = reachable_reference(t, s + 0.05, s_d, gamma, cbf=False, apf=True)
    assert kind == "settled_mean" and ref[2] == pytest.approx(-gamma + 0.05)
    kind, ref = reachable_reference(t, s, s_d, gamma, cbf=False, apf=False)
    assert kind == "s_d" and ref.tolist() == s_d.tolist()
