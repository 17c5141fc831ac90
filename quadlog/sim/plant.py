"""The rigid-body plant (4a)-(4d) in the paper's frames (world z down, body FRD):

    dp/dt = v                                   (4a)
    dv/dt = -(f/m) R e3 + g e3 + d_f            (4b)
    dR/dt = R Omega^                            (4c)
    J dOmega/dt = tau - Omega x J Omega + d_tau (4d)

Integrated with classical RK4 (13 floats: p, v, the unit quaternion q = [w, x, y, z] of R,
Omega); dq/dt = q (x) [0, Omega]/2 is (4c) in quaternion form and q is re-normalised after
each step, which keeps R orthonormal to round-off (re-projection onto SO(3)). The code is
compiled, written once in quadlog.sim.dynamics (the RK4 step, (4a)-(4d), the disturbances,
the mixer and the lag); the classes here hold the parameters and the state.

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
from typing import Any

import numpy as np

from quadlog.config import VehicleConfig
from quadlog.errors import QuadlogError
from quadlog.sim import dynamics as _dyn
from quadlog.sim.dynamics import DistArrays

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
        self.airmode_code = {"rpy": _dyn.AIRMODE_RPY, "disabled": _dyn.AIRMODE_DISABLED
                             }.get(self.airmode, _dyn.AIRMODE_ROLL_PITCH)

    # -- maps --------------------------------------------------------------------------------
    def to_motors(self, f: float, tau: Sequence[float] | np.ndarray) -> np.ndarray:
        """Unclipped motor thrusts T [N] (FR, BR, BL, FL) for a wrench (f [N], tau [N m] FRD)."""
        return np.array([*self._mix(_dyn.M_TO_MOTORS, f, tau)[:4]])

    motor_thrusts = to_motors  # the earlier name

    def from_motors(self, T: Sequence[float] | np.ndarray
                    ) -> tuple[float, tuple[float, float, float]]:
        """The wrench (f [N], tau [N m] FRD) of four motor thrusts T [N]: A T (each row summed
        in motor order, as the compiled motor loop does)."""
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
            return bool(self._mix(_dyn.M_IN_LIMITS, float(f_a), tau_a.reshape(3), tol)[4])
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

    # -- saturation (PX4 sequential desaturation, quadlog.sim.dynamics) ---------------------
    def saturated_motors(self, f: float, tau: Sequence[float]) -> np.ndarray:
        """Motor thrusts [N] after the documented saturation rule (always within limits)."""
        return np.array([*self._mix(_dyn.M_SATURATED_MOTORS, f, tau)[:4]])

    def saturate(self, f: float, tau: Sequence[float]
                 ) -> tuple[float, tuple[float, float, float], bool]:
        """(f_applied, tau_applied, saturated): the wrench the motors can give for a command.

        Inside the attainable set the command is returned unchanged (saturated = False);
        outside, the motor thrusts of :meth:`saturated_motors` (PX4's rule) mapped back."""
        fa, tx, ty, tz, sat = self._mix(_dyn.M_SATURATE, f, tau)
        return fa, (tx, ty, tz), bool(sat)

    def _mix(self, op: int, f: float, tau: Sequence[float] | np.ndarray, tol: float = 0.0
             ) -> tuple[float, float, float, float, bool]:
        return _dyn.mixer_call(op, self.A, self.A_inv, self.t_min, self.t_max,
                               self.airmode_code, float(tol), float(f), float(tau[0]),
                               float(tau[1]), float(tau[2]))

    limit = saturate  # the earlier name

    def saturate_all(self, f: np.ndarray, tau: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`saturate` on each of a series of commands (f (N,), tau (N, 3)): (f_applied,
        tau_applied, saturated (N,) bool), the wrench the config's mixer model gives (the
        what-if reconstruction's and the replay's mocap clock fit's actuator model)."""
        fo = np.empty_like(f)
        to = np.empty_like(tau)
        sat = np.zeros(len(f), dtype=bool)
        for i in range(len(f)):
            fa, ta, s = self.saturate(float(f[i]), (float(tau[i, 0]), float(tau[i, 1]),
                                                    float(tau[i, 2])))
            fo[i] = fa
            to[i] = ta
            sat[i] = bool(s)
        return fo, to, sat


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
        each step [N]."""
        means = np.empty((n, 4))
        _dyn.lag_steps(self.T, np.asarray(T_sp, dtype=np.float64).reshape(4), float(h), int(n),
                       self.tau_m, means)
        return [tuple(r) for r in means.tolist()]  # type: ignore[misc]


def ground_contact(state: list[float], ground_z: float) -> list[float]:
    """The minimal ground of a hardware-like flight (world z down: the ground is the plane
    z = ``ground_z``, a vehicle below it has ``p_z > ground_z``): a vehicle that reached the
    ground while moving down, or rests on it while its thrust is below its weight, is held at
    ground height with no velocity and no body rate (a perfectly inelastic contact with full
    friction: no bounce, no sliding); its attitude is kept. A vehicle lifting off (moving up)
    is left alone. Applied after every integration step (:meth:`QuadPlant.advance` with
    ``QuadPlant.ground_z`` set), compiled: quadlog.sim.dynamics.ground_contact."""
    Y = np.array(state, dtype=np.float64).reshape(13)
    _dyn.ground_contact_py(Y, float(ground_z))
    new = Y.tolist()
    return state if new == list(state) else new  # left alone: the state itself


def dist_arrays(dist: object) -> DistArrays | None:
    """The compiled form of a disturbance (quadlog.sim.dynamics.DistArrays), when it has one:
    an object with ``arrays()`` (the simulator's DisturbanceModel, the what-if's KnotDist) or
    a bound method of one (``model.eval``); None for another callable."""
    owner = getattr(dist, "__self__", dist)
    arrays = getattr(owner, "arrays", None)
    return arrays() if callable(arrays) else None


class QuadPlant:
    """RK4 integrator of (4a)-(4d) with a zero-order-held wrench and time-varying disturbances.

    ``dist(t, px, py, pz, R9) -> (dfx, dfy, dfz, dtx, dty, dtz)`` gives d_f (world, m/s^2) and
    d_tau (body, N m); ``None`` means no disturbance. The simulator's and the what-if's
    disturbances carry their compiled form (:func:`dist_arrays`) and are evaluated in the
    compiled loop; another callable must depend on time alone (``dist_time_only``): it is
    asked at the stage times of each advance, and the compiled loop flies those values.
    """

    def __init__(self, vehicle: VehicleConfig, dist: DistFn | None = None,
                 max_step_s: float = 1e-3) -> None:
        self.m = float(vehicle.m)
        self.m_inv = 1.0 / self.m
        self.g = float(vehicle.g)
        J = vehicle.J_array
        self.J = tuple(float(x) for x in np.asarray(J).ravel())
        self.C = _dyn.constants(self.m, self.g, J)
        self.dist = dist
        self._arrays = _dyn.no_dist() if dist is None else dist_arrays(dist)
        #: the disturbance depends on time alone, neither on the position nor on the attitude
        #: (set by the simulator's runner when no fan blows, and by the re-flight); a Python
        #: callable that does not is refused
        self.dist_time_only = False
        self.max_step_s = float(max_step_s)
        self._ground_z: float | None = None
        self.y = np.zeros(13)
        self.y[6] = 1.0
        self.t = 0.0
        self._announced = False  # the compiling notice, at the first compiled advance

    @property
    def ground_z(self) -> float | None:
        """The ground plane's z (world, down) for a hardware-like flight (:func:`ground_contact`
        after each step); None: no ground (the paper's simulations)."""
        return self._ground_z

    @ground_z.setter
    def ground_z(self, z: float | None) -> None:
        self._ground_z = None if z is None else float(z)
        self.C[_dyn.C_GROUND] = 0.0 if z is None else 1.0
        self.C[_dyn.C_GROUND_Z] = 0.0 if z is None else float(z)

    # -- state access ---------------------------------------------------------------------
    @property
    def state(self) -> State:
        """[px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz] as floats (a copy)."""
        return self.y.tolist()

    @state.setter
    def state(self, s: Sequence[float]) -> None:
        self.y = np.array(s, dtype=np.float64).reshape(13)

    def set_state(self, t: float, p: Sequence[float], v: Sequence[float], R: np.ndarray,
                  omega: Sequence[float]) -> None:
        """Set the state at time t [s] (R body->world, omega body FRD [rad/s])."""
        q = R_to_quat_wxyz(R)
        self.state = [float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]),
                      float(v[2]), *q, float(omega[0]), float(omega[1]), float(omega[2])]
        self.t = float(t)

    @property
    def p(self) -> np.ndarray:
        return self.y[0:3].copy()

    @property
    def v(self) -> np.ndarray:
        return self.y[3:6].copy()

    @property
    def q_wxyz(self) -> np.ndarray:
        return self.y[6:10].copy()

    @property
    def R9(self) -> tuple[float, ...]:
        y = self.y
        return quat_wxyz_to_R9(float(y[6]), float(y[7]), float(y[8]), float(y[9]))

    @property
    def R(self) -> np.ndarray:
        return np.array(self.R9).reshape(3, 3)

    @property
    def omega(self) -> np.ndarray:
        return self.y[10:13].copy()

    # -- disturbances ---------------------------------------------------------------------
    def _dist(self, times: Sequence[float] | None) -> DistArrays:
        """The disturbance's arrays; a Python callable (of time alone) as a table of its
        values at ``times`` (the stage times of an advance)."""
        if self._arrays is not None:
            return self._arrays
        if not self.dist_time_only:
            raise QuadlogError("the plant's disturbance depends on the state but has no "
                               "compiled form (quadlog.sim.dynamics.DistArrays: the "
                               "simulator's DisturbanceModel or knots); give one, or a "
                               "function of time alone with dist_time_only = True")
        assert self.dist is not None and times is not None
        y = self.y
        px, py, pz = float(y[0]), float(y[1]), float(y[2])
        at_times = getattr(self.dist, "at_times", None)
        vals = (at_times(times) if at_times is not None
                else [self.dist(x, px, py, pz, None) for x in times])
        tab = np.array(vals, dtype=np.float64).reshape(len(times), 6)
        z = _dyn.no_dist()
        return DistArrays(z.kt, z.kD, tab, z.harm, z.fan, True)

    # -- dynamics ---------------------------------------------------------------------------
    def deriv(self, t: float, s: Sequence[float], f: float, tx: float, ty: float,
              tz: float) -> list[float]:
        """Right-hand side of (4a)-(4d) (quaternion form of (4c)) at state s."""
        Y = np.array(s, dtype=np.float64).reshape(13)
        if self._arrays is None and self.dist is not None:
            R9 = quat_wxyz_to_R9(float(Y[6]), float(Y[7]), float(Y[8]), float(Y[9]))
            d = self.dist(t, float(Y[0]), float(Y[1]), float(Y[2]), R9)
            z = _dyn.no_dist()
            D = DistArrays(z.kt, z.kD, np.array([d], dtype=np.float64), z.harm, z.fan, True)
        else:
            D = self._dist(None)
        return list(_dyn.plant_query(_dyn.Q_DERIV, Y, float(t), float(f), float(tx), float(ty),
                                     float(tz), self.C, *D[:5]))

    def rk4_step(self, h: float, f: float, tau: Sequence[float]) -> None:
        """One classical RK4 step of length h [s] with the wrench held; q re-normalised."""
        t = self.t
        D = self._dist(None if self._arrays is not None else [t, t + 0.5 * h, t + h])
        self.t = self._advance(False, t, 1, float(h), float(f), tau, None, D)

    @staticmethod
    def _stage_times(t: float, n: int, h: float) -> list[float]:
        """The times at which n RK4 steps of h from t evaluate a disturbance of time alone:
        t_0, t_0 + h/2, t_1, ..., t_n, with t_{j+1} = t_j + h (as the compiled loop steps)."""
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
        D = self._dist(None if self._arrays is not None else self._stage_times(self.t, n, h))
        self._advance(False, self.t, n, h, float(f), tau, None, D)
        self.t = t_end  # no drift of the float clock

    def advance_motors(self, t_end: float, T_sp: np.ndarray, lag: MotorLag,
                       mixer: QuadXMixer) -> None:
        """Integrate to t_end [s] with the motors lagging towards the setpoints T_sp [N]: in
        equal steps <= max_step_s, each with the wrench of the lag's mean thrust over it."""
        steps = self._substeps(t_end)
        if steps is None:
            return
        n, h = steps
        D = self._dist(None if self._arrays is not None else self._stage_times(self.t, n, h))
        self._advance(True, self.t, n, h, 0.0, (0.0, 0.0, 0.0), (lag, T_sp, mixer), D)
        self.t = t_end

    _NO_LAG = (np.zeros(4), np.zeros(4), 1.0, np.eye(4))

    def _advance(self, motors: bool, t: float, n: int, h: float, f: float,
                 tau: Sequence[float], lag: tuple[MotorLag, Any, QuadXMixer] | None,
                 D: DistArrays) -> float:
        """The compiled advance (quadlog.sim.dynamics.plant_advance); returns the time."""
        if not self._announced:  # here, not when built: a loop may fly the plant's arrays
            from quadlog._jit import compiling_notice

            compiling_notice(_dyn.plant_advance)
            self._announced = True
        if lag is not None:
            lg, T_sp, mixer = lag
            L = (lg.T, np.asarray(T_sp, dtype=np.float64).reshape(4), lg.tau_m, mixer.A)
        else:
            L = self._NO_LAG
        return _dyn.plant_advance(motors, self.y, t, n, h, f, float(tau[0]),
                                  float(tau[1]), float(tau[2]), *L, self.C, *D[:5])

    def acceleration(self, f: float) -> tuple[list[float], list[float]]:
        """(dv/dt world [m/s^2], specific force in the body [m/s^2]) at the current state.

        Specific force = R^T (dv/dt - g e3) = -(f/m) e3 + R^T d_f: what an accelerometer reads.
        """
        if self._arrays is None and self.dist is not None:
            y = self.y
            d = self.dist(self.t, float(y[0]), float(y[1]), float(y[2]), self.R9)
            z = _dyn.no_dist()
            D = DistArrays(z.kt, z.kD, np.array([d], dtype=np.float64), z.harm, z.fan, True)
        else:
            D = self._dist(None)
        r = _dyn.plant_query(_dyn.Q_ACCEL, self.y, self.t, float(f), 0.0, 0.0, 0.0, self.C,
                             *D[:5])
        return list(r[0:3]), list(r[3:6])
