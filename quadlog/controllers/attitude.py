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

from quadlog.controllers._f3 import C_times, Vec, log_so3


def rise_control(R: Sequence[float], R_d: Sequence[float], Omega: Sequence[float],
                 Omega_d: Sequence[float], dOmega_d: Sequence[float], V_T: Sequence[float],
                 J: Sequence[float], kr1: float, kr2: float, kr3: float
                 ) -> tuple[Vec, Vec, Vec, Vec]:
    """(29)-(35) for body->world R, R_d (row-major 9-tuples), body rates Omega, Omega_d
    [rad/s], dOmega_d [rad/s^2], the RISE integral V_T [N m] and inertia J (row-major).

    Returns (tau [N m, body FRD], e_R [rad], e_Omega [rad/s], ebar [rad/s]).
    """
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = R
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = R_d
    # R_e = R^T R_d
    E = (a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
         a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
         a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8)
    e_R = log_so3(E)                                                            # (29)
    d0, d1, d2 = Omega_d
    w0 = E[0] * d0 + E[1] * d1 + E[2] * d2                                      # R_e Omega_d
    w1 = E[3] * d0 + E[4] * d1 + E[5] * d2
    w2 = E[6] * d0 + E[7] * d1 + E[8] * d2
    o0, o1, o2 = Omega
    e_O = (w0 - o0, w1 - o1, w2 - o2)                                           # (30)
    eb = (e_O[0] + kr1 * e_R[0], e_O[1] + kr1 * e_R[1], e_O[2] + kr1 * e_R[2])  # (33)
    # D = -Omega x (R_e Omega_d) + R_e dOmega_d                                   (32)
    d0, d1, d2 = dOmega_d
    D0 = E[0] * d0 + E[1] * d1 + E[2] * d2 - (o1 * w2 - o2 * w1)
    D1 = E[3] * d0 + E[4] * d1 + E[5] * d2 - (o2 * w0 - o0 * w2)
    D2 = E[6] * d0 + E[7] * d1 + E[8] * d2 - (o0 * w1 - o1 * w0)
    c = C_times(e_R, e_O)                                                       # C(e_R) e_Omega
    q0, q1, q2 = D0 + kr1 * c[0], D1 + kr1 * c[1], D2 + kr1 * c[2]
    j0, j1, j2, j3, j4, j5, j6, j7, j8 = J
    h0 = j0 * o0 + j1 * o1 + j2 * o2                                            # J Omega
    h1 = j3 * o0 + j4 * o1 + j5 * o2
    h2 = j6 * o0 + j7 * o1 + j8 * o2
    k = kr3 + kr2
    tau = (k * eb[0] + (o1 * h2 - o2 * h1) + (j0 * q0 + j1 * q1 + j2 * q2) + V_T[0],  # (35)
           k * eb[1] + (o2 * h0 - o0 * h2) + (j3 * q0 + j4 * q1 + j5 * q2) + V_T[1],
           k * eb[2] + (o0 * h1 - o1 * h0) + (j6 * q0 + j7 * q1 + j8 * q2) + V_T[2])
    return tau, e_R, e_O, eb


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
