"""The rigid-body plant (4a)-(4d) in the paper's frames (world z down, body FRD):

    dp/dt = v                                   (4a)
    dv/dt = -(f/m) R e3 + g e3 + d_f            (4b)
    dR/dt = R Omega^                            (4c)
    J dOmega/dt = tau - Omega x J Omega + d_tau (4d)

Integrated with classical RK4 in plain float arithmetic (13 floats: p, v, the unit quaternion
q = [w, x, y, z] of R, Omega); dq/dt = q (x) [0, Omega]/2 is (4c) in quaternion form and q is
re-normalised after each step, which keeps R orthonormal to round-off (re-projection onto
SO(3)). Numpy small-array overhead would dominate at these sizes, hence plain floats.

The wrench (f, tau) is held constant over each call of :meth:`QuadPlant.advance` (zero-order hold
of the controller); disturbances are evaluated at every RK4 stage.

Optional actuator limits: a quad-X mixer (arms at +-45 deg, length cfg.vehicle.arm_length,
rotor yaw moment c_tau = cfg.vehicle.yaw_moment_coeff per newton) maps the wrench to 4 motor
thrusts, keeps each in [0, motor_thrust_max] with attitude priority (the collective moves
first, then the torque share is scaled) and maps back (:class:`QuadXMixer`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from quadlog.config import VehicleConfig

State = list[float]  # [px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz]
DistFn = Callable[[float, float, float, float, Sequence[float] | None],  # R9 None: time only
                  tuple[float, float, float, float, float, float]]


def quat_wxyz_to_R9(qw: float, qx: float, qy: float, qz: float) -> tuple[float, ...]:
    """Unit quaternion [w, x, y, z] -> rotation matrix as a row-major 9-tuple."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy))


def R_to_quat_wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion [w, x, y, z], w >= 0."""
    from quadlog.geometry.so3 import matrix_to_quat_wxyz

    q = matrix_to_quat_wxyz(np.asarray(R, dtype=float))
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def rpy_to_R(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX Euler angles [rad] -> R (body FRD -> world): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


class QuadXMixer:
    """Quad-X allocation in FRD: motors at (+-a, +-a, 0), a = L/sqrt(2), thrust along -z_b.

    Motor i at (x_i, y_i) with force (0, 0, -T_i) gives torque r x F = (-y_i T_i, x_i T_i, 0);
    its drag moment is s_i c_tau T_i about z_b (s_i = +-1, alternating spin). So
    [f, tau_x, tau_y, tau_z] = A T with rows [1], [-y_i], [x_i], [s_i c_tau].
    """

    def __init__(self, vehicle: VehicleConfig) -> None:
        a = vehicle.arm_length / math.sqrt(2.0)
        c = vehicle.yaw_moment_coeff
        xs = (a, -a, -a, a)       # front-right, back-right, back-left, front-left
        ys = (a, a, -a, -a)
        spin = (1.0, -1.0, 1.0, -1.0)
        self.A = np.array([[1.0] * 4, [-y for y in ys], list(xs), [s * c for s in spin]])
        self.A_inv = np.linalg.inv(self.A)
        self.t_max = float(vehicle.motor_thrust_max)

    def motor_thrusts(self, f: float, tau: Sequence[float]) -> np.ndarray:
        """Unclipped motor thrusts [N] for a wrench (f [N], tau [N m] FRD)."""
        return self.A_inv @ np.array([f, tau[0], tau[1], tau[2]])

    def limit(self, f: float, tau: Sequence[float]) -> tuple[float, tuple[float, float, float],
                                                              bool]:
        """Per-motor limits [0, motor_thrust_max] with attitude priority; return
        (f, tau, saturated).

        A uniform change of all four thrusts changes only f (the torque rows of A sum to zero
        over the motors), so the collective is moved first: the thrust share of each motor is
        clipped to the range where the torque share still fits. If the torque share alone
        spans more than motor_thrust_max it is scaled down (direction kept). This is the usual
        desaturation of flight stacks: at near-zero commanded thrust (ERRATA: b1 ~ g while
        descending) the vehicle keeps attitude authority by adding thrust.
        """
        T = self.motor_thrusts(f, tau)
        base = 0.25 * float(f)
        if float(T.min()) >= 0.0 and float(T.max()) <= self.t_max:
            return float(f), (float(tau[0]), float(tau[1]), float(tau[2])), False
        Tt = T - base
        lo, hi = float(Tt.min()), float(Tt.max())
        if hi - lo > self.t_max:
            k = self.t_max / (hi - lo)
            Tt *= k
            lo, hi = lo * k, hi * k
        c = min(max(base, -lo), self.t_max - hi)
        w = self.A @ (Tt + c)
        return float(w[0]), (float(w[1]), float(w[2]), float(w[3])), True


class QuadPlant:
    """RK4 integrator of (4a)-(4d) with a zero-order-held wrench and time-varying disturbances.

    ``dist(t, px, py, pz, R9) -> (dfx, dfy, dfz, dtx, dty, dtz)`` gives d_f (world, m/s^2) and
    d_tau (body, N m); ``None`` means no disturbance.
    """

    def __init__(self, vehicle: VehicleConfig, dist: DistFn | None = None,
                 max_step_s: float = 1e-3) -> None:
        self.m = float(vehicle.m)
        self.m_inv = 1.0 / self.m
        self.g = float(vehicle.g)
        J = vehicle.J_array
        Ji = np.linalg.inv(J)
        self.J = tuple(float(x) for x in J.ravel())
        self.Ji = tuple(float(x) for x in Ji.ravel())
        self.dist = dist
        #: the disturbance ignores the attitude (set by the runner for harmonic-only models)
        self.dist_time_only = False
        self.max_step_s = float(max_step_s)
        self.state: State = [0.0] * 13
        self.state[6] = 1.0
        self.t = 0.0

    # -- state access ---------------------------------------------------------------------
    def set_state(self, t: float, p: Sequence[float], v: Sequence[float], R: np.ndarray,
                  omega: Sequence[float]) -> None:
        """Set the state at time t [s] (R body->world, omega body FRD [rad/s])."""
        q = R_to_quat_wxyz(R)
        self.state = [float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]),
                      float(v[2]), *q, float(omega[0]), float(omega[1]), float(omega[2])]
        self.t = float(t)

    @property
    def p(self) -> np.ndarray:
        return np.array(self.state[0:3])

    @property
    def v(self) -> np.ndarray:
        return np.array(self.state[3:6])

    @property
    def q_wxyz(self) -> np.ndarray:
        return np.array(self.state[6:10])

    @property
    def R9(self) -> tuple[float, ...]:
        s = self.state
        return quat_wxyz_to_R9(s[6], s[7], s[8], s[9])

    @property
    def R(self) -> np.ndarray:
        return np.array(self.R9).reshape(3, 3)

    @property
    def omega(self) -> np.ndarray:
        return np.array(self.state[10:13])

    # -- dynamics ---------------------------------------------------------------------------
    def deriv(self, t: float, s: Sequence[float], f: float, tx: float, ty: float,
              tz: float) -> list[float]:
        """Right-hand side of (4a)-(4d) (quaternion form of (4c))."""
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
        # R e3 (third column of R)
        r02 = 2 * (qx * qz + qw * qy)
        r12 = 2 * (qy * qz - qw * qx)
        r22 = 1 - 2 * (qx * qx + qy * qy)
        if self.dist is not None:
            R9 = None if self.dist_time_only else quat_wxyz_to_R9(qw, qx, qy, qz)
            dfx, dfy, dfz, dtx, dty, dtz = self.dist(t, px, py, pz, R9)
        else:
            dfx = dfy = dfz = dtx = dty = dtz = 0.0
        fm = f * self.m_inv
        ax = -fm * r02 + dfx
        ay = -fm * r12 + dfy
        az = -fm * r22 + self.g + dfz
        # dq = 0.5 q (x) [0, w]
        dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
        dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
        dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
        dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
        J = self.J
        Jw0 = J[0] * wx + J[1] * wy + J[2] * wz
        Jw1 = J[3] * wx + J[4] * wy + J[5] * wz
        Jw2 = J[6] * wx + J[7] * wy + J[8] * wz
        m0 = tx - (wy * Jw2 - wz * Jw1) + dtx
        m1 = ty - (wz * Jw0 - wx * Jw2) + dty
        m2 = tz - (wx * Jw1 - wy * Jw0) + dtz
        Ji = self.Ji
        return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz,
                Ji[0] * m0 + Ji[1] * m1 + Ji[2] * m2,
                Ji[3] * m0 + Ji[4] * m1 + Ji[5] * m2,
                Ji[6] * m0 + Ji[7] * m1 + Ji[8] * m2]

    def rk4_step(self, h: float, f: float, tau: Sequence[float]) -> None:
        """One classical RK4 step of length h [s] with the wrench held; q re-normalised.

        Written out stage by stage in local floats (this is the simulator's hot loop: about
        a thousand calls per simulated second)."""
        t = self.t
        tx, ty, tz = tau
        d = self.deriv
        s = self.state
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
        k1 = d(t, s, f, tx, ty, tz)
        h2 = 0.5 * h
        a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12 = k1
        k2 = d(t + h2, (px + h2 * a0, py + h2 * a1, pz + h2 * a2, vx + h2 * a3, vy + h2 * a4,
                        vz + h2 * a5, qw + h2 * a6, qx + h2 * a7, qy + h2 * a8, qz + h2 * a9,
                        wx + h2 * a10, wy + h2 * a11, wz + h2 * a12), f, tx, ty, tz)
        b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12 = k2
        k3 = d(t + h2, (px + h2 * b0, py + h2 * b1, pz + h2 * b2, vx + h2 * b3, vy + h2 * b4,
                        vz + h2 * b5, qw + h2 * b6, qx + h2 * b7, qy + h2 * b8, qz + h2 * b9,
                        wx + h2 * b10, wy + h2 * b11, wz + h2 * b12), f, tx, ty, tz)
        c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12 = k3
        k4 = d(t + h, (px + h * c0, py + h * c1, pz + h * c2, vx + h * c3, vy + h * c4,
                       vz + h * c5, qw + h * c6, qx + h * c7, qy + h * c8, qz + h * c9,
                       wx + h * c10, wy + h * c11, wz + h * c12), f, tx, ty, tz)
        e0, e1, e2, e3, e4, e5, e6, e7, e8, e9, e10, e11, e12 = k4
        h6 = h / 6.0
        qw += h6 * (a6 + 2.0 * (b6 + c6) + e6)
        qx += h6 * (a7 + 2.0 * (b7 + c7) + e7)
        qy += h6 * (a8 + 2.0 * (b8 + c8) + e8)
        qz += h6 * (a9 + 2.0 * (b9 + c9) + e9)
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self.state = [px + h6 * (a0 + 2.0 * (b0 + c0) + e0),
                      py + h6 * (a1 + 2.0 * (b1 + c1) + e1),
                      pz + h6 * (a2 + 2.0 * (b2 + c2) + e2),
                      vx + h6 * (a3 + 2.0 * (b3 + c3) + e3),
                      vy + h6 * (a4 + 2.0 * (b4 + c4) + e4),
                      vz + h6 * (a5 + 2.0 * (b5 + c5) + e5),
                      qw * n, qx * n, qy * n, qz * n,
                      wx + h6 * (a10 + 2.0 * (b10 + c10) + e10),
                      wy + h6 * (a11 + 2.0 * (b11 + c11) + e11),
                      wz + h6 * (a12 + 2.0 * (b12 + c12) + e12)]
        self.t = t + h

    def advance(self, t_end: float, f: float, tau: Sequence[float]) -> None:
        """Integrate to t_end [s] with (f, tau) held, in equal steps <= max_step_s."""
        span = t_end - self.t
        if span <= 0.0:
            self.t = t_end if span > -1e-12 else self.t
            return
        n = max(1, math.ceil(span / self.max_step_s - 1e-9))
        h = span / n
        for _ in range(n):
            self.rk4_step(h, f, tau)
        self.t = t_end  # no drift of the float clock

    def acceleration(self, f: float) -> tuple[list[float], list[float]]:
        """(dv/dt world [m/s^2], specific force in the body [m/s^2]) at the current state.

        Specific force = R^T (dv/dt - g e3) = -(f/m) e3 + R^T d_f: what an accelerometer reads.
        """
        s = self.state
        R9 = self.R9
        if self.dist is not None:
            dfx, dfy, dfz, _, _, _ = self.dist(self.t, s[0], s[1], s[2], R9)
        else:
            dfx = dfy = dfz = 0.0
        fm = f / self.m
        a = [-fm * R9[2] + dfx, -fm * R9[5] + dfy, -fm * R9[8] + self.g + dfz]
        sx, sy, sz = a[0], a[1], a[2] - self.g
        sb = [R9[0] * sx + R9[3] * sy + R9[6] * sz,
              R9[1] * sx + R9[4] * sy + R9[7] * sz,
              R9[2] * sx + R9[5] * sy + R9[8] * sz]
        return a, sb
