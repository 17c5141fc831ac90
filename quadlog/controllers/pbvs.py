"""Saturated PBVS outer loop: tracking error (21), intermediary command U (23), thrust (24).

    e_p = s - s_d                                                              (21)
    U   = -b1 tanh(kp e_p + kv e_v) - b2 tanh(kv e_v) - eta_hat - g e3         (23)
    f   = -m U_c^T (R e3)                                                      (24)

tanh is elementwise. Frames: world z down, so hovering needs U = -g e3 and f = m g.
(24) is applied to the command after the safety layer, U_c (ERRATA order, step 3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, float, float]


def position_error(s: Sequence[float], s_d: Sequence[float]) -> Vec:
    """(21): e_p = s - s_d [m]."""
    return (s[0] - s_d[0], s[1] - s_d[1], s[2] - s_d[2])


def nominal_U(e_p: Sequence[float], e_v: Sequence[float], eta_hat: Sequence[float],
              b1: float, b2: float, kp: float, kv: float, g: float) -> Vec:
    """(23): nominal intermediary command U [m/s^2] from e_p [m], e_v [m/s], eta_hat [m/s^2]."""
    th = math.tanh
    v0, v1, v2 = kv * e_v[0], kv * e_v[1], kv * e_v[2]
    return (-b1 * th(kp * e_p[0] + v0) - b2 * th(v0) - eta_hat[0],
            -b1 * th(kp * e_p[1] + v1) - b2 * th(v1) - eta_hat[1],
            -b1 * th(kp * e_p[2] + v2) - b2 * th(v2) - eta_hat[2] - g)


def thrust(U_c: Sequence[float], R: Sequence[float], m: float) -> float:
    """(24): f = -m U_c . (R e3) [N]; R row-major 9 floats (body -> world), R e3 = 3rd column."""
    return -m * (U_c[0] * R[2] + U_c[1] * R[5] + U_c[2] * R[8])
