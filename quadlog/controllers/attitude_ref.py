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

from quadlog.controllers._f3 import Mat, Vec, skew_vee_T_mat

#: ||r3d x Psi|| (the sine of the angle between them) below which the guard engages
PSI_GUARD_TOL = 1e-3
#: ||U_c|| [m/s^2] below which r3d is undefined and the previous R_d is kept
U_EPS = 1e-9
_I9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _from_r1_r3(r1: Vec, r3: Vec) -> tuple[bool, Mat]:
    """(ok, R_d) from a (not yet orthogonal) first-axis hint and the unit third axis; ok is
    False when the hint is (nearly) parallel to r3."""
    k = r1[0] * r3[0] + r1[1] * r3[1] + r1[2] * r3[2]
    a0, a1, a2 = r1[0] - k * r3[0], r1[1] - k * r3[1], r1[2] - k * r3[2]
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if n < 1e-6:
        return False, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    a0, a1, a2 = a0 / n, a1 / n, a2 / n
    # r2 = r3 x r1 (right-handed: r1 = r2 x r3)
    b0 = r3[1] * a2 - r3[2] * a1
    b1 = r3[2] * a0 - r3[0] * a2
    b2 = r3[0] * a1 - r3[1] * a0
    return True, (a0, b0, r3[0], a1, b1, r3[1], a2, b2, r3[2])


def desired_attitude9(U_c: Vec, psi_d: float, R_d_prev: Mat, has_prev: bool, tol: float
                      ) -> tuple[Mat, bool]:
    """(25) with the guard: (R_d row-major, psi_guard); ``R_d_prev`` (the previous step's
    R_d) is used only when ``has_prev``. The one implementation (compiled in the stack's step);
    :func:`desired_attitude` is its Python face."""
    u0, u1, u2 = U_c[0], U_c[1], U_c[2]
    nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    if nu < U_EPS:
        if has_prev:
            p0, p1, p2, p3, p4, p5, p6, p7, p8 = R_d_prev
            return (p0, p1, p2, p3, p4, p5, p6, p7, p8), True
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
    ok = False
    Rd = R_d_prev
    if has_prev:
        ok, Rd = _from_r1_r3((R_d_prev[0], R_d_prev[3], R_d_prev[6]), r3)
    if not ok:
        # Psi_perp = (-s, c, 0) is the desired second axis; r1 = Psi_perp x r3
        p = (-s, c, 0.0)
        r1 = (p[1] * r3[2] - p[2] * r3[1], p[2] * r3[0] - p[0] * r3[2], p[0] * r3[1] - p[1] * r3[0])
        ok, Rd = _from_r1_r3(r1, r3)
        # ok: Psi_perp is orthogonal to Psi, which is ~parallel to r3
    return Rd, True


def desired_attitude(U_c: Sequence[float], psi_d: float, R_d_prev: Sequence[float] | None = None,
                     tol: float = PSI_GUARD_TOL) -> tuple[Mat, bool]:
    """(25): desired attitude R_d (row-major, body -> world) from U_c [m/s^2] and psi_d [rad].

    Returns (R_d, psi_guard). ``R_d_prev`` is the previous step's R_d, used by the guard.
    """
    prev = _I9 if R_d_prev is None else tuple(float(x) for x in R_d_prev)
    return desired_attitude9((float(U_c[0]), float(U_c[1]), float(U_c[2])), psi_d,
                             prev, R_d_prev is not None, tol)  # type: ignore[arg-type]


def desired_rates(R_d: Sequence[float], x2: Sequence[float], x3: Sequence[float]
                  ) -> tuple[Vec, Vec]:
    """(26)-(27): Omega_d [rad/s] and dOmega_d [rad/s^2] (body) from R_d and the
    differentiator's x2 ~ dR_d/dt, x3 ~ d2R_d/dt2 (row-major 9-tuples); skew parts before vee."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R_d
    p0, p1, p2, p3, p4, p5, p6, p7, p8 = x2
    # W = R_d^T x2 (~ Omega_d^)
    w00 = r0 * p0 + r3 * p3 + r6 * p6
    w01 = r0 * p1 + r3 * p4 + r6 * p7
    w02 = r0 * p2 + r3 * p5 + r6 * p8
    w10 = r1 * p0 + r4 * p3 + r7 * p6
    w11 = r1 * p1 + r4 * p4 + r7 * p7
    w12 = r1 * p2 + r4 * p5 + r7 * p8
    w20 = r2 * p0 + r5 * p3 + r8 * p6
    w21 = r2 * p1 + r5 * p4 + r8 * p7
    w22 = r2 * p2 + r5 * p5 + r8 * p8
    # (26): Omega_d = vee(skew(W))
    o0 = 0.5 * (w21 - w12)
    o1 = 0.5 * (w02 - w20)
    o2 = 0.5 * (w10 - w01)
    # (27): M = (Omega_d^)^T W + R_d^T x3 = -Omega_d^ W + R_d^T x3; dOmega_d = vee(skew(M)).
    # Off-diagonal entries of N = Omega_d^ W (rows of Omega_d^: (0,-o2,o1), (o2,0,-o0), (-o1,o0,0))
    n21 = -o1 * w01 + o0 * w11
    n12 = o2 * w02 - o0 * w22
    n02 = -o2 * w12 + o1 * w22
    n20 = -o1 * w00 + o0 * w10
    n10 = o2 * w00 - o0 * w20
    n01 = -o2 * w11 + o1 * w21
    v = skew_vee_T_mat(R_d, x3)
    return (o0, o1, o2), (v[0] - 0.5 * (n21 - n12), v[1] - 0.5 * (n02 - n20),
                          v[2] - 0.5 * (n10 - n01))
