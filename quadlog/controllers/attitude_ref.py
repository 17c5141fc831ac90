"""Desired attitude (25) and desired rates (26)-(27).

    r3d = -U_c / ||U_c||,  r2d = (r3d x Psi) / ||r3d x Psi||,  r1d = r2d x r3d      (25)
    Psi = [cos psi_d, sin psi_d, 0]^T,  R_d = [r1d r2d r3d] (columns)
    Omega_d^  = R_d^T dR_d/dt                                                     (26)
    dOmega_d^ = (Omega_d^)^T R_d^T dR_d/dt + R_d^T d2R_d/dt2                      (27)

(25) is built from U_c, the command after the safety layer (ERRATA order, step 3).
r1d is the projection of Psi onto the plane normal to r3d, so the body x axis points along the
desired heading.

Guard (ERRATA (25)): when ||r3d x Psi|| < ``tol`` (Psi nearly parallel to the thrust axis, i.e. a
~90 deg tilt towards the heading) r2d is ill-defined. We then keep the PREVIOUS r1d projected onto
the plane normal to the new r3d (continuous in time, no yaw jump); with no previous R_d (the
first step), or if that projection degenerates too, we use Psi_perp = [-sin psi_d, cos psi_d, 0]
as the second axis, which is orthogonal to Psi and so well conditioned exactly when Psi is not.
When ||U_c|| is ~0 (r3d undefined) the previous R_d is kept. Both cases set ``psi_guard``.

(26)-(27): the differentiator's x2 ~ dR_d/dt and x3 ~ d2R_d/dt2 make R_d^T x2 only approximately
skew, so the skew part is taken before vee (ERRATA (26)-(27)).

Matrices are row-major 9-tuples (``M[3*r + c]``), vectors 3-tuples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from quadlog.controllers._f3 import Mat, Vec, mat_mat, mat_T_mat, skew_vee_T_mat

#: ||r3d x Psi|| (the sine of the angle between them) below which the guard engages
PSI_GUARD_TOL = 1e-3
#: ||U_c|| [m/s^2] below which r3d is undefined and the previous R_d is kept
U_EPS = 1e-9


def _from_r1_r3(r1: Vec, r3: Vec) -> Mat | None:
    """R_d from a (not yet orthogonal) first-axis hint and the unit third axis."""
    k = r1[0] * r3[0] + r1[1] * r3[1] + r1[2] * r3[2]
    a0, a1, a2 = r1[0] - k * r3[0], r1[1] - k * r3[1], r1[2] - k * r3[2]
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if n < 1e-6:
        return None
    a0, a1, a2 = a0 / n, a1 / n, a2 / n
    # r2 = r3 x r1 (right-handed: r1 = r2 x r3)
    b0 = r3[1] * a2 - r3[2] * a1
    b1 = r3[2] * a0 - r3[0] * a2
    b2 = r3[0] * a1 - r3[1] * a0
    return (a0, b0, r3[0], a1, b1, r3[1], a2, b2, r3[2])


def desired_attitude(U_c: Sequence[float], psi_d: float, R_d_prev: Sequence[float] | None = None,
                     tol: float = PSI_GUARD_TOL) -> tuple[Mat, bool]:
    """(25): desired attitude R_d (row-major, body -> world) from U_c [m/s^2] and psi_d [rad].

    Returns (R_d, psi_guard). ``R_d_prev`` is the previous step's R_d, used by the guard.
    """
    u0, u1, u2 = U_c[0], U_c[1], U_c[2]
    nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    if nu < U_EPS:
        if R_d_prev is not None:
            return tuple(R_d_prev), True  # type: ignore[return-value]
        u0, u1, u2, nu = 0.0, 0.0, -1.0, 1.0  # hover thrust direction
    r3 = (-u0 / nu, -u1 / nu, -u2 / nu)
    c, s = math.cos(psi_d), math.sin(psi_d)
    # r3 x Psi with Psi = (c, s, 0)
    x0, x1, x2 = -r3[2] * s, r3[2] * c, r3[0] * s - r3[1] * c
    n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if n >= tol:
        b0, b1, b2 = x0 / n, x1 / n, x2 / n          # r2d
        a0 = b1 * r3[2] - b2 * r3[1]                  # r1d = r2d x r3d
        a1 = b2 * r3[0] - b0 * r3[2]
        a2 = b0 * r3[1] - b1 * r3[0]
        return (a0, b0, r3[0], a1, b1, r3[1], a2, b2, r3[2]), False
    Rd = None
    if R_d_prev is not None:
        Rd = _from_r1_r3((R_d_prev[0], R_d_prev[3], R_d_prev[6]), r3)
    if Rd is None:
        # Psi_perp = (-s, c, 0) is the desired second axis; r1 = Psi_perp x r3
        p = (-s, c, 0.0)
        r1 = (p[1] * r3[2] - p[2] * r3[1], p[2] * r3[0] - p[0] * r3[2], p[0] * r3[1] - p[1] * r3[0])
        Rd = _from_r1_r3(r1, r3)
        assert Rd is not None  # Psi_perp is orthogonal to Psi, which is ~parallel to r3
    return Rd, True


def desired_rates(R_d: Sequence[float], x2: Sequence[float], x3: Sequence[float]
                  ) -> tuple[Vec, Vec]:
    """(26)-(27): Omega_d [rad/s] and dOmega_d [rad/s^2] (body) from R_d and the
    differentiator's x2 ~ dR_d/dt, x3 ~ d2R_d/dt2 (row-major 9-tuples); skew parts before vee."""
    W = mat_T_mat(R_d, x2)          # R_d^T dR_d/dt, ~skew
    o0 = 0.5 * (W[7] - W[5])
    o1 = 0.5 * (W[2] - W[6])
    o2 = 0.5 * (W[3] - W[1])
    # (27): M = (Omega_d^)^T W + R_d^T x3; (Omega_d^)^T = -Omega_d^ ; skew part of M, then vee.
    # (Omega_d^ W)[r][c] = sum_k O[r][k] W[k][c], with O = hat(Omega_d)
    O = (0.0, -o2, o1, o2, 0.0, -o0, -o1, o0, 0.0)
    OW = mat_mat(O, W)
    v = skew_vee_T_mat(R_d, x3)
    d0 = 0.5 * (-(OW[7] - OW[5])) + v[0]
    d1 = 0.5 * (-(OW[2] - OW[6])) + v[1]
    d2 = 0.5 * (-(OW[3] - OW[1])) + v[2]
    return (o0, o1, o2), (d0, d1, d2)

