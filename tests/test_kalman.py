"""The constant-velocity Kalman filter of Remark 1 (quadlog.estimation.kalman)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import loaded_in_fresh_python

from quadlog.config import KalmanConfig
from quadlog.estimation.kalman import RelativeKalman


class NumpyRemark1:
    """Remark 1 written out directly from the paper's five lines (independent of filterpy)."""

    def __init__(self, x0: np.ndarray, P0: np.ndarray, q: float, o: float) -> None:
        self.x, self.P, self.q, self.o = x0.copy(), P0.copy(), q, o

    def predict(self, Ts: float) -> None:
        Phi = np.block([[np.eye(3), Ts * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
        Gam = np.block([[np.zeros((3, 3)), np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3)]])
        Q = self.q**2 * Ts * np.eye(6)
        self.x = Phi @ self.x
        self.P = Phi @ self.P @ Phi.T + Gam @ Q @ Gam.T

    def update(self, Z: np.ndarray, H: np.ndarray, O: np.ndarray) -> None:
        K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + O)
        self.x = self.x + K @ (Z - H @ self.x)
        self.P = (np.eye(6) - K @ H) @ self.P


H = np.hstack([np.eye(3), np.zeros((3, 3))])
HV = np.hstack([np.zeros((3, 3)), np.eye(3)])


def test_matches_independent_implementation() -> None:
    cfg = KalmanConfig(accel_noise=2.0, position_noise=0.03, init_velocity_std=0.5)
    kf = RelativeKalman(cfg)
    rng = np.random.default_rng(0)
    z0 = np.array([0.3, -0.2, -1.5])
    kf.update_position(z0, 0.0)
    ref = NumpyRemark1(np.r_[z0, 0, 0, 0], np.diag([0.03**2] * 3 + [0.5**2] * 3), 2.0, 0.03)
    t = 0.0
    for k in range(1, 400):
        dt = rng.uniform(0.004, 0.012)  # jittered controller period
        t += dt
        kf.predict(dt)
        ref.predict(dt)
        if k % 10 == 0:
            z = z0 + 0.01 * k * np.array([1, 0.5, 0.2]) + rng.normal(0, 0.03, 3)
            kf.update_position(z, t)
            ref.update(z, H, 0.03**2 * np.eye(3))
        if k % 7 == 0:
            v = np.array([0.5, 0.2, 0.1]) + rng.normal(0, 0.1, 3)
            kf.update_velocity(v, t)
            ref.update(v, HV, 0.1**2 * np.eye(3))
        s, e_v = kf.x
        assert np.allclose(np.r_[s, e_v], ref.x, rtol=1e-9, atol=1e-12)
        assert np.allclose(kf.P, ref.P, rtol=1e-9, atol=1e-15)


def test_tracks_constant_velocity_truth() -> None:
    """Camera at 20 Hz, controller at 200 Hz, noisy positions only: the velocity is recovered
    and the position error falls well below the measurement noise."""
    cfg = KalmanConfig(accel_noise=0.1, position_noise=0.02)
    kf = RelativeKalman(cfg)
    rng = np.random.default_rng(1)
    s0, v = np.array([1.0, -0.5, -2.0]), np.array([0.4, -0.3, 0.2])
    dt, errs, verrs = 0.005, [], []
    for k in range(1200):  # 6 s
        t = k * dt
        if k > 0:
            kf.predict(dt)
        if k % 10 == 0:
            kf.update_position(s0 + v * t + rng.normal(0, 0.02, 3), t)
        if k > 600:
            s, e_v = kf.x
            errs.append(np.linalg.norm(s - (s0 + v * t)))
            verrs.append(np.linalg.norm(e_v - v))
    assert np.sqrt(np.mean(np.square(verrs))) < 0.05
    assert np.sqrt(np.mean(np.square(errs))) < 0.6 * np.sqrt(3) * 0.02  # 0.6 x raw fixes


def test_dropouts_predict_only_and_stale_flag() -> None:
    cfg = KalmanConfig(stale_after_s=0.25)
    kf = RelativeKalman(cfg)
    assert kf.stale(0.0) and not kf.initialized
    assert np.all(np.isnan(kf.x[0]))
    kf.predict(0.01)  # nothing known yet: a no-op, not a crash
    kf.update_position([0.0, 0.0, -1.0], 0.0)
    for k in range(1, 21):
        kf.predict(0.005)
        kf.update_position([0.01 * k * 0.005 * 20, 0.0, -1.0], k * 0.005)
    t = 20 * 0.005
    s1, v1 = kf.x
    P1 = kf.P
    assert not kf.stale(t)
    # dropout: 0.4 s of predictions only -> state moves by Phi, covariance grows
    for _ in range(80):
        kf.predict(0.005)
    s2, v2 = kf.x
    assert np.allclose(v2, v1)
    assert np.allclose(s2, s1 + 0.4 * v1)
    assert np.all(np.diag(kf.P) > np.diag(P1) - 1e-15) and kf.P[0, 0] > P1[0, 0]
    assert kf.age(t + 0.2) == pytest.approx(0.2)
    assert not kf.stale(t + 0.2) and kf.stale(t + 0.4)
    assert kf.t == pytest.approx(t + 0.4)
    # a velocity update does not refresh staleness; a position fix does
    kf.update_velocity([0.0, 0.0, 0.0], t + 0.4)
    assert kf.stale(t + 0.4)
    kf.update_position([0.1, 0.0, -1.0], t + 0.4)
    assert not kf.stale(t + 0.4)


def test_predict_to_and_bad_dt() -> None:
    kf = RelativeKalman()
    kf.update_position([0.0, 0.0, -1.0], 1.0)
    kf.update_velocity([1.0, 0.0, 0.0], 1.0)
    kf.predict_to(1.5)
    assert kf.t == pytest.approx(1.5)
    assert kf.x[0][0] > 0.3  # moved with the fused velocity
    kf.predict_to(1.2)  # not later: no-op
    assert kf.t == pytest.approx(1.5)
    with pytest.raises(ValueError):
        kf.predict(-0.1)
    with pytest.raises(ValueError):
        kf.predict(float("nan"))
    # non-finite measurements are ignored (a bad frame is a dropout)
    before = kf.x[0].copy()
    kf.update_position([np.nan, 0.0, 0.0], 1.5)
    assert np.allclose(kf.x[0], before)


def test_velocity_first_then_position() -> None:
    kf = RelativeKalman(KalmanConfig(velocity_noise=0.1))
    kf.update_velocity([0.2, 0.0, 0.0], 0.0)
    s, e_v = kf.x
    assert np.all(np.isnan(s)) and np.allclose(e_v, [0.2, 0, 0])
    kf.predict(0.1)
    kf.update_position([1.0, 2.0, -1.0], 0.1)
    s, e_v = kf.x
    assert np.allclose(s, [1.0, 2.0, -1.0]) and np.allclose(e_v, [0.2, 0, 0])
    assert kf.P[0, 0] == pytest.approx(KalmanConfig().position_noise ** 2)


def test_velocity_fusion_shrinks_velocity_covariance() -> None:
    a, b = RelativeKalman(), RelativeKalman()
    for kf in (a, b):
        kf.update_position([0, 0, -1.0], 0.0)
    for k in range(1, 50):
        for kf in (a, b):
            kf.predict(0.01)
        if k % 5 == 0:
            for kf in (a, b):
                kf.update_position([0, 0, -1.0], 0.01 * k)
        b.update_velocity([0, 0, 0], 0.01 * k)
    assert b.P[3, 3] < 0.5 * a.P[3, 3]


def test_estimation_does_not_import_cv2() -> None:
    assert loaded_in_fresh_python(("quadlog.estimation", "quadlog.geometry.relative"),
                                  ("cv2", "mcap", "rosbags", "typer")) == []


def test_detection_workers_do_not_import_filterpy() -> None:
    """The detection workers import the onboard pipeline's pure functions (target choice,
    pose) at start-up; filterpy pulls in scipy.stats (~0.5-1 s per worker, measured: it
    delayed the vision replay's first detections by ~0.7 s), so it is imported only when a
    filter is built."""
    assert loaded_in_fresh_python(("quadlog.estimation.onboard", "quadlog.vision.parallel"),
                                  ("filterpy", "scipy.stats")) == []


def test_imu_aided_predict_matches_independent_computation() -> None:
    """x_{k,k-1} = Phi x + [u T^2/2; u T] with the covariance of Remark 1 unchanged."""
    cfg = KalmanConfig(accel_noise=1.5, position_noise=0.02, init_velocity_std=0.4)
    kf = RelativeKalman(cfg)
    P0 = np.diag([0.02**2] * 3 + [0.4**2] * 3)
    ref = NumpyRemark1(np.zeros((6, 1)), P0, 1.5, 0.02)
    rng = np.random.default_rng(3)
    z0 = np.array([0.3, -0.2, -1.0])
    kf.update_position(z0, 0.0)
    ref.x[:3, 0] = z0
    t = 0.0
    for k in range(40):
        Ts = 0.002 + 0.001 * (k % 3)
        u = rng.normal(0.0, 2.0, 3)
        kf.predict(Ts, accel=u)
        ref.predict(Ts)
        ref.x[:3, 0] += 0.5 * Ts * Ts * u
        ref.x[3:, 0] += Ts * u
        t += Ts
        if k % 5 == 4:
            Z = z0 + rng.normal(0.0, 0.02, 3)
            kf.update_position(Z, t)
            ref.update(Z.reshape(3, 1), H, 0.02**2 * np.eye(3))
        s, e_v = kf.x
        np.testing.assert_allclose(np.concatenate([s, e_v]), ref.x[:, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(kf.P, ref.P, rtol=1e-12, atol=1e-15)


def test_imu_aided_constant_acceleration_is_exact() -> None:
    """With a known constant relative acceleration and no noise the prediction is the exact
    kinematics s(t) = s0 + v0 t + a t^2/2 (Remark 1 alone would lag by a t^2/2)."""
    kf = RelativeKalman(KalmanConfig())
    s0, a = np.array([1.0, 0.0, -2.0]), np.array([0.5, -1.0, 2.0])
    kf.update_position(s0, 0.0)
    kf.predict_to(0.0)
    for k in range(1, 101):
        kf.predict_to(k * 0.01, accel=a)
    s, e_v = kf.x
    np.testing.assert_allclose(s, s0 + 0.5 * a * 1.0**2, atol=1e-12)
    np.testing.assert_allclose(e_v, a * 1.0, atol=1e-12)
    # without the input: constant velocity (zero) -> s stays at s0
    kf2 = RelativeKalman(KalmanConfig())
    kf2.update_position(s0, 0.0)
    kf2.predict_to(1.0)
    np.testing.assert_allclose(kf2.x[0], s0, atol=1e-15)
    with pytest.raises(ValueError):
        kf.predict(0.01, accel=np.array([np.nan, 0.0, 0.0]))
    assert KalmanConfig().imu_aided is False  # the paper's filter by default


def test_lazy_covariance_equals_filterpy_step_by_step() -> None:
    """The deferred covariance propagation (module docstring) against filterpy's own predict
    called every step with Phi(T) and Gamma Q Gamma^T, IMU-aided, with jittered periods, long
    runs without a fix and interleaved position and velocity updates."""
    from filterpy.kalman import KalmanFilter

    from quadlog.estimation.kalman import H_POS, H_VEL, phi, process_noise

    cfg = KalmanConfig(accel_noise=3.0, position_noise=0.02, velocity_noise=0.08,
                       init_velocity_std=0.4, imu_aided=True)
    kf = RelativeKalman(cfg)
    ref = KalmanFilter(dim_x=6, dim_z=3)
    rng = np.random.default_rng(7)
    z0 = np.array([0.2, 0.1, -1.2])
    kf.update_position(z0, 0.0)
    ref.x = np.r_[z0, 0, 0, 0].reshape(6, 1)
    ref.P = np.diag([0.02**2] * 3 + [0.4**2] * 3)
    for k in range(1, 1500):
        dt = rng.uniform(0.001, 0.02) if k % 97 else 0.0  # some zero periods
        u = rng.normal(0.0, 2.0, 3)
        kf.predict(dt, u)
        if dt > 0:
            ref.predict(F=phi(dt), Q=process_noise(dt, cfg.accel_noise))
            ref.x[0:3, 0] += 0.5 * dt * dt * u
            ref.x[3:6, 0] += dt * u
        if k % 25 == 0 or (300 < k < 900 and k % 200 == 0):  # a 0.6 s gap without fixes
            z = z0 + rng.normal(0, 0.02, 3)
            kf.update_position(z, k * 0.01)
            ref.update(z.reshape(3, 1), R=0.02**2 * np.eye(3), H=H_POS)
        if k % 40 == 0:
            v = rng.normal(0, 0.3, 3)
            kf.update_velocity(v, k * 0.01)
            ref.update(v.reshape(3, 1), R=0.08**2 * np.eye(3), H=H_VEL)
        if k % 13 == 0:  # reading P forms the pending propagation; it must not change anything
            np.testing.assert_allclose(kf.P, ref.P, rtol=1e-11, atol=1e-16)
        s, e_v = kf.x
        np.testing.assert_allclose(np.r_[s, e_v], ref.x[:, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(kf.P, ref.P, rtol=1e-11, atol=1e-16)
    assert kf.x_list() == np.r_[kf.x[0], kf.x[1]].tolist()


def test_predict_rejects_nan_period_and_accel() -> None:
    kf = RelativeKalman(KalmanConfig())
    kf.update_position(np.zeros(3), 0.0)
    for bad in (float("nan"), float("inf"), -1e-3):
        with pytest.raises(ValueError, match="dt must be finite"):
            kf.predict(bad)
    with pytest.raises(ValueError, match="accel must be finite"):
        kf.predict(0.01, np.array([0.0, float("nan"), 0.0]))


def test_innovation_nis_and_covariance_traces_from_the_printed_equations() -> None:
    """The filter's health: y = Z - H X_{k,k-1}, S = H P_{k,k-1} H^T + O, NIS = y^T S^-1 y,
    computed independently from the printed recursion; tr P of the position and velocity
    blocks at any time (lazily propagated) equal the traces of the formed P."""
    from quadlog.estimation.kalman import H_POS, phi, process_noise

    cfg = KalmanConfig(position_noise=0.05, accel_noise=0.7, init_velocity_std=0.5)
    kf = RelativeKalman(cfg)
    rng = np.random.default_rng(4)
    kf.update_position(np.array([1.0, -0.5, -2.0]), t=0.0)
    x = kf.kf.x.reshape(6).copy()
    P = kf.P.copy()
    O = cfg.position_noise ** 2 * np.eye(3)
    assert kf.innovation is None and kf.n_position_updates == 0  # the first fix initialises
    for k in range(30):
        dts = rng.uniform(0.002, 0.01, size=int(rng.integers(1, 6)))
        for dt in dts:
            kf.predict(dt)
            x = phi(dt) @ x
            P = phi(dt) @ P @ phi(dt).T + process_noise(dt, cfg.accel_noise)
            pp, pv = kf.cov_traces()
            assert pp == pytest.approx(np.trace(P[:3, :3]), rel=1e-9)
            assert pv == pytest.approx(np.trace(P[3:, 3:]), rel=1e-9)
        z = x[:3] + rng.normal(0, 0.05, 3)
        y = z - H_POS @ x
        S = H_POS @ P @ H_POS.T + O
        nis = float(y @ np.linalg.solve(S, y))
        kf.update_position(z)
        assert kf.n_position_updates == k + 1
        np.testing.assert_allclose(kf.innovation, y, rtol=1e-9, atol=1e-12)
        assert kf.nis == pytest.approx(nis, rel=1e-9)
        K = P @ H_POS.T @ np.linalg.inv(S)
        x = x + K @ y
        P = (np.eye(6) - K @ H_POS) @ P
        pp, pv = kf.cov_traces()
        assert pp == pytest.approx(np.trace(P[:3, :3]), rel=1e-6)
        assert pv == pytest.approx(np.trace(P[3:, 3:]), rel=1e-6)
