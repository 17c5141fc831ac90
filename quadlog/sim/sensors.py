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


def quat_to_R(q: tuple[float, float, float, float]) -> np.ndarray:
    """Unit quaternion [w, x, y, z] -> (3, 3) rotation matrix."""
    w, x, y, z = q
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * n, x * n, y * n, z * n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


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
        specific force [m/s^2] (all body FRD)."""
        c = self.cfg
        n = self.rng.standard_normal(9)
        if c.attitude_noise > 0:
            a = c.attitude_noise
            q = quat_mul(q_wxyz, quat_exp(a * n[0], a * n[1], a * n[2]))
        else:
            q = q_wxyz
        R = quat_to_R(q)
        om = np.array(omega) + self.gyro_bias + c.gyro_noise * n[3:6]
        acc = np.array(sf_body) + self.accel_bias + c.accel_noise * n[6:9]
        return R, om, acc


class MocapModel:
    """OptiTrack: position noise [m] and attitude noise [rad] per axis."""

    def __init__(self, cfg: MocapSensor, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng

    def measure(self, p: list[float], q_wxyz: tuple[float, float, float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
        """(p [m], R) of one body, world frame."""
        n = self.rng.standard_normal(6)
        a = self.cfg.attitude_noise
        q = quat_mul(q_wxyz, quat_exp(a * n[3], a * n[4], a * n[5])) if a > 0 else q_wxyz
        return np.array(p) + self.cfg.position_noise * n[:3], quat_to_R(q)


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
        self.sigma = [cfg.position_noise * gain] * 3 + [cfg.velocity_noise * gain] * 3
        self.x1 = [0.0] * 6
        self.x2 = [0.0] * 6
        self.x3 = [0.0] * 6
        self._w: list[float] = []
        # start from the stationary distribution: run the filter in for 10 time constants
        for _ in range(int(10 * 3 * tau / dt_s) if a > 0 else 0):
            self._step()

    def _step(self) -> list[float]:
        if len(self._w) < 6:  # white noise drawn in blocks (same stream, fewer calls)
            self._w = self.rng.standard_normal(6 * 512).tolist()[::-1]
        w = self._w
        sig = self.sigma
        a = self.a
        b = 1.0 - a
        x1, x2, x3 = self.x1, self.x2, self.x3
        if a == 0.0:
            return [sig[i] * w.pop() for i in range(6)]
        for i in range(6):
            x1[i] = a * x1[i] + b * sig[i] * w.pop()
            x2[i] = a * x2[i] + b * x1[i]
            x3[i] = a * x3[i] + b * x2[i]
        return x3

    def estimate(self, s: list[float], e_v: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """(s [m], e_v [m/s]) as the controller gets them (one control step later)."""
        n = self._step()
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
