"""The re-flight from the physics (quadlog.whatif.reflight / api), on simulator runs whose
disturbances, target motion, initial state and estimation errors are exactly known
(tests/whatif_truth.py), so that what is tested is the re-flight itself.

- the baseline re-flight of an ideal-estimator flight reproduces it: <= 1 cm position RMSE over
  10 s (what is left is the IMU's noise and its zero-order hold, which the flown controller saw
  and the re-flown one does not: ~0.1 mm);
- a time-only-disturbance flight with the CBF on (Sim B), re-flown with the CBF off, enters
  gamma, and its predicted minimum clearance agrees within 2 cm with simulating the CBF-off
  flight from the same start, disturbance series and estimator noise realisation (same seed);
- a candidate identical to the baseline gives identical figures (also through the executor's
  processes);
- a diverging candidate is stopped and marked diverged with its time; the others complete.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from whatif_truth import inputs_from_sim

from quadlog.sim.runner import simulate
from quadlog.sim.scenario import get_scenario
from quadlog.whatif.api import run_verdicts, whatif
from quadlog.whatif.reflight import DivergenceRule, reflight

NOISY = {"sensors": {"noisy_truth": {"position_noise": 0.005, "velocity_noise": 0.02}}}


def _pos_rmse(a: np.ndarray, b: np.ndarray) -> float:
    return math.sqrt(float(np.mean(np.sum((a - b) ** 2, axis=1))))


def test_baseline_reflight_of_an_ideal_estimator_flight_reproduces_it_to_1_cm():
    sc = get_scenario("sim_b")  # ideal measurements of s, e_v (sim_a.toml)
    res = simulate(sc, duration_s=10.0, seed=3)
    r = reflight(inputs_from_sim(res), sc.config, estimator="ideal", actuator_limits=False)
    assert r.status == "ok" and len(r.traces) == len(res.t_s)
    p = r.traces[[f"p_vehicle_{a}" for a in "xyz"]].to_numpy()
    err = _pos_rmse(p, res.p)
    assert err <= 0.01, err
    assert err < 1e-3  # measured ~1e-4 m: the IMU noise the flown controller saw


def test_replayed_error_reproduces_a_noisy_flight():
    """The flight's estimation error handed back to the re-flown controller reproduces a noisy
    flight as closely as the ideal case; without it (ideal) the trajectory differs by the
    noise's effect, which the replayed error removes."""
    sc = get_scenario("sim_b").with_overrides(NOISY)
    res = simulate(sc, duration_s=4.0, seed=4)
    inp = inputs_from_sim(res)
    rep = reflight(inp, sc.config, estimator="replayed-error", actuator_limits=False)
    ide = reflight(inp, sc.config, estimator="ideal", actuator_limits=False)
    cols = [f"p_vehicle_{a}" for a in "xyz"]
    e_rep = _pos_rmse(rep.traces[cols].to_numpy(), res.p)
    e_ide = _pos_rmse(ide.traces[cols].to_numpy(), res.p)
    assert e_rep < 1e-3
    assert e_ide > 3 * e_rep  # the noise moved the flown vehicle; ideal does not know it


def test_cbf_off_candidate_enters_gamma_and_agrees_with_simulating_it():
    sc = get_scenario("sim_b").with_overrides(NOISY)  # CBF on, time-only disturbances
    dur, seed = 6.5, 7
    flown = simulate(sc, duration_s=dur, seed=seed)
    assert flown.clearance_true_m.min() > -0.02  # the CBF held gamma (to its noise)
    off = sc.config.with_overrides({"controller": {"cbf": False}})
    r = whatif(None, candidates=[("cbf_off", off)], baseline_config=sc.config,
               reconstruction=inputs_from_sim(flown), logged=(flown.p, None),
               actuator_limits=False, workers=1)
    pred = r.run("cbf_off").figures["safety"]["min_clearance_true_m"]
    direct = simulate(sc.replace(config=off), duration_s=dur, seed=seed)
    assert pred < 0  # the candidate enters the collision radius
    assert abs(pred - float(direct.clearance_true_m.min())) <= 0.02
    assert r.fidelity["position_rmse_m"] < 0.01


def test_identical_candidate_gives_identical_figures_through_the_executor():
    sc = get_scenario("sim_b").with_overrides(NOISY)
    res = simulate(sc, duration_s=2.0, seed=2)
    same = sc.config.with_overrides({"controller": {"kp": sc.config.controller.kp}})
    r = whatif(None, candidates=[("same", same)], baseline_config=sc.config,
               reconstruction=inputs_from_sim(res), logged=(res.p, None),
               actuator_limits=False, workers=2)
    b, c = r.baseline, r.candidates[0]
    assert c.config_hash == b.config_hash and c.changed_keys == []
    assert b.figures == c.figures and b.verdicts == c.verdicts
    assert b.traces.equals(c.traces)


def test_a_diverging_candidate_is_marked_and_the_others_complete(tmp_path):
    """Two ways to diverge. kr2 = 300: (kr3 + kr2)/J_xx * dt = 8 at 500 Hz, far outside the
    forward-Euler stable range of the attitude loop (ERRATA "Sample rate"): the state blows up
    within steps (position rule). kr1, kr2, kr3 = 0.1, 0.1, 0.05: too weak to reject
    d_tau = 1 N m, the vehicle tumbles (||e_R|| > pi/2 for 0.5 s)."""
    sc = get_scenario("sim_b")
    res = simulate(sc, duration_s=3.0, seed=1)
    bad = sc.config.with_overrides({"controller": {"kr2": 300.0}})
    limp = sc.config.with_overrides({"controller": {"kr1": 0.1, "kr2": 0.1, "kr3": 0.05}})
    r = whatif(None, candidates=[("unstable", bad), ("limp", limp), ("paper", sc.config)],
               baseline_config=sc.config, reconstruction=inputs_from_sim(res),
               logged=(res.p, None), actuator_limits=False, workers=1, out_dir=tmp_path)
    u = r.run("unstable")
    assert u.status == "diverged" and u.diverged_t_s is not None and u.diverged_t_s < 0.5
    assert "position error" in (u.detail or "")
    lp = r.run("limp")
    assert lp.status == "diverged" and lp.diverged_t_s is not None
    assert "e_R" in (lp.detail or "")
    t_from = float((lp.detail or "").split("from t = ")[1].split(" s")[0])
    assert lp.diverged_t_s - t_from == pytest.approx(0.5, abs=0.003)
    for run in (u, lp):
        assert len(run.traces) < len(res.t_s)
        assert run.verdicts["overall"]["status"] == "fail"
        assert run.verdicts["safety"]["status"] == "diverged"
        assert run.verdicts["safety"]["detail"].startswith("diverged at t = ")
    assert r.run("paper").status == "ok" and len(r.run("paper").traces) == len(res.t_s)
    assert r.baseline.status == "ok"
    d = r.to_dict()
    assert [c["status"] for c in d["candidates"]] == ["diverged", "diverged", "ok"]
    # the files are written, partial runs included: strict JSON, the overlay's topics of a
    # diverged run end where it stopped, the report shows the status
    import json

    from quadlog.bagio import open_log

    doc = json.loads((tmp_path / "whatif.json").read_text())
    assert doc["candidates"][1]["diverged_t_s"] == pytest.approx(lp.diverged_t_s)
    with open_log(str(tmp_path / "whatif.mcap")) as lg:
        n = {t: sum(1 for _ in lg.iter_messages(t)) for t in
             ("/quadlog/whatif/limp/pose", "/quadlog/whatif/paper/pose")}
    assert n["/quadlog/whatif/limp/pose"] == len(lp.traces) < n["/quadlog/whatif/paper/pose"]
    html = (tmp_path / "report.html").read_text()
    assert "diverged at" in html


def test_the_divergence_rule_needs_half_a_second_above_pi_over_2():
    """An attitude error above pi/2 for less than 0.5 s is not a divergence; the rule's
    position limit stops a run at once."""
    sc = get_scenario("sim_b")
    res = simulate(sc, duration_s=1.0, seed=1)
    inp = inputs_from_sim(res)
    r = reflight(inp, sc.config, estimator="ideal", actuator_limits=False,
                 divergence=DivergenceRule(position_m=0.05))
    assert r.status == "diverged" and r.diverged_t_s == 0.0
    assert "position error" in (r.diverged_detail or "")
    v = run_verdicts("diverged", {}, sc.config, 1.5, "x")
    assert v["overall"]["status"] == "fail"


def test_saturation_is_reported_with_and_without_limits():
    """Sim B's d_tau = 1 N m on z needs a yaw moment the quad-X mixer cannot make with
    c_tau = 0.016 m and 8 N motors: the commanded wrench is outside the limits."""
    sc = get_scenario("sim_b")
    res = simulate(sc, duration_s=1.0, seed=1)
    inp = inputs_from_sim(res)
    free = reflight(inp, sc.config, estimator="ideal", actuator_limits=False)
    assert free.traces["saturated"].mean() > 0.5
    assert (free.traces["f_applied"] == free.traces["f"]).all()
    lim = reflight(inp, sc.config, estimator="ideal", actuator_limits=True)
    assert lim.traces["saturated"].any()
    assert not np.allclose(lim.traces["tau_applied_z"], lim.traces["tau_z"])


def test_unknown_estimator_is_bad_input():
    from quadlog.errors import UsageError

    sc = get_scenario("sim_b")
    res = simulate(sc, duration_s=0.2, seed=1)
    with pytest.raises(UsageError, match="estimator"):
        reflight(inputs_from_sim(res), sc.config, estimator="oracle")


@pytest.mark.slow
def test_vision_estimator_reflies_a_vision_flight_to_a_centimetre():
    """The vision estimator renders the tag from the re-flown pose and runs the real detection
    and Kalman filter: on a vision-flown Sim B (ideal IMU aside) it reproduces the flight to
    about its own estimation noise (a new render-noise realisation: measured ~4 mm)."""
    sc = get_scenario("sim_b")
    res = simulate(sc, duration_s=2.0, seed=2, estimator="vision")
    r = reflight(inputs_from_sim(res), sc.config, estimator="vision", actuator_limits=False)
    assert r.status == "ok" and len(r.traces) > 0.9 * len(res.t_s)
    idx = np.searchsorted(res.stamp_ns, r.traces["stamp_ns"].to_numpy())
    p = r.traces[[f"p_vehicle_{a}" for a in "xyz"]].to_numpy()
    assert _pos_rmse(p, res.p[idx]) < 0.01
    assert any("vision estimator" in n for n in r.notes)


def test_a_flight_with_motor_lag_is_reflown_with_the_lag():
    """The flyable Sim B flies with the motor model on (PX4's desaturation, a 30 ms first-order
    lag). Its baseline re-flight models the same lag and reproduces the flight; re-flown as if
    the motors answered at once, the trajectory departs by far more."""
    import dataclasses

    sc = get_scenario("sim_b_flyable")
    assert sc.config.vehicle.motor_limits and sc.config.vehicle.motor_lag
    res = simulate(sc, duration_s=4.0, seed=3)
    inp = inputs_from_sim(res)
    cols = [f"p_vehicle_{a}" for a in "xyz"]
    r = reflight(inp, sc.config, estimator="ideal", actuator_limits=True)
    assert r.status == "ok"
    assert any("motor lag on" in n for n in r.notes)
    err = _pos_rmse(r.traces[cols].to_numpy(), res.p)
    no_lag = sc.config.replace(vehicle=dataclasses.replace(sc.config.vehicle, motor_lag=False))
    r0 = reflight(inp, no_lag, estimator="ideal", actuator_limits=True)
    err0 = _pos_rmse(r0.traces[cols].to_numpy(), res.p)
    assert err < 1e-3, err
    assert err0 > 5 * err, (err0, err)


def test_actuator_model_agrees_with_the_mixer():
    """The re-flight's per-step actuator function (floats, for the hot loop) says 'saturated'
    exactly where the mixer's attainable-set test says the command is outside, and applies
    the mixer's own saturation there (away from the 1e-9 N round-off margin)."""
    from quadlog.sim.plant import QuadXMixer
    from quadlog.sim.scenario import get_scenario
    from quadlog.whatif.reflight import actuator_model

    cfg = get_scenario("sim_b_flyable").config
    mixer = QuadXMixer(cfg.vehicle)
    act = actuator_model(cfg, limits=True)
    rng = np.random.default_rng(7)
    n_out = 0
    for _ in range(2000):
        f = float(rng.uniform(2.0, 30.0))
        tau = (rng.normal(0.0, 0.6, 3) * [1.0, 1.0, 0.1]).tolist()
        fa, ta, sat = act(f, tau)
        inside = bool(mixer.authority_check(f, tau, tol=0.0))
        assert sat == (not inside)
        want = mixer.saturate(f, tau)
        assert fa == pytest.approx(want[0], abs=1e-12)
        assert ta == pytest.approx(want[1], abs=1e-12)
        n_out += sat
    assert 200 < n_out < 1800  # both sides of the boundary were tried


def test_a_sweep_shares_the_slots_and_keeps_its_order():
    """Four runs on two slots: this process flies the baseline and the second candidate, one
    worker the first and the third (two rounds, not one and three); the results come back in
    the sweep's order, the same numbers as flown one after the other."""
    from quadlog.whatif.api import share_of_slots

    assert share_of_slots(4, 2) == ([0, 2], [1, 3])
    assert share_of_slots(2, 2) == ([0], [1])
    assert share_of_slots(5, 3) == ([0, 3], [1, 2, 4])
    sc = get_scenario("sim_b").with_overrides(NOISY)
    res = simulate(sc, duration_s=1.0, seed=2)
    kw = dict(baseline_config=sc.config, reconstruction=inputs_from_sim(res),
              logged=(res.p, None), actuator_limits=False, sweep="controller.kp=2,4,5")
    par = whatif(None, workers=2, **kw)
    ser = whatif(None, workers=1, **kw)
    assert [r.name for r in par.runs] == [r.name for r in ser.runs] == [
        "baseline", "controller.kp=2", "controller.kp=4", "controller.kp=5"]
    for a, b in zip(par.runs, ser.runs, strict=True):
        assert a.figures == b.figures and a.traces.equals(b.traces), a.name
