"""Sensor models of the simulated rig (paper frames: world z down, body FRD).

Every model draws from its own ``numpy.random.Generator`` (spawned from the run's seed), so a
seed reproduces a run exactly and switching one sensor on or off does not change another's
noise.

* :class:`ImuModel`: orientation = attitude with small noise (a body-frame rotation of
  std ``attitude_noise`` per axis), angular_velocity = body rates + constant bias + white noise,
  linear_acceleration = specific force R^T (dv/dt - g e3) + bias + noise (hover: -g e3 in FRD,
  i.e. +g along FLU z once written).
* :class:`MocapModel`: OptiTrack poses, position and attitude noise (mm, mrad).
* :class:`NoisyTruthEstimator`: the fast onboard estimate (true s, e_v + white noise).
* The vision estimator (render -> detect -> pose -> eq. (6) -> Kalman of Remark 1) is not
  here: it is :class:`quadlog.estimation.onboard.OnboardEstimator`, the one implementation
  shared with the replay (the runner injects the detection/pose callables from quadlog.vision).
* :class:`StampModel`: recording imperfections on sensor topics (clock offset, latency-like
  jitter, drops, receive latency).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadlog.sim.scenario import ImuSensor, MocapSensor, NoisyTruth, Recording


def quat_mul(a: tuple[float, float, float, float],
             b: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Hamilton product of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_exp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Rotation vector [rad] -> unit quaternion [w, x, y, z]."""
    th = math.sqrt(rx * rx + ry * ry + rz * rz)
    if th < 1e-12:
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    s = math.sin(0.5 * th) / th
    return (math.cos(0.5 * th), rx * s, ry * s, rz * s)


def quat_to_R9(w: float, x: float, y: float, z: float
               ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Quaternion [w, x, y, z] (normalised here) -> rotation matrix, row-major."""
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * n, x * n, y * n, z * n
    return (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y))


def quat_to_R(q: tuple[float, float, float, float]) -> np.ndarray:
    """Unit quaternion [w, x, y, z] -> (3, 3) rotation matrix."""
    return np.array(quat_to_R9(float(q[0]), float(q[1]), float(q[2]), float(q[3]))).reshape(3, 3)


def imu_measure(q: tuple[float, float, float, float], om: tuple[float, float, float],
                sf: tuple[float, float, float], n: np.ndarray, att: float, gn: float,
                an: float, gb: tuple[float, float, float], ab: tuple[float, float, float]
                ) -> tuple[tuple[float, ...], tuple[float, float, float],
                           tuple[float, float, float]]:
    """One IMU sample from 9 standard normals n (attitude, gyro, accel): (R row-major, omega,
    accel) = (R(q (x) exp(att n[0:3])), omega + bias + gn n[3:6], sf + bias + an n[6:9])."""
    if att > 0:
        q = quat_mul(q, quat_exp(att * n[0], att * n[1], att * n[2]))
    return (quat_to_R9(q[0], q[1], q[2], q[3]),
            ((om[0] + gb[0]) + gn * n[3], (om[1] + gb[1]) + gn * n[4],
             (om[2] + gb[2]) + gn * n[5]),
            ((sf[0] + ab[0]) + an * n[6], (sf[1] + ab[1]) + an * n[7],
             (sf[2] + ab[2]) + an * n[8]))


def mocap_measure(p: tuple[float, float, float], q: tuple[float, float, float, float],
                  n: np.ndarray, pn: float, an: float
                  ) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """One mocap pose from 6 standard normals n: (p + pn n[0:3], R(q (x) exp(an n[3:6])))."""
    if an > 0:
        q = quat_mul(q, quat_exp(an * n[3], an * n[4], an * n[5]))
    return ((p[0] + pn * n[0], p[1] + pn * n[1], p[2] + pn * n[2]),
            quat_to_R9(q[0], q[1], q[2], q[3]))


def cascade(w: np.ndarray, sig: np.ndarray, a: float, x: np.ndarray, out: np.ndarray) -> None:
    """The noisy-truth estimate's noise: n steps of white noise w (n, 6) through three cascaded
    first-order low-pass filters (pole a, states x (3, 6) advanced in place), scaled by sig
    (6,), into out (n, 6); a = 0: white noise sig w."""
    b = 1.0 - a
    for j in range(w.shape[0]):
        for i in range(6):
            if a == 0.0:
                out[j, i] = sig[i] * w[j, i]
                continue
            x[0, i] = a * x[0, i] + b * sig[i] * w[j, i]
            x[1, i] = a * x[1, i] + b * x[0, i]
            x[2, i] = a * x[2, i] + b * x[1, i]
            out[j, i] = x[2, i]


@dataclass
class ImuSample:
    """One IMU message as logged (paper frames) and the stamps it was logged with."""

    stamp_ns: int  #: header stamp (absolute) [ns]
    log_ns: int  #: receive time [ns]
    R: np.ndarray  #: (3, 3) orientation body FRD -> world
    omega: np.ndarray  #: (3,) body rates [rad/s], FRD
    accel: np.ndarray  #: (3,) specific force [m/s^2], FRD


class ImuModel:
    """IMU: noisy attitude, biased noisy rates and specific force (see module docstring)."""

    def __init__(self, cfg: ImuSensor, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.gyro_bias = rng.normal(0.0, cfg.gyro_bias, 3) if cfg.gyro_bias > 0 else np.zeros(3)
        self.accel_bias = (rng.normal(0.0, cfg.accel_bias, 3) if cfg.accel_bias > 0
                           else np.zeros(3))

    def measure(self, q_wxyz: tuple[float, float, float, float], omega: list[float],
                sf_body: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R, omega, accel) from the true attitude quaternion, body rates [rad/s] and
        specific force [m/s^2] (all body FRD): :func:`imu_measure` on 9 draws."""
        c = self.cfg
        n = self.rng.standard_normal(9)
        gb, ab = self.gyro_bias.tolist(), self.accel_bias.tolist()
        q, w, f = q_wxyz, omega, sf_body
        R9, om, acc = imu_measure((q[0], q[1], q[2], q[3]), (w[0], w[1], w[2]),
                                  (f[0], f[1], f[2]), n,
                                  c.attitude_noise, c.gyro_noise, c.accel_noise,
                                  (gb[0], gb[1], gb[2]), (ab[0], ab[1], ab[2]))
        return np.array(R9).reshape(3, 3), np.array(om), np.array(acc)


class MocapModel:
    """OptiTrack: position noise [m] and attitude noise [rad] per axis."""

    def __init__(self, cfg: MocapSensor, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng

    def measure(self, p: list[float], q_wxyz: tuple[float, float, float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
        """(p [m], R) of one body, world frame: :func:`mocap_measure` on 6 draws."""
        n = self.rng.standard_normal(6)
        q = q_wxyz
        p_m, R9 = mocap_measure((p[0], p[1], p[2]), (q[0], q[1], q[2], q[3]), n,
                                self.cfg.position_noise,
                                self.cfg.attitude_noise)
        return np.array(p_m), np.array(R9).reshape(3, 3)


class NoisyTruthEstimator:
    """The option ``estimator = "noisy_truth"``: true (s, e_v) + smooth coloured noise at every
    control step (fast runs without images).

    The noise is white noise through three cascaded first-order low-pass filters of time
    constant correlation_s / 3 each, scaled to the stationary std ``*_noise``. It stands in for
    a filtered estimate: a smooth error with a continuous second derivative. (White or
    first-order noise has steps; through eta_hat = z + alpha e_v (13) and the second-order
    differentiator (28) each step becomes a torque spike of tens of N m with Table I's gains.)
    """

    def __init__(self, cfg: NoisyTruth, rng: np.random.Generator, dt_s: float,
                 tag_rng: np.random.Generator | None = None) -> None:
        self.cfg = cfg
        self.rng = rng
        self.tag_rng = rng if tag_rng is None else tag_rng  # logged tag poses only
        tau = cfg.correlation_s / 3.0
        self.a = math.exp(-dt_s / tau) if tau > 0 else 0.0
        a = self.a
        if a > 0.0:
            k = np.arange(int(60 * tau / dt_s) + 10, dtype=float)
            h = (1 - a) ** 3 * (k + 1) * (k + 2) / 2 * a**k  # impulse response of the cascade
            gain = 1.0 / math.sqrt(float(np.sum(h * h)))
        else:
            gain = 1.0
        self.sigma = np.array([cfg.position_noise * gain] * 3 + [cfg.velocity_noise * gain] * 3)
        self.x = np.zeros((3, 6))  # the three filters' states
        # start from the stationary distribution: run the filter in for 10 time constants
        self.noise(int(10 * 3 * tau / dt_s) if a > 0 else 0)

    def noise(self, n: int) -> np.ndarray:
        """The next n noise rows (n, 6) (s [m], e_v [m/s]) of the stream: n x 6 draws through
        :func:`cascade` (compiled, quadlog.sim.loop)."""
        from quadlog.sim.loop import cascade_run

        out = np.empty((n, 6))
        if n:
            cascade_run(self.rng.standard_normal((n, 6)), self.sigma, self.a, self.x, out)
        return out

    def estimate(self, s: list[float], e_v: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """(s [m], e_v [m/s]) as the controller gets them (one control step later)."""
        n = self.noise(1)[0].tolist()
        return (np.array([s[0] + n[0], s[1] + n[1], s[2] + n[2]]),
                np.array([e_v[0] + n[3], e_v[1] + n[4], e_v[2] + n[5]]))

    def tag_pose(self, R_W_C: np.ndarray, p_W_C: np.ndarray, R_W_M: np.ndarray,
                 p_W_M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t_M_C, R_M_C): the true tag pose in the optical frame + position noise."""
        t, R = tag_pose_in_camera(R_W_C, p_W_C, R_W_M, p_W_M)
        return t + self.cfg.tag_position_noise * self.tag_rng.standard_normal(3), R


def tag_pose_in_camera(R_W_C: np.ndarray, p_W_C: np.ndarray, R_W_M: np.ndarray,
                       p_W_M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True (t_M^C [m], R_M^C) of the tag in the camera optical frame (eq. 5's extrinsics)."""
    R_C_W = np.asarray(R_W_C).T
    return R_C_W @ (np.asarray(p_W_M) - np.asarray(p_W_C)), R_C_W @ np.asarray(R_W_M)


class StampModel:
    """Recording imperfections on sensor topics: clock offset (mocap and camera clocks),
    non-negative jitter (stamp later than the true time, like a driver's latency), drops and
    receive latency (log time = stamp + latency). Commands and the relative state are never
    passed through this model."""

    def __init__(self, rec: Recording, rng: np.random.Generator) -> None:
        self.rec = rec
        self.rng = rng
        self.t0_ns = int(round(rec.start_time_s * 1e9))
        self.offset_ns = int(round(rec.clock_offset_s * 1e9))
        self.latency_ns = int(round(rec.receive_latency_s * 1e9))

    def stamps(self, t_ns: int, offset: bool) -> tuple[int, int] | None:
        """(stamp_ns, log_ns) absolute for a sample taken at sim time t_ns, None if dropped."""
        r = self.rec
        if r.drop_prob > 0 and self.rng.random() < r.drop_prob:
            return None
        stamp = self.t0_ns + t_ns
        if r.jitter_s > 0:
            stamp += int(round(abs(self.rng.normal(0.0, r.jitter_s)) * 1e9))
        log = stamp + self.latency_ns
        if offset:
            stamp += self.offset_ns
        return stamp, log

    def many(self, t_ns: np.ndarray, offset: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`stamps` of samples taken at t_ns (n,) in turn: (stamp_ns, log_ns, logged),
        int64, int64, bool (the stamps of a dropped sample are 0)."""
        t = np.asarray(t_ns, dtype=np.int64)
        r = self.rec
        if not (r.drop_prob > 0 or r.jitter_s > 0):  # no draws: the same sums on the arrays
            stamp = self.t0_ns + t
            return (stamp + self.offset_ns if offset else stamp, stamp + self.latency_ns,
                    np.ones(t.shape[0], dtype=bool))
        st = np.zeros(t.shape[0], dtype=np.int64)
        lg = np.zeros(t.shape[0], dtype=np.int64)
        ok = np.zeros(t.shape[0], dtype=bool)
        for i, ti in enumerate(t.tolist()):
            out = self.stamps(ti, offset)
            if out is not None:
                st[i], lg[i], ok[i] = out[0], out[1], True
        return st, lg, ok
