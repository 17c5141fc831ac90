"""Collision-avoidance CBF-QP (40)-(43): barrier, constraint, closed form and OSQP.

    h(s) = (e3^T s)^2 - gamma^2                                                  (40)
    H    = dh/dt + k1 h,   require dH/dt >= -k2 H                                (41)-(42)
    min_{U_c} ||U_c - U||^2   s.t.   A U_c <= B                                  (43)
    A = -2 (e3^T s) e3^T
    B = (k1 k2 - 1)(e3^T s)^2 + 2 (e3^T e_v)^2 - M_b^2 - k1 k2 gamma^2
        + 2 (k1 + k2)(e3^T s)(e3^T e_v) + 2 (e3^T s) e3^T (g e3 + eta_hat)

(The -(e3^T s)^2 - M_b^2 terms come from Young's inequality on the unknown observer error,
2 |s_z| M_b <= s_z^2 + M_b^2, so the constraint holds for every eta_f within the M_b bound.)

A has a single non-zero entry, a_z = -2 s_z, so (43) is a projection onto a half-space and has
the closed form (ERRATA (43))

    U_c = U - max(0, A U - B) A^T / (A A^T).

``OsqpCbfSolver`` solves the same QP with OSQP, set up once and updated and warm-started every
step; the two agree to 1e-6 (tests). When s_z = 0 the constraint degenerates to 0 <= B: U is
returned unchanged and the status says "infeasible" if B < 0 (the vehicle is then already at the
target's altitude, deep inside the unsafe set; no input can help this step).

``cbf_active`` is true when the nominal U violates the constraint (A U > B) and was changed.
``qp_slack`` = B - A U_c (>= 0 when the constraint holds; 0 when active).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Vec = tuple[float, float, float]

#: below this |a_z| = 2|s_z| [m] the constraint is treated as degenerate (s_z ~ 0)
A_EPS = 1e-12
#: the safety layer's status codes (trace column qp_status holds the text)
SOLVED, INFEASIBLE, APF, OFF = 0, 1, 2, 3
STATUS_TEXT = ("solved", "infeasible", "apf", "off")


def barrier_h(s: Sequence[float], gamma: float) -> float:
    """(40): h(s) = (e3^T s)^2 - gamma^2 [m^2]; >= 0 is safe."""
    return s[2] * s[2] - gamma * gamma


def cbf_constraint(s: Sequence[float], e_v: Sequence[float], eta_hat: Sequence[float],
                   M_b: float, k1: float, k2: float, gamma: float, g: float
                   ) -> tuple[float, float]:
    """(43): the constraint A U_c <= B as (a_z, B) with A = [0, 0, a_z]; B in [m^2/s^2]."""
    sz, vz = s[2], e_v[2]
    kk = k1 * k2
    B = ((kk - 1.0) * sz * sz + 2.0 * vz * vz - M_b * M_b - kk * gamma * gamma
         + 2.0 * (k1 + k2) * sz * vz + 2.0 * sz * (g + eta_hat[2]))
    return -2.0 * sz, B


def solve_closed_form(U: Sequence[float], a_z: float, B: float
                      ) -> tuple[Vec, bool, float, int]:
    """(43) in closed form. Returns (U_c [m/s^2], active, slack B - A U_c, status code:
    SOLVED or INFEASIBLE, text in STATUS_TEXT)."""
    viol = a_z * U[2] - B
    if viol <= 0.0:
        return (U[0], U[1], U[2]), False, -viol, SOLVED
    if abs(a_z) < A_EPS:  # 0 <= B with B < 0: no U_c satisfies it
        return (U[0], U[1], U[2]), False, -viol, INFEASIBLE
    # U_c = U - viol A^T / (A A^T); only the z component moves. Writing it as B / a_z makes the
    # constraint hold with zero slack up to one rounding.
    return (U[0], U[1], B / a_z), True, 0.0, SOLVED


class OsqpCbfSolver:
    """(43) with OSQP, set up once (P = I, one constraint row with a fixed sparsity pattern) and
    updated (q = -U, A's non-zero = a_z, u = B) and warm-started each step.

    Tolerances are tight (1e-10) so that the answer agrees with the closed form to 1e-6;
    polishing is off (it prints to stdout from C and is not needed at these tolerances).
    """

    def __init__(self, eps: float = 1e-10, max_iter: int = 4000) -> None:
        import osqp  # imported here: only this solver needs it
        import scipy.sparse as sp

        P = sp.csc_matrix(np.eye(3))
        # 1x3 matrix with one stored entry at column 2 (z); explicit data keeps the pattern
        # even when a_z is updated to 0.
        A = sp.csc_matrix((np.array([1.0]), np.array([0]), np.array([0, 0, 0, 1])), shape=(1, 3))
        self._solver = osqp.OSQP()
        self._solver.setup(P, np.zeros(3), A, np.array([-np.inf]), np.array([1e30]),
                           verbose=False, eps_abs=eps, eps_rel=eps, polishing=False,
                           warm_starting=True, max_iter=max_iter)
        self._q = np.zeros(3)
        self._Ax = np.zeros(1)
        self._u = np.zeros(1)

    def solve(self, U: Sequence[float], a_z: float, B: float
              ) -> tuple[Vec, bool, float, str, int]:
        """Returns (U_c, active, slack B - A U_c, status, iterations)."""
        q = self._q
        q[0], q[1], q[2] = -U[0], -U[1], -U[2]
        self._Ax[0] = a_z
        self._u[0] = B
        self._solver.update(q=q, Ax=self._Ax, u=self._u)
        # infeasible/unsolved results are handled below from res.info.status, not as exceptions
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        it = int(res.info.iter)
        x = res.x
        if status == "primal infeasible":
            status = "infeasible"          # same word as the closed form
        if status not in ("solved", "solved inaccurate") or x is None \
                or not np.all(np.isfinite(x)):
            # no usable solution (x then holds OSQP's sentinel values): pass U through
            return (U[0], U[1], U[2]), False, B - a_z * U[2], status, it
        U_c = (float(x[0]), float(x[1]), float(x[2]))
        active = a_z * U[2] - B > 0.0 and abs(a_z) >= A_EPS
        return U_c, active, B - a_z * U_c[2], status, it
