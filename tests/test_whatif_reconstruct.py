"""The what-if reconstruction against the simulator's truth (docs/equations.md "What-if
reconstruction").

The simulator logs its truth on /sim/...: the vehicle's and the target's odometry, d_f
(/sim/disturbance/force), d_tau (/sim/disturbance/torque) and eta_f (/sim/eta_f), all at
100 Hz along the flown path, so the reconstruction is compared with what acted, low-passed by
the same filter (:func:`quadlog.whatif.reconstruct.lowpass`) where the reconstruction is.

Tolerances follow from the sensor models of the default scenarios ([sensors.imu] accel_noise
0.05 m/s^2, accel_bias 0.02, gyro_noise 0.003 rad/s, gyro_bias 0.002, attitude_noise 0.5 mrad at
400 Hz; [sensors.mocap] 1 mm at 120 Hz) and the filters' noise gains:

* d_f: white accelerometer noise through the 5 Hz low-pass at 400 Hz: 0.05 x 0.14 = 0.007
  m/s^2 RMS per axis (attitude noise x f/m adds 0.0007, the bias residual ~0.002). Tolerance
  0.02 RMS, 0.06 max over the flight.
* d_tau: J times the derivative of the low-passed gyro noise: 0.0756 x 0.003 x ||d/dt L|| =
  0.0007 N m RMS (x and y; z has J_zz = 0.128). Tolerance 0.003 RMS, 0.03 max, with the
  first instants (hundreds of N m for milliseconds) included. The raw, unfiltered d_tau has
  0.13 N m of noise: that is why only a low-passed d_tau is recoverable.
* target (Savitzky-Golay 0.5 s, order 3, on 1 mm mocap): p 0.2 mm, v 2 mm/s, a 0.014 m/s^2 in
  the interior, 4-6x that at the ends. Tolerances 1 mm, 6 mm/s, 0.05 m/s^2 RMS.
* x0 (mocap + double-integrated IMU, the residual smoothed over 0.5 s): p 0.4 mm, v 3.5 mm/s
  at the first sample. Tolerances 2 mm and 0.015 m/s; R within 2 mrad (IMU attitude noise
  0.5 mrad), Omega within 0.015 rad/s (gyro noise + bias).
* the clocks: a mocap clock offset is fitted to ~0.3 ms (tolerances through the target's
  position, 2 mm at 3 m/s); jittered IMU stamps are put back on the IMU's clock to 0.03 ms.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlog.config_overlay import LOG, key_sources
from quadlog.errors import MissingTopicError, QuadlogError
from quadlog.sim.plant import QuadPlant
from quadlog.sim.runner import SimResult, simulate_to_log
from quadlog.sim.scenario import get_scenario
from quadlog.whatif.load import read_streams, reconstruct_log
from quadlog.whatif.reconstruct import (
    Reconstruction,
    disturbance_fn,
    estimator_options,
    lowpass,
    reconstruct,
)

B = 5.0  # [whatif] bandwidth_hz default


def _simulate(tmp: Path, name: str, duration_s: float, **over: Any) -> tuple[SimResult, Path]:
    sc = get_scenario(name).with_overrides({"duration_s": duration_s,
                                            "sensors": {"estimator": "noisy_truth"}, **over})
    out = tmp / f"{name}.mcap"
    res, _ = simulate_to_log(sc, out, images="none")
    return res, out


@pytest.fixture(scope="module")
def sim_b(tmp_path_factory: pytest.TempPathFactory) -> tuple[SimResult, Path]:
    """Sim B (time-only disturbances, the paper's target) with a noisy onboard estimate, so
    that the estimation error is not zero."""
    return _simulate(tmp_path_factory.mktemp("wb"), "sim_b", 6.0,
                     sensors={"estimator": "noisy_truth",
                              "noisy_truth": {"position_noise": 0.005, "velocity_noise": 0.02}})


@pytest.fixture(scope="module")
def rec_b(sim_b: tuple[SimResult, Path]) -> tuple[Reconstruction, dict[str, Any]]:
    rec, cfg, _notes = reconstruct_log(sim_b[1])
    # the flight's own config (m, J) from /sim/config: the log is the source of its vehicle keys
    assert key_sources(cfg)["vehicle.m"] == LOG
    return rec, _truth(sim_b[1], rec)


def _truth(path: Path, rec: Reconstruction) -> dict[str, Any]:
    """The simulator's truth on the reconstruction's command stamps."""
    from quadlog.bagio import open_log

    with open_log(path) as log:
        tv, tt = log.read("truth_vehicle"), log.read("truth_target")
        df, dt, eta = log.read("truth_d_f"), log.read("truth_d_tau"), log.read("truth_eta_f")
    base = int(rec.stamp_ns[0])
    tts = (df.stamp_ns - base) * 1e-9

    def at(t: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(rec.t_s, t, x[:, i]) for i in range(3)])

    tvs, tgs = (tv.stamp_ns - base) * 1e-9, (tt.stamp_ns - base) * 1e-9
    return {"d_f_lp": lowpass(tts, df.v, B, rec.t_s), "d_tau_lp": lowpass(tts, dt.v, B, rec.t_s),
            "eta_f_lp": lowpass(tts, eta.v, B, rec.t_s),
            "target_p": at(tgs, tt.p), "target_v": at(tgs, tt.v),
            "target_a": at(tts, df.v - eta.v),  # eta_f = -dv_t/dt + d_f (7)
            "p": at(tvs, tv.p), "v": at(tvs, tv.v), "tv": tv, "base": base}


def _rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.nanmean(e * e, axis=0))


def test_d_f_matches_the_low_passed_truth_and_excludes_the_targets_acceleration(
        rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    rec, tr = rec_b
    err = rec.d_f - tr["d_f_lp"]
    assert np.all(_rms(err) < 0.02), _rms(err)
    assert np.abs(err).max() < 0.06
    # the trap: eta_f = -dv_t/dt + d_f holds the target's acceleration (up to 2 m/s^2 here);
    # d_f does not
    assert np.all(_rms(rec.d_f - tr["eta_f_lp"]) > 0.3)
    # ...and eta_f of (7) is the target's part plus d_f, each reconstructed on its own
    assert np.all(_rms(rec.d_f - rec.target_a - tr["eta_f_lp"]) < 0.06)
    # the reconstruction says its noise (within a factor 2 of what it is)
    assert 0.5 < rec.noise["d_f"] / float(np.mean(_rms(err))) < 2.0
    assert "IMU specific force" in rec.sources["d_f"]


def test_accelerometer_bias_is_found(rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    """The bias the simulator drew (std 0.02 m/s^2 per axis) is recovered by the least-squares
    fit of the mocap positions to the double-integrated (4b); its error budget (accelerometer
    noise integrated twice over 6 s, the thrust's sampling) is ~0.002."""
    from quadlog.sim.runner import _streams
    from quadlog.sim.sensors import ImuModel

    rec, _ = rec_b
    sc = get_scenario("sim_b")
    true = ImuModel(sc.sensors.imu, _streams(sc.seed)["imu"]).accel_bias
    assert float(np.linalg.norm(true)) > 0.01  # a bias worth finding
    assert np.abs(rec.accel_bias - true).max() < 0.003, (rec.accel_bias, true)


def test_d_tau_matches_the_low_passed_truth(
        rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    rec, tr = rec_b
    err = rec.d_tau - tr["d_tau_lp"]
    assert np.all(_rms(err) < 0.003), _rms(err)
    # includes the first milliseconds (commands of hundreds of N m: a small difference of
    # large numbers, resolved by following the torque's steps between gyro samples)
    assert np.abs(rec.tau_log[:5]).max() > 100.0
    assert np.abs(err).max() < 0.03, np.abs(err).max(axis=0)
    assert 0.3 < rec.noise["d_tau"] / float(np.mean(_rms(err[:, :2]))) < 3.0
    assert rec.bandwidth_hz == B


def test_d_tau_noise_grows_with_the_bandwidth(sim_b: tuple[SimResult, Path]) -> None:
    """Only a low-passed d_tau is recoverable: the derivative of the gyro noise grows like
    B^(3/2) (white noise differentiated: power ~ f^2 up to B)."""
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    with open_log(sim_b[1]) as log:
        cfg, _ = resolve_config(log, sim_b[1], None)
        streams = read_streams(log)
    n5 = reconstruct(streams, cfg, bandwidth_hz=5.0).noise["d_tau"]
    n20 = reconstruct(streams, cfg, bandwidth_hz=20.0).noise["d_tau"]
    assert 4.0 ** 1.5 * 0.6 < n20 / n5 < 4.0 ** 1.5 * 1.6


def test_target_and_initial_state_match_the_truth(
        sim_b: tuple[SimResult, Path], rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    res, _ = sim_b
    rec, tr = rec_b
    assert np.all(_rms(rec.target_p - tr["target_p"]) < 0.001)
    assert np.all(_rms(rec.target_v - tr["target_v"]) < 0.006)
    assert np.all(_rms(rec.target_a - tr["target_a"]) < 0.05)
    x0 = rec.x0
    assert np.abs(x0.p - res.p[0]).max() < 0.002
    assert np.abs(x0.v - res.v[0]).max() < 0.015
    tv = tr["tv"]
    j = int(np.searchsorted(tv.stamp_ns, rec.stamp_ns[0]))
    assert tv.stamp_ns[j] == rec.stamp_ns[0]
    dR = x0.R.T @ tv.R[j]
    assert np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)) < 0.002
    assert np.abs(x0.omega - tv.omega[j]).max() < 0.015
    assert rec.t_s[0] == 0.0 and rec.stamp_ns[0] == res.stamp_ns[0]
    assert rec.n == len(res.f)


def test_estimation_error_is_the_flights(sim_b: tuple[SimResult, Path],
                                         rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    """The logged estimate minus mocap truth equals what the simulator's estimator added
    (res.s - res.s_true), to the mocap truth's own noise."""
    res, _ = sim_b
    rec, _ = rec_b
    assert rec.est_err_s is not None and rec.est_err_ev is not None
    true_s, true_ev = res.s - res.s_true, res.e_v - res.e_v_true
    assert float(np.std(true_s)) > 0.003  # the estimate is noisy: the check can fail
    assert np.all(_rms(rec.est_err_s - true_s) < 0.001)
    assert np.all(_rms(rec.est_err_ev - true_ev) < 0.008)


def test_open_loop_reintegration_reproduces_the_flown_path(
        sim_b: tuple[SimResult, Path]) -> None:
    """x0, d_f, d_tau and the applied wrench together: the plant (4a)-(4d) integrated from
    x0 with the applied wrench held at the command stamps and disturbance_fn(rec) follows the
    simulator's truth over 0.5 s of a window that starts mid-flight (open loop, so errors
    grow: attitude error ~ d_tau error / J t^2 / 2)."""
    res, path = sim_b
    rec, cfg, _ = reconstruct_log(path, t0_s=2.0, t1_s=3.0)
    assert abs(rec.stamp_ns[0] - (res.stamp_ns[0] + 2_000_000_000)) < 2_000_001
    plant = QuadPlant(cfg.vehicle, disturbance_fn(rec), max_step_s=1e-3)
    plant.dist_time_only = True
    plant.set_state(0.0, rec.x0.p, rec.x0.v, rec.x0.R, rec.x0.omega)
    n = int(np.searchsorted(rec.t_s, 0.5))
    for k in range(n):
        plant.advance(rec.t_s[k], rec.applied_f[k - 1] if k else rec.applied_f[0],
                      rec.applied_tau[k - 1] if k else rec.applied_tau[0])
    i = int(np.searchsorted(res.stamp_ns, rec.stamp_ns[n - 1]))
    assert np.abs(plant.p - res.p[i]).max() < 0.01
    assert np.abs(plant.v - res.v[i]).max() < 0.03


def test_the_reconstruction_suffices_for_a_faithful_closed_loop_re_flight(
        sim_b: tuple[SimResult, Path], rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    """The flight's own controller re-flown on the plant from x0, with disturbance_fn(rec),
    the reconstructed target and the flight's estimation error (replayed-error), follows the
    logged trajectory to well under 1 cm (a minimal loop written for this check; the
    re-flight proper lives in quadlog.whatif.reflight). The controller is given the plant's
    true R and Omega where the flight's had the IMU's (0.5 mrad, 3 mrad/s noise)."""
    from quadlog.bagio import open_log
    from quadlog.controllers.stack import ControllerStack
    from quadlog.replay.configs import resolve_config

    res, path = sim_b
    rec, _ = rec_b
    with open_log(path) as log:
        cfg, _ = resolve_config(log, path, None)  # the config the flight ran (/sim/config)
    assert rec.est_err_s is not None and rec.est_err_ev is not None
    plant = QuadPlant(cfg.vehicle, disturbance_fn(rec), max_step_s=1e-3)
    plant.dist_time_only = True
    plant.set_state(0.0, rec.x0.p, rec.x0.v, rec.x0.R, rec.x0.omega)
    stack = ControllerStack(cfg)
    p = np.empty((rec.n, 3))
    f, tau, dt = 0.0, (0.0, 0.0, 0.0), 0.0
    for k in range(rec.n):
        if k:
            plant.advance(float(rec.t_s[k]), f, tau)
        p[k] = plant.p
        s = plant.p - rec.target_p[k] + rec.est_err_s[k]
        e_v = plant.v - rec.target_v[k] + rec.est_err_ev[k]
        dt = float(rec.t_s[k + 1] - rec.t_s[k]) if k + 1 < rec.n else dt  # the period
        out = stack.step(float(rec.t_s[k]), dt, s, e_v, plant.R, plant.omega)
        f, tau = float(out.f), (float(out.tau[0]), float(out.tau[1]), float(out.tau[2]))
    rmse = float(np.sqrt(np.mean(np.sum((p - res.p) ** 2, axis=1))))
    print(f"re-flight position RMSE {rmse:.2e} m")
    assert rmse < 0.003, rmse  # measured 0.3 mm over the 6 s


def test_no_clock_offset_is_invented(rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    """On a log whose clocks agree the fitted offset stays below the 2 ms threshold (measured
    +0.3 +- 0.07 ms here: the IMU samples the held thrust later than its time mean)."""
    rec, _ = rec_b
    assert "not removed" in rec.sources["mocap_clock"]
    assert not any("mocap clock" in a for a in rec.assumptions)


def test_state_dependent_fan_is_carried_along_the_logged_path(tmp_path: Path) -> None:
    """exp_stationary: the fan's d_f grows near the fan and its torque depends on the attitude;
    the reconstruction recovers it along the flown path (the truth topics are along that path)
    and says that it is carried along it. The recording has 0.5 ms of latency-like IMU stamp
    jitter: put back on the IMU's regular clock, d_tau is as good as without jitter (as
    logged: 0.0034 N m RMS)."""
    res, path = _simulate(tmp_path, "exp_stationary", 5.0)
    rec, _, _ = reconstruct_log(path)
    tr = _truth(path, rec)
    assert np.all(_rms(rec.d_f - tr["d_f_lp"]) < 0.02)
    err = rec.d_tau - tr["d_tau_lp"]
    inner = rec.t_s > 0.5  # after the start-up torques of hundreds of N m
    assert np.all(_rms(err) < 0.006) and np.all(_rms(err[inner]) < 0.002), _rms(err[inner])
    assert any("carried along the logged path" in a for a in rec.assumptions)
    assert any(a.startswith("IMU stamps: 0.") and "400 Hz clock" in a for a in rec.assumptions)
    raw, _, _ = reconstruct_log(path, imu_stamps="as-logged")
    raw_rms = _rms((raw.d_tau - tr["d_tau_lp"])[inner])
    print("d_tau RMS after 0.5 s, regularised", _rms(err[inner]), "as logged", raw_rms)
    assert np.all(raw_rms[:2] > 2 * _rms(err[inner])[:2])  # roll, pitch: the large torques


def test_regular_stamps_recover_the_sensor_clock() -> None:
    """A 400 Hz clock 50 ppm fast, drifting 0.2 ms over the record, with drops and half-normal
    latency of 0.5 ms: the times come back to within 0.03 ms; irregular stamps are left
    alone."""
    from quadlog.estimation.imu_stamps import regular_stamps as _regular_stamps

    rng = np.random.default_rng(1)
    n = np.arange(8000)
    n = n[rng.random(n.size) > 0.02]  # 2 % drops
    true = n * 0.0025 * (1 + 5e-5) + 2e-4 * (n / n[-1]) ** 2
    stamps = true + np.abs(rng.normal(0.0, 5e-4, true.size))
    t, kept, jit = _regular_stamps(stamps)
    assert jit is not None and 2e-4 < jit < 4e-4
    assert kept.mean() > 0.99
    assert np.abs(t - true[kept]).max() < 3e-5
    irregular = np.cumsum(rng.uniform(0.001, 0.004, 4000))
    t2, kept2, jit2 = _regular_stamps(irregular)
    assert jit2 is None and np.array_equal(t2, irregular) and kept2.all()


def test_a_mocap_clock_offset_is_measured_and_removed(tmp_path: Path) -> None:
    """Mocap stamps 20 ms late against the onboard clock ([recording] clock_offset_s, not
    configured in [topics] clock_offsets_s): at 3 m/s that puts the target 6 cm off. The
    offset is fitted with the accelerometer bias (regressor -v) and removed; without the fit
    the target is off by centimetres."""
    res, path = _simulate(tmp_path, "sim_b", 4.0, recording={"clock_offset_s": 0.02})
    rec, _, _ = reconstruct_log(path)
    assert any("mocap clock: +20." in a for a in rec.assumptions), rec.assumptions
    assert rec.mocap_clock_offset_s == pytest.approx(0.02, abs=0.001)
    tr = _truth(path, rec)
    assert np.all(_rms(rec.target_p - tr["target_p"]) < 0.002)
    assert np.abs(rec.x0.p - res.p[0]).max() < 0.003
    assert np.all(_rms(rec.est_err_s if rec.est_err_s is not None else np.inf) < 0.002)
    raw, _, _ = reconstruct_log(path, mocap_clock="none")
    assert np.max(_rms(raw.target_p - tr["target_p"])) > 0.02


def test_commanded_is_not_applied_under_saturation(tmp_path: Path) -> None:
    """With actuator limits on, the simulator logs the applied wrench: with it (or with the
    config's mixer model) d_tau and d_f are right; assuming commanded = applied puts the
    saturation into them (tens of N m)."""
    res, path = _simulate(tmp_path, "sim_b", 0.4, actuators={"limits": True},
                          config={"controller": {"kr1": 10.0, "kr2": 4.0, "kr3": 2.0}})
    assert res.saturated.mean() > 0.5
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    with open_log(path) as log:
        cfg, _ = resolve_config(log, path, None)
        streams = read_streams(log)
    assert "applied" in streams
    auto = reconstruct(streams, cfg)
    assert "logged applied wrench" in auto.sources["applied"]
    assert np.allclose(auto.applied_f, res.f_applied) and np.allclose(auto.applied_tau,
                                                                      res.tau_applied)
    assert auto.saturated is not None and auto.saturated.mean() > 0.5
    no_topic = {k: v for k, v in streams.items() if k != "applied"}
    mixer = reconstruct(no_topic, cfg, actuators="mixer")
    assert np.allclose(mixer.applied_f, res.f_applied)
    assert np.allclose(mixer.applied_tau, res.tau_applied)
    # the scenario's [actuators] limits set vehicle.motor_limits, so without the topic the
    # automatic choice is the config's mixer; commanded = applied must be asked for
    assert "mixer" in reconstruct(no_topic, cfg).sources["applied"]
    naive = reconstruct(no_topic, cfg, actuators="commanded")
    assert "commanded = applied" in naive.sources["applied"]
    assert any("outside the config's quad-X motor range" in a for a in naive.assumptions)
    tr = _truth(path, auto)
    good = _rms(auto.d_tau - tr["d_tau_lp"])
    bad = _rms(naive.d_tau - tr["d_tau_lp"])
    assert np.all(good < 0.02), good
    assert np.all(bad > 10.0), bad
    assert np.allclose(mixer.d_tau, auto.d_tau, atol=1e-9)


def test_without_accelerometer_d_f_comes_from_mocap(
        sim_b: tuple[SimResult, Path], rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    """An IMU whose accelerometer reads all zero (or no IMU at all): d_f from the mocap
    acceleration, d = a - g e3 + (f/m) R e3 (noisier: the second derivative of 1 mm mocap)."""
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    rec, tr = rec_b
    with open_log(sim_b[1]) as log:
        cfg, _ = resolve_config(log, sim_b[1], None)
        streams = read_streams(log)
    z = dict(streams)
    z["imu"] = dataclasses.replace(streams["imu"], accel=np.zeros_like(streams["imu"].accel))
    r0 = reconstruct(z, cfg)
    assert "mocap acceleration" in r0.sources["d_f"]
    inner = (r0.t_s > 0.5) & (r0.t_s < r0.t_s[-1] - 0.5)
    assert np.all(_rms((r0.d_f - tr["d_f_lp"])[inner]) < 0.05)
    assert np.allclose(r0.d_tau, rec.d_tau)  # the gyro still gives d_tau
    no_imu = {k: v for k, v in streams.items() if k != "imu"}
    r1 = reconstruct(no_imu, cfg)
    assert "no IMU" in r1.sources["d_f"] and "mocap attitude" in r1.sources["d_tau"]
    assert np.all(_rms((r1.d_f - tr["d_f_lp"])[inner]) < 0.05)
    assert np.all(_rms((r1.d_tau - tr["d_tau_lp"])[inner]) < 0.1)
    assert any("no IMU" in a for a in r1.assumptions)


def test_non_finite_and_repeated_samples_are_dropped_and_said(
        streams_b: tuple[dict[str, Any], Any],
        rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    """Mocap that lost the vehicle (NaN poses): those samples are dropped, the reconstruction
    says how many, and d_f is as good; a target that is never tracked is an error."""
    streams, cfg = streams_b
    rec, tr = rec_b
    mv = streams["mocap_vehicle"]
    p = mv.p.copy()
    p[100:130] = np.nan  # a quarter second without the vehicle
    s2 = dict(streams)
    s2["mocap_vehicle"] = dataclasses.replace(mv, p=p)
    r2 = reconstruct(s2, cfg)
    assert any("mocap of the vehicle: 30 samples" in a for a in r2.assumptions)
    assert np.all(np.isfinite(r2.d_f)) and np.all(np.isfinite(r2.s_true))
    assert np.all(_rms(r2.d_f - tr["d_f_lp"]) < 0.02)
    bad = dict(streams)
    bad["mocap_target"] = dataclasses.replace(streams["mocap_target"],
                                              p=np.full_like(streams["mocap_target"].p, np.nan))
    with pytest.raises(MissingTopicError, match="mocap of the target: 0 usable samples"):
        reconstruct(bad, cfg)


def test_applied_wrench_with_motor_lag_is_the_exact_first_order_response() -> None:
    """AppliedWrench with a lag: w' = (w_sp - w)/tau_m from w_pre, setpoints held from their
    stamps; before() and integral() against a fine numerical integration of that ODE."""
    from quadlog.estimation.inertial import AppliedWrench

    rng = np.random.default_rng(3)
    c = np.cumsum(rng.uniform(0.001, 0.004, 40))
    w = rng.normal(0.0, 5.0, (40, 4))
    aw = AppliedWrench(c, w, (14.7, 0.0, 0.0, 0.0), lag_s=0.03)
    h = 1e-6
    t = np.arange(c[0], c[-1] + 0.01, h)
    y = np.empty((len(t), 4))
    cur = np.array([14.7, 0.0, 0.0, 0.0])
    j = np.searchsorted(c, t, side="right") - 1
    for i in range(len(t)):
        y[i] = cur
        cur = cur + h * (w[j[i]] - cur) / 0.03
    q = t[::997][1:]
    k = np.round((q - t[0]) / h).astype(int)
    assert np.allclose(aw.before(q), y[k], atol=2e-3)
    integ = np.cumsum(y, axis=0) * h
    assert np.allclose(aw.integral(q), integ[k - 1], atol=2e-3)
    # without lag: the held setpoints, and the left limit at a stamp is the previous one
    aw0 = AppliedWrench(c, w, (14.7, 0.0, 0.0, 0.0))
    assert np.array_equal(aw0.before(c[1:3]), w[0:2])
    assert np.allclose(aw0.step_means()[:-1], w[:-1])


def test_a_config_with_a_motor_model_is_used_when_nothing_was_logged(
        streams_b: tuple[dict[str, Any], Any]) -> None:
    """vehicle.motor_limits / motor_lag / motor_time_constant (the motor model's keys, read
    when present): without a logged applied wrench, "auto" applies the config's mixer and the
    lag, and says so."""
    from types import SimpleNamespace

    streams, cfg = streams_b

    class Vehicle:
        motor_limits, motor_lag, motor_time_constant = True, True, 0.03

        def __getattr__(self, name: str) -> Any:
            return getattr(cfg.vehicle, name)

    cfg2 = SimpleNamespace(vehicle=Vehicle(), whatif=cfg.whatif)
    rec = reconstruct(_drop(streams, "applied"), cfg2)  # type: ignore[arg-type]
    assert "quad-X mixer" in rec.sources["applied"] and "motor lag" in rec.sources["applied"]
    assert any("first-order motor lag of 0.03 s" in a for a in rec.assumptions)
    assert rec.saturated is not None and rec.saturated.any()
    plain = reconstruct(_drop(streams, "applied"), cfg, actuators="mixer")
    assert not np.allclose(rec.applied_f, plain.applied_f)  # the lag smooths the steps


def test_disturbance_fn_interpolates_in_time() -> None:
    t = np.array([0.0, 0.002, 0.004])
    z = np.zeros((3, 3))
    rec = Reconstruction(
        t_s=t, stamp_ns=np.array([0, 2_000_000, 4_000_000]), x0=None,  # type: ignore[arg-type]
        target_p=z, target_v=z, target_a=z, target_R=None,
        d_f=np.array([[0.0, 1.0, 2.0], [1.0, 2.0, 3.0], [3.0, 3.0, 3.0]]), d_tau=-z - 1.0,
        est_err_s=None, est_err_ev=None, f_log=np.zeros(3), tau_log=z, applied_f=np.zeros(3),
        applied_tau=z, sources={}, noise={}, assumptions=[], bandwidth_hz=5.0)
    d = disturbance_fn(rec)
    assert d(0.001, 9.0, 9.0, 9.0, None) == pytest.approx((0.5, 1.5, 2.5, -1.0, -1.0, -1.0))
    assert d(-1.0, 0.0, 0.0, 0.0, None)[:3] == (0.0, 1.0, 2.0)
    assert d(0.003, 0.0, 0.0, 0.0, None)[0] == pytest.approx(2.0)
    assert d(5.0, 0.0, 0.0, 0.0, None)[:3] == (3.0, 3.0, 3.0)


def test_lowpass_passes_slow_and_removes_fast_signals() -> None:
    t = np.arange(0.0, 10.0, 0.0025)
    slow = np.sin(1.0 * t)[:, None]
    fast = np.sin(2 * np.pi * 40.0 * t)[:, None]
    y = lowpass(t, slow + fast, 5.0)
    inner = (t > 1.0) & (t < 9.0)
    assert np.abs(y - slow)[inner].max() < 0.005


# ---------------------------------------------------------------------------------------------
# bad input


def _drop(streams: dict[str, Any], *roles: str) -> dict[str, Any]:
    return {k: v for k, v in streams.items() if k not in roles}


@pytest.fixture(scope="module")
def streams_b(sim_b: tuple[SimResult, Path]) -> tuple[dict[str, Any], Any]:
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    with open_log(sim_b[1]) as log:
        cfg, _ = resolve_config(log, sim_b[1], None)
        return read_streams(log), cfg


def test_no_mocap_or_no_commands_is_a_clear_error(
        streams_b: tuple[dict[str, Any], Any]) -> None:
    streams, cfg = streams_b
    with pytest.raises(MissingTopicError) as e:
        reconstruct(_drop(streams, "mocap_target"), cfg, path="x.mcap")
    msg = str(e.value)
    assert msg.startswith("x.mcap: ") and "no mocap of the target" in msg
    assert "no estimator option remains" in msg
    assert ("replayed-error needs the logged estimate + mocap + commands, ideal needs mocap + "
            "commands, vision needs mocap + commands + camera images") in msg
    assert e.value.exit_code == 2
    with pytest.raises(MissingTopicError, match="no logged commands"):
        reconstruct(_drop(streams, "command"), cfg)
    with pytest.raises(MissingTopicError, match="no mocap of the vehicle, no mocap of the "
                                                "target in the log"):
        reconstruct(_drop(streams, "mocap_vehicle", "mocap_target"), cfg)


def test_a_log_file_without_mocap_names_it_and_the_options(tmp_path: Path) -> None:
    """A real file: IMU and commands only (as a log from a rig without OptiTrack)."""
    from quadlog.bagio.writer import LogWriter

    out = tmp_path / "nomocap.mcap"
    with LogWriter(out) as w:
        for k in range(50):
            ns = 1_700_000_000_000_000_000 + k * 5_000_000
            w.imu(ns, np.eye(3), np.zeros(3), np.array([0.0, 0.0, -9.81]))
            w.command(ns, 14.7, np.zeros(3))
            w.relative_state(ns, np.array([0.0, 0.0, -1.0]), np.zeros(3))
    with pytest.raises(MissingTopicError) as e:
        reconstruct_log(out)
    msg = str(e.value)
    assert str(out) in msg and "no mocap of the vehicle" in msg
    assert "no estimator option remains" in msg


def test_a_real_log_without_mocap_or_commands(real_bags: Path) -> None:
    """robot_localization's test bag: a real IMU stream, no mocap, no commands."""
    path = real_bags / "robot_localization_test2.bag"
    with pytest.raises(MissingTopicError) as e:
        reconstruct_log(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: no what-if reconstruction possible: no logged commands, "
                          "no mocap of the vehicle, no mocap of the target in the log")
    assert "no estimator option remains" in msg and "\n" not in msg


def test_estimator_options_say_what_remains(streams_b: tuple[dict[str, Any], Any]) -> None:
    opts = estimator_options(["command", "mocap_vehicle", "mocap_target", "imu"])
    assert opts["ideal"] is None
    assert opts["replayed-error"] == ("lacks the logged estimate of s and e_v (role "
                                      "relative_state: [topics] relative_state or --topic "
                                      "relative_state=TOPIC)")
    assert opts["vision"] == "lacks camera images"
    assert estimator_options(["command", "mocap_vehicle", "mocap_target",
                              "image_compressed"])["vision"] is None
    streams, cfg = streams_b
    rec = reconstruct(_drop(streams, "relative_state"), cfg)
    assert rec.est_err_s is None and rec.est_err_ev is None
    assert rec.estimators["ideal"] is None and rec.estimators["replayed-error"] is not None
    assert any("estimator options that remain: ideal (replayed-error lacks the logged "
               "estimate" in a for a in rec.assumptions)


def test_bad_windows_and_options(streams_b: tuple[dict[str, Any], Any]) -> None:
    streams, cfg = streams_b
    with pytest.raises(QuadlogError, match="at least 2"):
        reconstruct(streams, cfg, t0_s=100.0)
    with pytest.raises(QuadlogError, match="unknown actuators"):
        reconstruct(streams, cfg, actuators="motors")
    with pytest.raises(MissingTopicError, match="applied wrench"):
        reconstruct(streams, cfg, actuators="logged")
    c = streams["command"]
    gap = dict(streams)
    gap["command"] = c.take(np.r_[0:1000, 1100:len(c)])  # 0.2 s of commands missing
    rg = reconstruct(gap, cfg)
    assert any(a.startswith("1 gap in the commands longer than 0.1 s") for a in rg.assumptions)
    fast = reconstruct(streams, cfg, t1_s=2.0, bandwidth_hz=400.0)  # beyond the IMU's Nyquist
    assert fast.bandwidth_hz == pytest.approx(180.0, rel=1e-3)
    assert any("bandwidth 400 Hz lowered to 180 Hz" in a for a in fast.assumptions)


def test_the_shared_interpolation_is_np_interp_column_by_column() -> None:
    """The least-squares fits interpolate 12 columns at the same points: one search, and the
    numbers of np.interp (inside, on the grid points, and held outside the grid)."""
    from quadlog.estimation.inertial import Lerp as _Lerp

    rng = np.random.default_rng(11)
    xp = np.cumsum(rng.uniform(0.001, 0.01, 500))
    F = rng.normal(size=(500, 9))
    x = np.concatenate([rng.uniform(xp[0] - 0.1, xp[-1] + 0.1, 2000), xp[::7], [xp[0], xp[-1]]])
    got = _Lerp(xp, x)(F)
    ref = np.column_stack([np.interp(x, xp, F[:, i]) for i in range(9)])
    assert got.shape == (len(x), 9)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(_Lerp(xp, xp)(F), F)  # on the grid: the samples themselves
    assert _Lerp(xp, x)(F.reshape(500, 3, 3)).shape == (len(x), 9)


def test_the_attitude_estimation_error_is_replayed(
        rec_b: tuple[Reconstruction, dict[str, Any]]) -> None:
    """The re-flight accepts the attitude estimation error, but the reconstruction never
    filled it, so a replayed-error run flew on the true attitude. Now R_err = R_mocap^T R_imu
    at each command (the IMU's 0.5 mrad attitude noise, the mocap's, the interpolation) goes
    to the re-flight; the gyro's error stays unknown (no truth of the rates)."""
    from quadlog.geometry.so3 import log_so3
    from quadlog.whatif.api import as_inputs

    rec, _ = rec_b
    assert rec.est_err_R is not None and rec.est_err_R.shape == (rec.n, 3, 3)
    ang = np.linalg.norm(log_so3(rec.est_err_R[np.isfinite(rec.est_err_R).all(axis=(1, 2))]),
                         axis=1)
    assert float(np.median(ang)) < 0.004 and 0.0 < float(np.median(ang))
    inp = as_inputs(rec)
    assert inp.R_err is rec.est_err_R and inp.omega_err is None
    assert "mocap attitude" in rec.sources["est_err_R"]
