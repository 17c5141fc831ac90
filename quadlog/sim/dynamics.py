"""The plant (4a)-(4d), its disturbances, the quad-X mixer with PX4's desaturation and the motor
lag, compiled: the one implementation behind quadlog.sim.plant's classes, the simulator and the
what-if re-flight (docstrings there state the equations; this module is their code).

Layouts (float64 arrays unless noted):

* state ``Y`` (13): p, v, the unit quaternion q = [w, x, y, z] of R, Omega (changed in place);
* plant constants ``C`` (:func:`constants`): 1/m, g, J (9, row-major), J^-1 (9), m, the
  ground's flag and z (``C_GROUND``, ``C_GROUND_Z``: :func:`ground_contact` after each step);
* a disturbance (:class:`DistArrays`, built by quadlog.sim.plant.dist_arrays): exactly one of
  - knots ``kt`` (M,), ``kD`` (M, 6): the piecewise-linear interpolation of the what-if's
    reconstruction (the end values held outside),
  - a table ``tab`` (2n + 1, 6) of a Python disturbance of time alone at the stage times of
    one advance (t_0, t_0 + h/2, t_1, ..., t_n),
  - the simulator's model: harmonic terms ``harm`` (K, 4) [slot 0-5 (d_f x, y, z, d_tau x, y,
    z), amplitude, omega, phase] and the fan ``fan`` (:data:`NFAN`; fan[0] = 0: off),
  each row d = (d_f x, y, z [m/s^2, world], d_tau x, y, z [N m, body]);
* the mixer ``A`` (4, 4) (rows [1], [-y_i], [x_i], [s_i c_tau]) and ``Ai`` = A^-1 (4, 4).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from quadlog._jit import jit, jitable

#: fan parameters: on, position (3), max_gain, distance_ref, speed_ref, gust_rel, drag_coeff,
#: mass, direction (3, unit), r_cp (3), gusts (3 x (omega, phase))
NFAN = 22
Y13 = tuple[float, float, float, float, float, float, float, float, float, float, float, float,
            float]
D6 = tuple[float, float, float, float, float, float]
V4 = tuple[float, float, float, float]


class DistArrays(NamedTuple):
    """A disturbance as arrays (see the module docstring); ``time_only``: it depends on time
    alone (no fan)."""

    kt: np.ndarray
    kD: np.ndarray
    tab: np.ndarray
    harm: np.ndarray
    fan: np.ndarray
    time_only: bool


def no_dist() -> DistArrays:
    """No disturbance."""
    return DistArrays(np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)), np.zeros((0, 4)),
                      np.zeros(NFAN), True)


def constants(m: float, g: float, J: np.ndarray) -> np.ndarray:
    """C = [1/m, g, J (9), J^-1 (9), m, ground flag, ground z] (no ground)."""
    J = np.asarray(J, dtype=np.float64).reshape(3, 3)
    return np.concatenate([[1.0 / float(m), float(g)], J.ravel(), np.linalg.inv(J).ravel(),
                           [float(m), 0.0, 0.0]])


C_GROUND, C_GROUND_Z = 21, 22


@jitable
def ground_contact(Y: np.ndarray, ground_z: float) -> None:
    """The minimal ground (quadlog.sim.plant.ground_contact states it), in place: at or below
    the plane z = ground_z while not moving up, held there with no velocity and no body rate,
    the attitude kept."""
    if Y[2] >= ground_z and Y[5] >= 0.0:
        Y[2] = ground_z
        for i in (3, 4, 5, 10, 11, 12):
            Y[i] = 0.0


# -- disturbances --------------------------------------------------------------------------
@jitable
def knot_value(kt: np.ndarray, kD: np.ndarray, t: float) -> D6:
    """The piecewise-linear interpolation of kD on the knots kt at t, the end values held."""
    n = kt.shape[0]
    if t <= kt[0]:
        j = 0
        return (kD[j, 0], kD[j, 1], kD[j, 2], kD[j, 3], kD[j, 4], kD[j, 5])
    if t >= kt[n - 1]:
        j = n - 1
        return (kD[j, 0], kD[j, 1], kD[j, 2], kD[j, 3], kD[j, 4], kD[j, 5])
    j = int(np.searchsorted(kt, t, side="right")) - 1  # kt[j] <= t < kt[j + 1]
    lo, hi = kt[j], kt[j + 1]
    u = (t - lo) / (hi - lo)
    return (kD[j, 0] + u * (kD[j + 1, 0] - kD[j, 0]), kD[j, 1] + u * (kD[j + 1, 1] - kD[j, 1]),
            kD[j, 2] + u * (kD[j + 1, 2] - kD[j, 2]), kD[j, 3] + u * (kD[j + 1, 3] - kD[j, 3]),
            kD[j, 4] + u * (kD[j + 1, 4] - kD[j, 4]), kD[j, 5] + u * (kD[j + 1, 5] - kD[j, 5]))


@jitable
def wind_speed(fan: np.ndarray, t: float, px: float, py: float, pz: float) -> float:
    """The fan's wind speed at the vehicle [m/s] (0 when it is off)."""
    if fan[0] == 0.0:
        return 0.0
    dx, dy, dz = px - fan[1], py - fan[2], pz - fan[3]
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    gain = fan[4] if d <= 0.0 else min(fan[4], fan[5] / d)
    g = 0.0
    for i in range(3):
        g += math.sin(fan[16 + 2 * i] * t + fan[17 + 2 * i])
    return fan[6] * gain * (1.0 + fan[7] * g / 3.0)


@jitable
def model_value(harm: np.ndarray, fan: np.ndarray, t: float, px: float, py: float, pz: float,
                R: tuple[float, float, float, float, float, float, float, float, float],
                with_R: bool) -> D6:
    """The simulator's disturbance: harmonic sums per slot plus the fan (with the attitude R,
    row-major body -> world; without it, as for a disturbance of time alone, no fan)."""
    d = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    for i in range(harm.shape[0]):
        d[int(harm[i, 0])] += harm[i, 1] * math.cos(harm[i, 2] * t + harm[i, 3])
    dfx, dfy, dfz, dtx, dty, dtz = d[0], d[1], d[2], d[3], d[4], d[5]
    if fan[0] != 0.0 and with_R:
        u = wind_speed(fan, t, px, py, pz)
        k = fan[8] * u
        Fx, Fy, Fz = k * fan[10], k * fan[11], k * fan[12]
        m = fan[9]
        dfx += Fx / m
        dfy += Fy / m
        dfz += Fz / m
        # body force R^T F, torque r_cp x F_b
        bx = R[0] * Fx + R[3] * Fy + R[6] * Fz
        by = R[1] * Fx + R[4] * Fy + R[7] * Fz
        bz = R[2] * Fx + R[5] * Fy + R[8] * Fz
        rx, ry, rz = fan[13], fan[14], fan[15]
        dtx += ry * bz - rz * by
        dty += rz * bx - rx * bz
        dtz += rx * by - ry * bx
    return dfx, dfy, dfz, dtx, dty, dtz


@jitable
def quat_R9(qw: float, qx: float, qy: float, qz: float
            ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Unit quaternion [w, x, y, z] -> rotation matrix, row-major."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy))


@jitable
def dist_value(kt: np.ndarray, kD: np.ndarray, tab: np.ndarray, harm: np.ndarray,
               fan: np.ndarray, row: int, t: float, y: Y13) -> D6:
    """The disturbance at time t and stage state y (``row``: the stage's row of a table)."""
    if kt.shape[0] > 0:
        return knot_value(kt, kD, t)
    if tab.shape[0] > 0:
        return (tab[row, 0], tab[row, 1], tab[row, 2], tab[row, 3], tab[row, 4], tab[row, 5])
    if fan[0] != 0.0:
        return model_value(harm, fan, t, y[0], y[1], y[2], quat_R9(y[6], y[7], y[8], y[9]),
                           True)
    return model_value(harm, fan, t, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
                                                      1.0), False)


@jitable
def _y13(Y: np.ndarray) -> Y13:
    return (Y[0], Y[1], Y[2], Y[3], Y[4], Y[5], Y[6], Y[7], Y[8], Y[9], Y[10], Y[11], Y[12])


@jitable
def deriv(y: Y13, f: float, tx: float, ty: float, tz: float, d: D6, C: np.ndarray) -> Y13:
    """Right-hand side of (4a)-(4d) (quaternion form of (4c)) with the disturbance d."""
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = y
    # R e3 (third column of R)
    r02 = 2 * (qx * qz + qw * qy)
    r12 = 2 * (qy * qz - qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    fm = f * C[0]
    ax = -fm * r02 + d[0]
    ay = -fm * r12 + d[1]
    az = -fm * r22 + C[1] + d[2]
    # dq = 0.5 q (x) [0, w]
    dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    Jw0 = C[2] * wx + C[3] * wy + C[4] * wz
    Jw1 = C[5] * wx + C[6] * wy + C[7] * wz
    Jw2 = C[8] * wx + C[9] * wy + C[10] * wz
    m0 = tx - (wy * Jw2 - wz * Jw1) + d[3]
    m1 = ty - (wz * Jw0 - wx * Jw2) + d[4]
    m2 = tz - (wx * Jw1 - wy * Jw0) + d[5]
    return (vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz,
            C[11] * m0 + C[12] * m1 + C[13] * m2,
            C[14] * m0 + C[15] * m1 + C[16] * m2,
            C[17] * m0 + C[18] * m1 + C[19] * m2)


@jitable
def _axpy(y: Y13, a: float, k: Y13) -> Y13:
    """y + a k, element by element."""
    return (y[0] + a * k[0], y[1] + a * k[1], y[2] + a * k[2], y[3] + a * k[3],
            y[4] + a * k[4], y[5] + a * k[5], y[6] + a * k[6], y[7] + a * k[7],
            y[8] + a * k[8], y[9] + a * k[9], y[10] + a * k[10], y[11] + a * k[11],
            y[12] + a * k[12])


@jitable
def rk4_step(Y: np.ndarray, t: float, h: float, f: float, tx: float, ty: float, tz: float,
             C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray,
             harm: np.ndarray, fan: np.ndarray, row: int) -> None:
    """One classical RK4 step of length h [s] from (t, Y) with the wrench held; the
    disturbance at each stage (once for both mid-point stages when it depends on time alone);
    q re-normalised. Y is changed in place."""
    y = _y13(Y)
    h2 = 0.5 * h
    k1 = deriv(y, f, tx, ty, tz, dist_value(kt, kD, tab, harm, fan, row, t, y), C)
    y2 = _axpy(y, h2, k1)
    d2 = dist_value(kt, kD, tab, harm, fan, row + 1, t + h2, y2)
    k2 = deriv(y2, f, tx, ty, tz, d2, C)
    y3 = _axpy(y, h2, k2)
    if fan[0] != 0.0 and kt.shape[0] == 0 and tab.shape[0] == 0:
        d3 = dist_value(kt, kD, tab, harm, fan, row + 1, t + h2, y3)
    else:
        d3 = d2
    k3 = deriv(y3, f, tx, ty, tz, d3, C)
    y4 = _axpy(y, h, k3)
    k4 = deriv(y4, f, tx, ty, tz, dist_value(kt, kD, tab, harm, fan, row + 2, t + h, y4), C)
    h6 = h / 6.0
    for i in range(13):
        Y[i] = y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    nq = 1.0 / math.sqrt(Y[6] * Y[6] + Y[7] * Y[7] + Y[8] * Y[8] + Y[9] * Y[9])
    for i in range(6, 10):
        Y[i] = Y[i] * nq


@jitable
def rk4_run(Y: np.ndarray, t: float, n: int, h: float, f: float, tx: float, ty: float,
            tz: float, C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray,
            harm: np.ndarray, fan: np.ndarray, row0: int) -> float:
    """n RK4 steps of h from t with the wrench held; returns the time reached (t + h + ...).
    A table's rows for these steps start at ``row0``."""
    for j in range(n):
        rk4_step(Y, t, h, f, tx, ty, tz, C, kt, kD, tab, harm, fan, row0 + 2 * j)
        if C[C_GROUND] != 0.0:
            ground_contact(Y, C[C_GROUND_Z])
        t = t + h
    return t


@jitable
def accel(Y: np.ndarray, t: float, f: float, C: np.ndarray, kt: np.ndarray, kD: np.ndarray,
          tab: np.ndarray, harm: np.ndarray, fan: np.ndarray
          ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(dv/dt world [m/s^2], specific force R^T (dv/dt - g e3) in the body [m/s^2]) at (t, Y)
    (a table's disturbance: its first row)."""
    y = _y13(Y)
    R9 = quat_R9(y[6], y[7], y[8], y[9])
    d = dist_value(kt, kD, tab, harm, fan, 0, t, y)
    fm = f / C[20]
    a0, a1, a2 = -fm * R9[2] + d[0], -fm * R9[5] + d[1], -fm * R9[8] + C[1] + d[2]
    if (C[C_GROUND] != 0.0 and Y[2] >= C[C_GROUND_Z] and a2 >= 0.0 and Y[3] == 0.0
            and Y[4] == 0.0 and Y[5] == 0.0):
        a0, a1, a2 = 0.0, 0.0, 0.0  # resting on the ground: its normal force holds the weight
    sx, sy, sz = a0, a1, a2 - C[1]
    return (a0, a1, a2), (R9[0] * sx + R9[3] * sy + R9[6] * sz,
                          R9[1] * sx + R9[4] * sy + R9[7] * sz,
                          R9[2] * sx + R9[5] * sy + R9[8] * sz)


@jitable
def to_motors(Ai: np.ndarray, f: float, tx: float, ty: float, tz: float) -> V4:
    """Unclipped motor thrusts A^-1 [f, tau] (each row summed in order)."""
    return (Ai[0, 0] * f + Ai[0, 1] * tx + Ai[0, 2] * ty + Ai[0, 3] * tz,
            Ai[1, 0] * f + Ai[1, 1] * tx + Ai[1, 2] * ty + Ai[1, 3] * tz,
            Ai[2, 0] * f + Ai[2, 1] * tx + Ai[2, 2] * ty + Ai[2, 3] * tz,
            Ai[3, 0] * f + Ai[3, 1] * tx + Ai[3, 2] * ty + Ai[3, 3] * tz)


@jitable
def from_motors(A: np.ndarray, T: V4) -> tuple[float, float, float, float]:
    """The wrench (f, tau_x, tau_y, tau_z) = A T (each row summed in motor order)."""
    return (A[0, 0] * T[0] + A[0, 1] * T[1] + A[0, 2] * T[2] + A[0, 3] * T[3],
            A[1, 0] * T[0] + A[1, 1] * T[1] + A[1, 2] * T[2] + A[1, 3] * T[3],
            A[2, 0] * T[0] + A[2, 1] * T[1] + A[2, 2] * T[2] + A[2, 3] * T[3],
            A[3, 0] * T[0] + A[3, 1] * T[1] + A[3, 2] * T[2] + A[3, 3] * T[3])


@jitable
def in_limits(Ai: np.ndarray, lo: float, hi: float, tol: float, f: float, tx: float,
              ty: float, tz: float) -> bool:
    """Every motor thrust of A^-1 [f, tau] within [lo - tol, hi + tol]."""
    T = to_motors(Ai, f, tx, ty, tz)
    for i in range(4):
        if not (T[i] >= lo - tol and T[i] <= hi + tol):
            return False
    return True


@jitable
def _gain(Ai: np.ndarray, col: int, T: V4, lo: float, hi: float) -> float:
    """PX4 computeDesaturationGain along column ``col`` of A^-1: k_min + k_max."""
    k_min = 0.0
    k_max = 0.0
    for i in range(4):
        di = Ai[i, col]
        if abs(di) < 1e-12:
            continue
        ti = T[i]
        if ti < lo:
            k = (lo - ti) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
        if ti > hi:
            k = (hi - ti) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


@jitable
def _along(Ai: np.ndarray, col: int, T: V4, k: float) -> V4:
    return (T[0] + k * Ai[0, col], T[1] + k * Ai[1, col], T[2] + k * Ai[2, col],
            T[3] + k * Ai[3, col])


@jitable
def _desat(Ai: np.ndarray, col: int, T: V4, lo: float, hi: float, reduce_only: bool) -> V4:
    """PX4 desaturateActuators along column ``col``: by the gain, then by half the new gain;
    ``reduce_only``: along the collective only downwards."""
    k = _gain(Ai, col, T, lo, hi)
    if reduce_only and k > 0.0:
        return T
    T = _along(Ai, col, T, k)
    k = 0.5 * _gain(Ai, col, T, lo, hi)
    return _along(Ai, col, T, k)


@jitable
def _mix_yaw(Ai: np.ndarray, T: V4, tz: float, lo: float, hi: float) -> V4:
    """PX4 mixYaw: add yaw, desaturate with yaw against a ceiling raised by 15 % of the range,
    then reduce the collective only."""
    T = _along(Ai, 3, T, tz)
    T = _desat(Ai, 3, T, lo, hi + 0.15 * (hi - lo), False)
    return _desat(Ai, 0, T, lo, hi, True)


AIRMODE_ROLL_PITCH, AIRMODE_RPY, AIRMODE_DISABLED = 0, 1, 2


@jitable
def saturated_motors(Ai: np.ndarray, lo: float, hi: float, airmode: int, f: float, tx: float,
                     ty: float, tz: float) -> V4:
    """Motor thrusts [N] after PX4's sequential desaturation (always within [lo, hi])."""
    if airmode == AIRMODE_RPY:
        T = (f * Ai[0, 0] + tx * Ai[0, 1] + ty * Ai[0, 2] + tz * Ai[0, 3],
             f * Ai[1, 0] + tx * Ai[1, 1] + ty * Ai[1, 2] + tz * Ai[1, 3],
             f * Ai[2, 0] + tx * Ai[2, 1] + ty * Ai[2, 2] + tz * Ai[2, 3],
             f * Ai[3, 0] + tx * Ai[3, 1] + ty * Ai[3, 2] + tz * Ai[3, 3])
        T = _desat(Ai, 0, T, lo, hi, False)
        T = _desat(Ai, 3, T, lo, hi, False)
    else:
        T = (f * Ai[0, 0] + tx * Ai[0, 1] + ty * Ai[0, 2],
             f * Ai[1, 0] + tx * Ai[1, 1] + ty * Ai[1, 2],
             f * Ai[2, 0] + tx * Ai[2, 1] + ty * Ai[2, 2],
             f * Ai[3, 0] + tx * Ai[3, 1] + ty * Ai[3, 2])
        if airmode == AIRMODE_DISABLED:
            T = _desat(Ai, 0, T, lo, hi, True)
            T = _desat(Ai, 1, T, lo, hi, False)
            T = _desat(Ai, 2, T, lo, hi, False)
        else:
            T = _desat(Ai, 0, T, lo, hi, False)
        T = _mix_yaw(Ai, T, tz, lo, hi)
    return (min(max(T[0], lo), hi), min(max(T[1], lo), hi), min(max(T[2], lo), hi),
            min(max(T[3], lo), hi))  # PX4 clipActuatorSetpoint


@jitable
def saturate(A: np.ndarray, Ai: np.ndarray, lo: float, hi: float, airmode: int, f: float,
             tx: float, ty: float, tz: float) -> tuple[float, float, float, float, bool]:
    """(f, tau_x, tau_y, tau_z applied, saturated): unchanged inside the attainable set, else
    the wrench of :func:`saturated_motors`."""
    if in_limits(Ai, lo, hi, 0.0, f, tx, ty, tz):
        return f, tx, ty, tz, False
    w = from_motors(A, saturated_motors(Ai, lo, hi, airmode, f, tx, ty, tz))
    return w[0], w[1], w[2], w[3], True


@jitable
def lag_coeffs(h: float, tau_m: float) -> tuple[float, float]:
    """(e^{-h/tau_m}, mean-over-the-step factor (1 - e^{-x})/x) of the first-order lag."""
    x = h / tau_m
    return math.exp(-x), -math.expm1(-x) / x


@jitable
def lag_step(T: np.ndarray, sp: V4, e: float, c: float) -> V4:
    """One lag step towards the setpoints sp held: returns the mean thrust over the step and
    advances T in place: T(t + h) = sp + (T - sp) e, mean = sp + (T - sp) c."""
    d0, d1, d2, d3 = T[0] - sp[0], T[1] - sp[1], T[2] - sp[2], T[3] - sp[3]
    T[0], T[1], T[2], T[3] = sp[0] + d0 * e, sp[1] + d1 * e, sp[2] + d2 * e, sp[3] + d3 * e
    return (sp[0] + d0 * c, sp[1] + d1 * c, sp[2] + d2 * c, sp[3] + d3 * c)


@jit
def lag_steps(T: np.ndarray, sp: np.ndarray, h: float, n: int, tau_m: float,
              means: np.ndarray) -> None:
    """n lag steps of h > 0; the mean thrust of each into means (n, 4)."""
    e, c = lag_coeffs(h, tau_m)
    s = (sp[0], sp[1], sp[2], sp[3])
    for j in range(n):
        m = lag_step(T, s, e, c)
        means[j, 0], means[j, 1], means[j, 2], means[j, 3] = m[0], m[1], m[2], m[3]


@jitable
def motors_run(Y: np.ndarray, t: float, n: int, h: float, T: np.ndarray, sp: V4,
               tau_m: float, A: np.ndarray, C: np.ndarray, kt: np.ndarray, kD: np.ndarray,
               tab: np.ndarray, harm: np.ndarray, fan: np.ndarray, row0: int) -> float:
    """n RK4 steps of h from t, each with the wrench of the lagging motors' mean thrust over
    it (towards sp held); T advanced in place; returns the time reached."""
    e, c = lag_coeffs(h, tau_m)
    for j in range(n):
        w = from_motors(A, lag_step(T, sp, e, c))
        rk4_step(Y, t, h, w[0], w[1], w[2], w[3], C, kt, kD, tab, harm, fan, row0 + 2 * j)
        if C[C_GROUND] != 0.0:
            ground_contact(Y, C[C_GROUND_Z])
        t = t + h
    return t


# -- the entries from Python (few compiled functions, one signature each) -------------------
@jit
def plant_advance(motors: bool, Y: np.ndarray, t: float, n: int, h: float, f: float,
                  tx: float, ty: float, tz: float, T: np.ndarray, sp: np.ndarray, tau_m: float,
                  A: np.ndarray, C: np.ndarray, kt: np.ndarray, kD: np.ndarray,
                  tab: np.ndarray, harm: np.ndarray, fan: np.ndarray) -> float:
    """:func:`motors_run` (``motors``: the lag towards sp, T advanced) or :func:`rk4_run`
    (the wrench f, tau held) from Python; returns the time reached."""
    if motors:
        return motors_run(Y, t, n, h, T, (sp[0], sp[1], sp[2], sp[3]), tau_m, A, C, kt, kD,
                          tab, harm, fan, 0)
    return rk4_run(Y, t, n, h, f, tx, ty, tz, C, kt, kD, tab, harm, fan, 0)


Q_DERIV, Q_ACCEL, Q_DIST = 0, 1, 2


@jit
def plant_query(op: int, Y: np.ndarray, t: float, f: float, tx: float, ty: float, tz: float,
                C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray,
                harm: np.ndarray, fan: np.ndarray) -> Y13:
    """From Python, at (t, Y) (a table's disturbance: its row 0): Q_DERIV :func:`deriv`;
    Q_ACCEL :func:`accel` (dv/dt, specific force: the first 6); Q_DIST the disturbance (the
    first 6)."""
    y = _y13(Y)
    if op == Q_DERIV:
        return deriv(y, f, tx, ty, tz, dist_value(kt, kD, tab, harm, fan, 0, t, y), C)
    if op == Q_ACCEL:
        a, s = accel(Y, t, f, C, kt, kD, tab, harm, fan)
        return (a[0], a[1], a[2], s[0], s[1], s[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    d = dist_value(kt, kD, tab, harm, fan, 0, t, y)
    return (d[0], d[1], d[2], d[3], d[4], d[5], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


M_SATURATE, M_SATURATED_MOTORS, M_TO_MOTORS, M_IN_LIMITS = 0, 1, 2, 3


@jit
def mixer_call(op: int, A: np.ndarray, Ai: np.ndarray, lo: float, hi: float, airmode: int,
               tol: float, f: float, tx: float, ty: float, tz: float
               ) -> tuple[float, float, float, float, bool]:
    """The mixer from Python: M_SATURATE :func:`saturate` (the wrench, saturated);
    M_SATURATED_MOTORS :func:`saturated_motors`, M_TO_MOTORS :func:`to_motors` (the four
    thrusts); M_IN_LIMITS :func:`in_limits` (the flag)."""
    if op == M_SATURATE:
        return saturate(A, Ai, lo, hi, airmode, f, tx, ty, tz)
    if op == M_IN_LIMITS:
        return 0.0, 0.0, 0.0, 0.0, in_limits(Ai, lo, hi, tol, f, tx, ty, tz)
    T = (saturated_motors(Ai, lo, hi, airmode, f, tx, ty, tz) if op == M_SATURATED_MOTORS
         else to_motors(Ai, f, tx, ty, tz))
    return T[0], T[1], T[2], T[3], False



@jit
def ground_contact_py(Y: np.ndarray, ground_z: float) -> None:
    """:func:`ground_contact` (Python callers)."""
    ground_contact(Y, ground_z)
