"""Plain-float 3-vector / 3x3 helpers for the controller hot path.

Why this exists: one controller step touches ~20 small vectors and matrices; a numpy call on a
3-vector costs ~1 us of overhead, plain float arithmetic ~50 ns. Vectors are 3-tuples of
floats, matrices 9-tuples in row-major order (``M[3*r + c]``). Each helper states the formula.

These mirror :mod:`quadlog.geometry.so3` (the vectorised numpy reference used everywhere else);
``tests/test_controllers_stack.py`` checks that both agree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, float, float]
Mat = tuple[float, float, float, float, float, float, float, float, float]

SMALL_ANGLE = 1e-4  # same switch-over as quadlog.geometry.so3.SMALL_ANGLE
_PI = math.pi


def cross(a: Vec, b: Vec) -> Vec:
    """a x b."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def norm(a: Vec) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def mat_vec(M: Mat, v: Vec) -> Vec:
    """M v."""
    return (M[0] * v[0] + M[1] * v[1] + M[2] * v[2],
            M[3] * v[0] + M[4] * v[1] + M[5] * v[2],
            M[6] * v[0] + M[7] * v[1] + M[8] * v[2])


def mat_T_vec(M: Mat, v: Vec) -> Vec:
    """M^T v."""
    return (M[0] * v[0] + M[3] * v[1] + M[6] * v[2],
            M[1] * v[0] + M[4] * v[1] + M[7] * v[2],
            M[2] * v[0] + M[5] * v[1] + M[8] * v[2])


def mat_T_mat(A: Mat, B: Mat) -> Mat:
    """A^T B."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
            a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
            a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8)


def mat_mat(A: Mat, B: Mat) -> Mat:
    """A B."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def skew_vee_T_mat(A: Sequence[float], B: Sequence[float]) -> Vec:
    """vee(skew(A^T B)) = vee((A^T B - B^T A)/2) without forming the product's diagonal.

    Takes any 9-sequence: the stack keeps R_d and the differentiator's x3 as float tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    # (A^T B)[r][c] = sum_k A[k][r] B[k][c]
    m21 = a2 * b1 + a5 * b4 + a8 * b7
    m12 = a1 * b2 + a4 * b5 + a7 * b8
    m02 = a0 * b2 + a3 * b5 + a6 * b8
    m20 = a2 * b0 + a5 * b3 + a8 * b6
    m10 = a1 * b0 + a4 * b3 + a7 * b6
    m01 = a0 * b1 + a3 * b4 + a6 * b7
    return (0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01))


def log_so3(R: Mat) -> Vec:
    """Principal logarithm (1) as a rotation vector, |result| in [0, pi].

    Same branches as :func:`quadlog.geometry.so3.log_so3`: series near 0, atan2 for the angle,
    and the symmetric part for the axis near pi (where R - R^T vanishes).
    """
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
    c = 0.5 * (r0 + r4 + r8 - 1.0)
    if c > 1.0:
        c = 1.0
    elif c < -1.0:
        c = -1.0
    w0, w1, w2 = r7 - r5, r2 - r6, r3 - r1  # 2 sin(theta) * axis
    nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    theta = math.atan2(0.5 * nw, c)
    if theta < SMALL_ANGLE:
        k = 0.5 + theta * theta / 12.0
        return (k * w0, k * w1, k * w2)
    if theta < _PI - 1e-2:
        k = theta / nw
        return (k * w0, k * w1, k * w2)
    # near pi: B = (R + R^T)/2 - cos(theta) I = (1 - cos theta) a a^T
    b00, b11, b22 = r0 - c, r4 - c, r8 - c
    if b00 >= b11 and b00 >= b22:
        a = (b00, 0.5 * (r1 + r3), 0.5 * (r2 + r6))
    elif b11 >= b22:
        a = (0.5 * (r3 + r1), b11, 0.5 * (r5 + r7))
    else:
        a = (0.5 * (r6 + r2), 0.5 * (r7 + r5), b22)
    na = norm(a)
    if w0 * a[0] + w1 * a[1] + w2 * a[2] < 0.0:
        na = -na
    k = theta / na
    return (k * a[0], k * a[1], k * a[2])


def C_times(e: Vec, v: Vec) -> Vec:
    """C(e) v with the paper's C(e_R) (after (32)), the inverse right Jacobian of SO(3):

    C(e) v = v + (e x v)/2 + (1 - (|e|/2) cot(|e|/2)) / |e|^2 * e x (e x v),

    series coefficient 1/12 + |e|^2/720 below SMALL_ANGLE (ERRATA (31)).
    """
    th2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    if th2 < SMALL_ANGLE * SMALL_ANGLE:
        k = 1.0 / 12.0 + th2 / 720.0
    else:
        th = math.sqrt(th2)
        k = (1.0 - 0.5 * th / math.tan(0.5 * th)) / th2
    e0, e1, e2 = e
    v0, v1, v2 = v
    c0 = e1 * v2 - e2 * v1                   # e x v
    c1 = e2 * v0 - e0 * v2
    c2 = e0 * v1 - e1 * v0
    return (v0 + 0.5 * c0 + k * (e1 * c2 - e2 * c1),   # + k e x (e x v)
            v1 + 0.5 * c1 + k * (e2 * c0 - e0 * c2),
            v2 + 0.5 * c2 + k * (e0 * c1 - e1 * c0))
