"""Geometric RISE attitude law (29)-(36).

    R_e     = R^T R_d
    e_R     = Log(R_e)^vee                                                      (29)
    e_Omega = R_e Omega_d - Omega                                               (30)
    de_R/dt = C(e_R) R_e^T e_Omega   (exact; (31) prints C(e_R) e_Omega)        (31)
    ebar    = e_Omega + kr1 e_R                                                 (33)
    D       = -Omega^ R_e Omega_d + R_e dOmega_d                                (32)
    tau     = (kr3 + kr2) ebar + Omega x J Omega + J (D + kr1 C(e_R) e_Omega) + V_T   (35)
    dV_T/dt = kr3 kr2 ebar + rise_sign * beta sign(ebar)                        (36)

Deviations (see docs/equations.md):
- (31): C(e_R) is the inverse right Jacobian, and the exact derivative carries R_e^T; the law
  (35) keeps the printed C(e_R) e_Omega (ERRATA (31)). At e_R = 0 both agree.
- (36): with tau from (35), J d(ebar)/dt = -(kr3 + kr2) ebar - V_T - d_tau, so V_T must tend to
  -d_tau: the sign term must have the same sign as the integral term. ``rise_sign = +1``
  (default, ERRATA) does that; ``-1`` reproduces the printed "- beta sign(ebar)".
- sign(0) = 0 (Filippov solution's value on the switching surface is immaterial for Euler).
- V_T is integrated with ebar held over the step, so forward Euler is also the exact ZOH update.

Vectors are 3-tuples, matrices row-major 9-tuples; J is a row-major 9-tuple [kg m^2].
"""

from __future__ import annotations

from collections.abc import Sequence

from quadlog.controllers._f3 import C_times, Mat, Vec, log_so3, mat_T_mat, mat_vec


def attitude_errors(R: Sequence[float], R_d: Sequence[float], Omega: Sequence[float],
                    Omega_d: Sequence[float]) -> tuple[Mat, Vec, Vec]:
    """(29)-(30): (R_e, e_R [rad], e_Omega [rad/s]) for body->world R, R_d and body rates."""
    R_e = mat_T_mat(R, R_d)
    e_R = log_so3(R_e)
    w = mat_vec(R_e, Omega_d)
    e_O = (w[0] - Omega[0], w[1] - Omega[1], w[2] - Omega[2])
    return R_e, e_R, e_O


def rise_torque(R_e: Sequence[float], e_R: Sequence[float], e_Omega: Sequence[float],
                Omega: Sequence[float], Omega_d: Sequence[float], dOmega_d: Sequence[float],
                V_T: Sequence[float], J: Sequence[float], kr1: float, kr2: float, kr3: float
                ) -> tuple[Vec, Vec]:
    """(32)-(35): returns (tau [N m, body FRD], ebar [rad/s])."""
    eb = (e_Omega[0] + kr1 * e_R[0], e_Omega[1] + kr1 * e_R[1], e_Omega[2] + kr1 * e_R[2])
    # D = -Omega x (R_e Omega_d) + R_e dOmega_d                                    (32)
    w = mat_vec(R_e, Omega_d)
    a = mat_vec(R_e, dOmega_d)
    o0, o1, o2 = Omega[0], Omega[1], Omega[2]
    D0 = a[0] - (o1 * w[2] - o2 * w[1])
    D1 = a[1] - (o2 * w[0] - o0 * w[2])
    D2 = a[2] - (o0 * w[1] - o1 * w[0])
    c = C_times(e_R, e_Omega)
    q0, q1, q2 = D0 + kr1 * c[0], D1 + kr1 * c[1], D2 + kr1 * c[2]
    # J q and Omega x J Omega
    Jq0 = J[0] * q0 + J[1] * q1 + J[2] * q2
    Jq1 = J[3] * q0 + J[4] * q1 + J[5] * q2
    Jq2 = J[6] * q0 + J[7] * q1 + J[8] * q2
    h0 = J[0] * o0 + J[1] * o1 + J[2] * o2
    h1 = J[3] * o0 + J[4] * o1 + J[5] * o2
    h2 = J[6] * o0 + J[7] * o1 + J[8] * o2
    k = kr3 + kr2
    tau = (k * eb[0] + (o1 * h2 - o2 * h1) + Jq0 + V_T[0],
           k * eb[1] + (o2 * h0 - o0 * h2) + Jq1 + V_T[1],
           k * eb[2] + (o0 * h1 - o1 * h0) + Jq2 + V_T[2])
    return tau, eb


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def V_T_dot(ebar: Sequence[float], kr2: float, kr3: float, beta: float, rise_sign: int = 1
            ) -> Vec:
    """(36) with the ERRATA sign: dV_T/dt [N m/s]."""
    k = kr3 * kr2
    sb = rise_sign * beta
    return (k * ebar[0] + sb * _sgn(ebar[0]), k * ebar[1] + sb * _sgn(ebar[1]),
            k * ebar[2] + sb * _sgn(ebar[2]))


def V_T_step(V_T: Sequence[float], ebar: Sequence[float], kr2: float, kr3: float, beta: float,
             rise_sign: int, dt: float) -> Vec:
    """Forward-Euler (= exact with ebar held) update of V_T over dt [s]."""
    d = V_T_dot(ebar, kr2, kr3, beta, rise_sign)
    return (V_T[0] + dt * d[0], V_T[1] + dt * d[1], V_T[2] + dt * d[2])
