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

Optional motor model (``vehicle.motor_limits``, ``vehicle.motor_lag``): a quad-X mixer (arms
at +-45 deg, length cfg.vehicle.arm_length, rotor yaw moment c_tau = cfg.vehicle.yaw_moment_coeff
per newton) maps the wrench to 4 motor thrusts, saturates them into [motor_thrust_min,
motor_thrust_max] by PX4's sequential desaturation (:class:`QuadXMixer`), and the motors follow
their setpoints with a first-order lag (:class:`MotorLag`, :meth:`QuadPlant.advance_motors`).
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
    [f, tau_x, tau_y, tau_z] = A T with rows [1], [-y_i], [x_i], [s_i c_tau]
    (:meth:`from_motors`), and T = A^-1 [f, tau] (:meth:`to_motors`).

    The attainable set is the image of the box [motor_thrust_min, motor_thrust_max]^4 under A;
    :meth:`authority_check` tests membership, :meth:`torque_authority` gives its extent along a
    torque direction at a given collective (defaults at hover: 2.60 N m about a body axis, 1.84
    N m about the roll-pitch diagonal, 0.235 N m in yaw).

    :meth:`saturate` is PX4's ``ControlAllocationSequentialDesaturation`` (PX4-Autopilot,
    src/modules/control_allocator/ControlAllocation/ControlAllocationSequentialDesaturation.cpp)
    in newtons per motor instead of normalised outputs; ``vehicle.mixer_airmode`` selects its
    MC_AIRMODE: "roll_pitch" (1, default), "rpy" (2) or "disabled" (0). docs/equations.md
    "Motors and mixer" states the rule and why it replaced the uniform torque scaling.
    Pure numpy and floats; no state (the motor lag is :class:`MotorLag`).
    """

    def __init__(self, vehicle: VehicleConfig) -> None:
        a = vehicle.arm_length / math.sqrt(2.0)
        c = vehicle.yaw_moment_coeff
        xs = (a, -a, -a, a)       # front-right, back-right, back-left, front-left
        ys = (a, a, -a, -a)
        spin = (1.0, -1.0, 1.0, -1.0)
        self.A = np.array([[1.0] * 4, [-y for y in ys], list(xs), [s * c for s in spin]])
        self.A_inv = np.linalg.inv(self.A)
        self._A_rows = tuple(tuple(float(x) for x in row) for row in self.A)
        self.t_min = float(getattr(vehicle, "motor_thrust_min", 0.0))
        self.t_max = float(vehicle.motor_thrust_max)
        self.airmode = str(getattr(vehicle, "mixer_airmode", "roll_pitch"))
        # columns of A^-1: motor thrust change per unit f, tau_x, tau_y, tau_z
        self._cols = [self.A_inv[:, j].copy() for j in range(4)]

    # -- maps --------------------------------------------------------------------------------
    def to_motors(self, f: float, tau: Sequence[float] | np.ndarray) -> np.ndarray:
        """Unclipped motor thrusts T [N] (FR, BR, BL, FL) for a wrench (f [N], tau [N m] FRD)."""
        return self.A_inv @ np.array([f, tau[0], tau[1], tau[2]], dtype=float)

    motor_thrusts = to_motors  # the earlier name

    def from_motors(self, T: Sequence[float] | np.ndarray
                    ) -> tuple[float, tuple[float, float, float]]:
        """The wrench (f [N], tau [N m] FRD) of four motor thrusts T [N]: A T, in floats
        (each row summed in motor order; the simulator's motor loop calls this per sub-step)."""
        t0, t1, t2, t3 = T if type(T) is tuple else [float(x) for x in T]
        (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3), (d0, d1, d2, d3) = self._A_rows
        return (a0 * t0 + a1 * t1 + a2 * t2 + a3 * t3,
                (b0 * t0 + b1 * t1 + b2 * t2 + b3 * t3, c0 * t0 + c1 * t1 + c2 * t2 + c3 * t3,
                 d0 * t0 + d1 * t1 + d2 * t2 + d3 * t3))

    # -- authority ---------------------------------------------------------------------------
    def authority_check(self, f: np.ndarray | float, tau: np.ndarray | Sequence[float],
                        tol: float = 1e-9) -> np.ndarray | bool:
        """Is the wrench inside the attainable set (every motor of A^-1 [f, tau] within
        [motor_thrust_min - tol, motor_thrust_max + tol])? Scalar f and a 3-vector tau give a
        bool; arrays f (N,) and tau (N, 3) (e.g. the logged commands of a replay) give (N,)."""
        f_a = np.asarray(f, dtype=float)
        tau_a = np.asarray(tau, dtype=float)
        if f_a.ndim == 0:
            T = self.to_motors(float(f_a), tau_a.reshape(3))
            return bool(T.min() >= self.t_min - tol and T.max() <= self.t_max + tol)
        W = np.column_stack([f_a.reshape(-1), tau_a.reshape(-1, 3)])
        T = W @ self.A_inv.T
        return (T.min(axis=1) >= self.t_min - tol) & (T.max(axis=1) <= self.t_max + tol)

    def torque_authority(self, f: float, direction: Sequence[float]) -> float:
        """Largest k >= 0 [N m] with (f, k d/|d|) attainable: the authority along a torque
        direction d at collective f [N] (0 when f itself is outside [4 T_min, 4 T_max])."""
        d = np.asarray(direction, dtype=float)
        d = d / float(np.linalg.norm(d))
        T0 = self.A_inv[:, 0] * float(f)
        if T0.min() < self.t_min - 1e-12 or T0.max() > self.t_max + 1e-12:
            return 0.0
        g = self.A_inv[:, 1:] @ d
        k = math.inf
        for t0, gi in zip(T0.tolist(), g.tolist(), strict=True):
            if gi > 1e-15:
                k = min(k, (self.t_max - t0) / gi)
            elif gi < -1e-15:
                k = min(k, (self.t_min - t0) / gi)
        return max(0.0, k)

    def hover_authority(self, m: float, g: float) -> dict[str, float]:
        """Per-axis and diagonal torque authority at hover f = m g [N m]."""
        f = m * g
        return {"roll": self.torque_authority(f, (1.0, 0.0, 0.0)),
                "pitch": self.torque_authority(f, (0.0, 1.0, 0.0)),
                "yaw": self.torque_authority(f, (0.0, 0.0, 1.0)),
                "roll_pitch_diagonal": self.torque_authority(f, (1.0, 1.0, 0.0))}

    # -- saturation (PX4 sequential desaturation) --------------------------------------------
    @staticmethod
    def _gain(d: list[float], T: list[float], lo: float, hi: float) -> float:
        """PX4 computeDesaturationGain: k_min + k_max over the saturated motors."""
        k_min = k_max = 0.0
        for di, ti in zip(d, T, strict=True):
            if abs(di) < 1e-12:
                continue
            if ti < lo:
                k = (lo - ti) / di
                k_min, k_max = min(k_min, k), max(k_max, k)
            if ti > hi:
                k = (hi - ti) / di
                k_min, k_max = min(k_min, k), max(k_max, k)
        return k_min + k_max

    def _desat(self, T: list[float], d: list[float], lo: float, hi: float,
               reduce_only: bool = False) -> list[float]:
        """PX4 desaturateActuators: move along d by the gain, then by half the new gain.
        ``reduce_only`` (PX4's increase_only on its negative thrust column): along the
        collective only downwards."""
        k = self._gain(d, T, lo, hi)
        if reduce_only and k > 0.0:
            return T
        T = [ti + k * di for ti, di in zip(T, d, strict=True)]
        k = 0.5 * self._gain(d, T, lo, hi)
        return [ti + k * di for ti, di in zip(T, d, strict=True)]

    def _mix_yaw(self, T: list[float], tz: float, lo: float, hi: float) -> list[float]:
        """PX4 mixYaw: add yaw, desaturate with yaw against a ceiling raised by 15 % of the
        range (some yaw response at full thrust), then reduce the collective only."""
        cf, _, _, cy = self._cols
        T = [ti + tz * ci for ti, ci in zip(T, cy.tolist(), strict=True)]
        T = self._desat(T, cy.tolist(), lo, hi + 0.15 * (hi - lo))
        return self._desat(T, cf.tolist(), lo, hi, reduce_only=True)

    def saturated_motors(self, f: float, tau: Sequence[float]) -> np.ndarray:
        """Motor thrusts [N] after the documented saturation rule (always within limits)."""
        lo, hi = self.t_min, self.t_max
        cf, cr, cp, cy = (c.tolist() for c in self._cols)
        tx, ty, tz = float(tau[0]), float(tau[1]), float(tau[2])
        f = float(f)
        if self.airmode == "rpy":
            T = [f * a + tx * b + ty * c + tz * d for a, b, c, d in zip(cf, cr, cp, cy,
                                                                        strict=True)]
            T = self._desat(T, cf, lo, hi)
            T = self._desat(T, cy, lo, hi)
        elif self.airmode == "disabled":
            T = [f * a + tx * b + ty * c for a, b, c in zip(cf, cr, cp, strict=True)]
            T = self._desat(T, cf, lo, hi, reduce_only=True)
            T = self._desat(T, cr, lo, hi)
            T = self._desat(T, cp, lo, hi)
            T = self._mix_yaw(T, tz, lo, hi)
        else:  # roll_pitch
            T = [f * a + tx * b + ty * c for a, b, c in zip(cf, cr, cp, strict=True)]
            T = self._desat(T, cf, lo, hi)
            T = self._mix_yaw(T, tz, lo, hi)
        return np.clip(np.array(T), lo, hi)  # PX4 clipActuatorSetpoint

    def saturate(self, f: float, tau: Sequence[float]
                 ) -> tuple[float, tuple[float, float, float], bool]:
        """(f_applied, tau_applied, saturated): the wrench the motors can give for a command.

        Inside the attainable set the command is returned unchanged (saturated = False);
        outside, the motor thrusts of :meth:`saturated_motors` (PX4's rule) mapped back."""
        if self.authority_check(f, tau, tol=0.0):
            return float(f), (float(tau[0]), float(tau[1]), float(tau[2])), False
        fa, ta = self.from_motors(self.saturated_motors(f, tau))
        return fa, ta, True

    limit = saturate  # the earlier name


class MotorLag:
    """First-order motor response dT/dt = (T_sp - T) / tau_m, per motor, solved exactly with
    the setpoint held: T(t + h) = T_sp + (T(t) - T_sp) e^{-h/tau_m}.

    :meth:`step` returns the *mean* thrust over the step (the exact impulse of the lagged
    thrust, so the plant's momentum is right for any sub-step length) and advances the state.
    """

    def __init__(self, time_constant_s: float, T0: Sequence[float] | np.ndarray) -> None:
        if not time_constant_s > 0:
            raise ValueError(f"motor time constant must be > 0 s, got {time_constant_s}")
        self.tau_m = float(time_constant_s)
        self.T = np.array(T0, dtype=float)

    @classmethod
    def at_hover(cls, vehicle: VehicleConfig, mixer: QuadXMixer) -> MotorLag:
        """The vehicle's lag (``motor_time_constant``) with the motors at hover thrust m g and
        no torque: the simulator's state before its first command."""
        return cls(vehicle.motor_time_constant,
                   mixer.to_motors(float(vehicle.m) * float(vehicle.g), (0.0, 0.0, 0.0)))

    def step(self, T_sp: np.ndarray, h: float) -> np.ndarray:
        """Advance by h [s] towards T_sp [N]; return the mean thrust over the step [N]."""
        if h <= 0.0:
            return self.T.copy()
        return np.array(self.steps(T_sp, h, 1)[0])

    def steps(self, T_sp: Sequence[float] | np.ndarray, h: float, n: int
              ) -> list[tuple[float, float, float, float]]:
        """Advance by n steps of h > 0 [s] towards T_sp [N] held; return the mean thrust of
        each step [N] (floats: the plant's motor loop)."""
        x = h / self.tau_m
        e = math.exp(-x)
        c = -math.expm1(-x) / x
        s0, s1, s2, s3 = (float(v) for v in T_sp)
        T0, T1, T2, T3 = self.T.tolist()
        means = []
        for _ in range(n):
            d0, d1, d2, d3 = T0 - s0, T1 - s1, T2 - s2, T3 - s3
            means.append((s0 + d0 * c, s1 + d1 * c, s2 + d2 * c, s3 + d3 * c))
            T0, T1, T2, T3 = s0 + d0 * e, s1 + d1 * e, s2 + d2 * e, s3 + d3 * e
        self.T = np.array([T0, T1, T2, T3])
        return means


def ground_contact(state: list[float], ground_z: float) -> list[float]:
    """The minimal ground of a hardware-like flight (world z down: the ground is the plane
    z = ``ground_z``, a vehicle below it has ``p_z > ground_z``): a vehicle that reached the
    ground while moving down, or rests on it while its thrust is below its weight, is held at
    ground height with no velocity and no body rate (a perfectly inelastic contact with full
    friction: no bounce, no sliding); its attitude is kept. A vehicle lifting off (moving up)
    is left alone. Applied after every integration step (:meth:`QuadPlant.advance` with
    ``QuadPlant.ground_z`` set)."""
    if state[2] >= ground_z and state[5] >= 0.0:
        return [state[0], state[1], float(ground_z), 0.0, 0.0, 0.0, state[6], state[7],
                state[8], state[9], 0.0, 0.0, 0.0]
    return state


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
        #: the disturbance depends on time alone, neither on the position nor on the attitude
        #: (set by the simulator's runner when no fan blows, and by the re-flight): advance()
        #: then takes the fused loop, which asks for it at the stage times only
        self.dist_time_only = False
        self.max_step_s = float(max_step_s)
        #: the ground plane's z (world, down) for a hardware-like flight (ground_contact
        #: after each step); None: no ground (the paper's simulations)
        self.ground_z: float | None = None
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

    def _rk4_run(self, n: int, h: float, f: float, tx: float, ty: float, tz: float,
                 wrenches: Sequence[tuple[float, float, float, float]] | None = None) -> None:
        """``n`` classical RK4 steps of length h [s] with the wrench (f, tx, ty, tz) held, or
        with ``wrenches[j]`` (f, tx, ty, tz) over step j (the lagging motors' mean wrench per
        sub-step), for a disturbance of time alone (or none): the same floats as ``n`` calls
        of :meth:`rk4_step` (the same operations in the same order, tested bit for bit),
        without what a state-dependent disturbance needs.

        (4a)-(4d) of :meth:`deriv`, inlined: the disturbance is asked once for each time the
        steps need (t_j, t_j + h/2 for both mid-point stages, t_j + h = t_{j+1}), in one call
        of its ``at_times(times)`` when it has one (a list of sorted times -> a list of
        6-tuples, the values its ``__call__`` gives); the stage positions are not formed
        (nothing reads them). This is the hot loop of the
        simulator and of the what-if re-flight (a thousand steps per simulated second)."""
        dist = self.dist
        m_inv, g = self.m_inv, self.g
        J0, J1, J2, J3, J4, J5, J6, J7, J8 = self.J
        I0, I1, I2, I3, I4, I5, I6, I7, I8 = self.Ji
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = self.state
        t = self.t
        h2 = 0.5 * h
        h6 = h / 6.0
        fm = f * m_inv
        zero: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        d1 = d2 = d4 = zero
        ds: list[tuple[float, ...]] | None = None
        if dist is not None:
            times = self._stage_times(t, n, h)
            at_times = getattr(dist, "at_times", None)
            ds = (at_times(times) if at_times is not None
                  else [dist(x, px, py, pz, None) for x in times])
        for j in range(n):
            if ds is not None:
                d1, d2, d4 = ds[2 * j], ds[2 * j + 1], ds[2 * j + 2]
            if wrenches is not None:
                f, tx, ty, tz = wrenches[j]
                fm = f * m_inv
            # -- stage 1 at (v, q, w)
            r02 = 2 * (qx * qz + qw * qy)
            r12 = 2 * (qy * qz - qw * qx)
            r22 = 1 - 2 * (qx * qx + qy * qy)
            a3 = -fm * r02 + d1[0]
            a4 = -fm * r12 + d1[1]
            a5 = -fm * r22 + g + d1[2]
            a6 = 0.5 * (-qx * wx - qy * wy - qz * wz)
            a7 = 0.5 * (qw * wx + qy * wz - qz * wy)
            a8 = 0.5 * (qw * wy - qx * wz + qz * wx)
            a9 = 0.5 * (qw * wz + qx * wy - qy * wx)
            Jw0 = J0 * wx + J1 * wy + J2 * wz
            Jw1 = J3 * wx + J4 * wy + J5 * wz
            Jw2 = J6 * wx + J7 * wy + J8 * wz
            m0 = tx - (wy * Jw2 - wz * Jw1) + d1[3]
            m1 = ty - (wz * Jw0 - wx * Jw2) + d1[4]
            m2 = tz - (wx * Jw1 - wy * Jw0) + d1[5]
            a10 = I0 * m0 + I1 * m1 + I2 * m2
            a11 = I3 * m0 + I4 * m1 + I5 * m2
            a12 = I6 * m0 + I7 * m1 + I8 * m2
            # -- stage 2 at t + h/2 from stage 1
            sx, sy, sz = vx + h2 * a3, vy + h2 * a4, vz + h2 * a5
            sqw, sqx, sqy, sqz = qw + h2 * a6, qx + h2 * a7, qy + h2 * a8, qz + h2 * a9
            swx, swy, swz = wx + h2 * a10, wy + h2 * a11, wz + h2 * a12
            b0, b1, b2 = sx, sy, sz
            r02 = 2 * (sqx * sqz + sqw * sqy)
            r12 = 2 * (sqy * sqz - sqw * sqx)
            r22 = 1 - 2 * (sqx * sqx + sqy * sqy)
            b3 = -fm * r02 + d2[0]
            b4 = -fm * r12 + d2[1]
            b5 = -fm * r22 + g + d2[2]
            b6 = 0.5 * (-sqx * swx - sqy * swy - sqz * swz)
            b7 = 0.5 * (sqw * swx + sqy * swz - sqz * swy)
            b8 = 0.5 * (sqw * swy - sqx * swz + sqz * swx)
            b9 = 0.5 * (sqw * swz + sqx * swy - sqy * swx)
            Jw0 = J0 * swx + J1 * swy + J2 * swz
            Jw1 = J3 * swx + J4 * swy + J5 * swz
            Jw2 = J6 * swx + J7 * swy + J8 * swz
            m0 = tx - (swy * Jw2 - swz * Jw1) + d2[3]
            m1 = ty - (swz * Jw0 - swx * Jw2) + d2[4]
            m2 = tz - (swx * Jw1 - swy * Jw0) + d2[5]
            b10 = I0 * m0 + I1 * m1 + I2 * m2
            b11 = I3 * m0 + I4 * m1 + I5 * m2
            b12 = I6 * m0 + I7 * m1 + I8 * m2
            # -- stage 3 at t + h/2 from stage 2
            sx, sy, sz = vx + h2 * b3, vy + h2 * b4, vz + h2 * b5
            sqw, sqx, sqy, sqz = qw + h2 * b6, qx + h2 * b7, qy + h2 * b8, qz + h2 * b9
            swx, swy, swz = wx + h2 * b10, wy + h2 * b11, wz + h2 * b12
            c0, c1, c2 = sx, sy, sz
            r02 = 2 * (sqx * sqz + sqw * sqy)
            r12 = 2 * (sqy * sqz - sqw * sqx)
            r22 = 1 - 2 * (sqx * sqx + sqy * sqy)
            c3 = -fm * r02 + d2[0]
            c4 = -fm * r12 + d2[1]
            c5 = -fm * r22 + g + d2[2]
            c6 = 0.5 * (-sqx * swx - sqy * swy - sqz * swz)
            c7 = 0.5 * (sqw * swx + sqy * swz - sqz * swy)
            c8 = 0.5 * (sqw * swy - sqx * swz + sqz * swx)
            c9 = 0.5 * (sqw * swz + sqx * swy - sqy * swx)
            Jw0 = J0 * swx + J1 * swy + J2 * swz
            Jw1 = J3 * swx + J4 * swy + J5 * swz
            Jw2 = J6 * swx + J7 * swy + J8 * swz
            m0 = tx - (swy * Jw2 - swz * Jw1) + d2[3]
            m1 = ty - (swz * Jw0 - swx * Jw2) + d2[4]
            m2 = tz - (swx * Jw1 - swy * Jw0) + d2[5]
            c10 = I0 * m0 + I1 * m1 + I2 * m2
            c11 = I3 * m0 + I4 * m1 + I5 * m2
            c12 = I6 * m0 + I7 * m1 + I8 * m2
            # -- stage 4 at t + h from stage 3
            sx, sy, sz = vx + h * c3, vy + h * c4, vz + h * c5
            sqw, sqx, sqy, sqz = qw + h * c6, qx + h * c7, qy + h * c8, qz + h * c9
            swx, swy, swz = wx + h * c10, wy + h * c11, wz + h * c12
            r02 = 2 * (sqx * sqz + sqw * sqy)
            r12 = 2 * (sqy * sqz - sqw * sqx)
            r22 = 1 - 2 * (sqx * sqx + sqy * sqy)
            e3 = -fm * r02 + d4[0]
            e4 = -fm * r12 + d4[1]
            e5 = -fm * r22 + g + d4[2]
            e6 = 0.5 * (-sqx * swx - sqy * swy - sqz * swz)
            e7 = 0.5 * (sqw * swx + sqy * swz - sqz * swy)
            e8 = 0.5 * (sqw * swy - sqx * swz + sqz * swx)
            e9 = 0.5 * (sqw * swz + sqx * swy - sqy * swx)
            Jw0 = J0 * swx + J1 * swy + J2 * swz
            Jw1 = J3 * swx + J4 * swy + J5 * swz
            Jw2 = J6 * swx + J7 * swy + J8 * swz
            m0 = tx - (swy * Jw2 - swz * Jw1) + d4[3]
            m1 = ty - (swz * Jw0 - swx * Jw2) + d4[4]
            m2 = tz - (swx * Jw1 - swy * Jw0) + d4[5]
            e10 = I0 * m0 + I1 * m1 + I2 * m2
            e11 = I3 * m0 + I4 * m1 + I5 * m2
            e12 = I6 * m0 + I7 * m1 + I8 * m2
            # -- the RK4 combination; q re-normalised
            qw += h6 * (a6 + 2.0 * (b6 + c6) + e6)
            qx += h6 * (a7 + 2.0 * (b7 + c7) + e7)
            qy += h6 * (a8 + 2.0 * (b8 + c8) + e8)
            qz += h6 * (a9 + 2.0 * (b9 + c9) + e9)
            nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw * nq, qx * nq, qy * nq, qz * nq
            px = px + h6 * (vx + 2.0 * (b0 + c0) + sx)
            py = py + h6 * (vy + 2.0 * (b1 + c1) + sy)
            pz = pz + h6 * (vz + 2.0 * (b2 + c2) + sz)
            vx = vx + h6 * (a3 + 2.0 * (b3 + c3) + e3)
            vy = vy + h6 * (a4 + 2.0 * (b4 + c4) + e4)
            vz = vz + h6 * (a5 + 2.0 * (b5 + c5) + e5)
            wx = wx + h6 * (a10 + 2.0 * (b10 + c10) + e10)
            wy = wy + h6 * (a11 + 2.0 * (b11 + c11) + e11)
            wz = wz + h6 * (a12 + 2.0 * (b12 + c12) + e12)
            t = t + h
        self.state = [px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz]
        self.t = t

    @staticmethod
    def _stage_times(t: float, n: int, h: float) -> list[float]:
        """The times at which n RK4 steps of h from t evaluate a disturbance of time alone:
        t_0, t_0 + h/2, t_1, ..., t_n, with t_{j+1} = t_j + h (as :meth:`_rk4_run` steps)."""
        h2 = 0.5 * h
        times = []
        for _ in range(n):
            times.append(t)
            times.append(t + h2)
            t = t + h
        times.append(t)
        return times

    def _split(self, t: float, t_end: float) -> tuple[int, float] | None:
        """(n, h): n equal steps of h <= max_step_s from t to t_end; None when t_end is not
        ahead of t."""
        span = t_end - t
        if span <= 0.0:
            return None
        n = max(1, math.ceil(span / self.max_step_s - 1e-9))
        return n, span / n

    def _substeps(self, t_end: float) -> tuple[int, float] | None:
        """(n, h) from the plant's time to t_end (:meth:`_split`); None when there is nothing
        to integrate (a time within 1e-12 s behind is taken as reached)."""
        steps = self._split(self.t, t_end)
        if steps is None and t_end - self.t > -1e-12:
            self.t = t_end
        return steps

    def advance(self, t_end: float, f: float, tau: Sequence[float]) -> None:
        """Integrate to t_end [s] with (f, tau) held, in equal steps <= max_step_s."""
        steps = self._substeps(t_end)
        if steps is None:
            return
        n, h = steps
        if self.ground_z is not None:
            for _ in range(n):
                self.rk4_step(h, f, tau)
                self.state = ground_contact(self.state, self.ground_z)
        elif self.dist is None or self.dist_time_only:
            self._rk4_run(n, h, f, float(tau[0]), float(tau[1]), float(tau[2]))
        else:
            for _ in range(n):
                self.rk4_step(h, f, tau)
        self.t = t_end  # no drift of the float clock

    def advance_motors(self, t_end: float, T_sp: np.ndarray, lag: MotorLag,
                       mixer: QuadXMixer) -> None:
        """Integrate to t_end [s] with the motors lagging towards the setpoints T_sp [N]: in
        equal steps <= max_step_s, each with the wrench of the lag's mean thrust over it."""
        steps = self._substeps(t_end)
        if steps is None:
            return
        n, h = steps
        wrenches = []
        for mean in lag.steps(T_sp, h, n):
            f, tau = mixer.from_motors(mean)
            wrenches.append((f, tau[0], tau[1], tau[2]))
        if self.ground_z is not None:
            for f, tx, ty, tz in wrenches:
                self.rk4_step(h, f, (tx, ty, tz))
                self.state = ground_contact(self.state, self.ground_z)
        elif self.dist is None or self.dist_time_only:
            self._rk4_run(n, h, *wrenches[0], wrenches=wrenches)
        else:
            for f, tx, ty, tz in wrenches:
                self.rk4_step(h, f, (tx, ty, tz))
        self.t = t_end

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
        if self.ground_z is not None and s[2] >= self.ground_z and a[2] >= 0.0 \
                and s[3] == s[4] == s[5] == 0.0:
            a = [0.0, 0.0, 0.0]  # resting on the ground: its normal force holds the weight
        sx, sy, sz = a[0], a[1], a[2] - self.g
        sb = [R9[0] * sx + R9[3] * sy + R9[6] * sz,
              R9[1] * sx + R9[4] * sy + R9[7] * sz,
              R9[2] * sx + R9[5] * sy + R9[8] * sz]
        return a, sb
