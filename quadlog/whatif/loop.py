"""The re-flight's step loop, compiled (quadlog.whatif.reflight states what a step does; this is
its code): the plant to the stamp (with the motors' lag or the wrench held), the divergence
checks, what the controller sees, the stack's step, the actuators, the trace row.

:func:`run` flies steps k0 .. k1 - 1 and returns ``(code, k)``:

* ``DONE`` (k = k1); ``DIVERGED_STATE``, ``DIVERGED_POSITION``, ``DIVERGED_ATTITUDE`` at k;
* ``NEED_ESTIMATE`` (the vision estimator: Python computes s, e_v for step k from the plant
  into X, then resumes with the compiled stack or steps the Python one);
* ``NEED_STACK`` (a stack that is not compiled: the OSQP solver or a stack_factory's; Python
  steps it on ``X``, puts its outputs in O and resumes, which records the row).

A hand-off returns once per step it needs Python, a compiled run never.

Arrays (float64): ``F`` scalar settings (``F_*``), ``Cy`` the carry between steps (``CY_*``),
the per-stamp inputs, the plant's (quadlog.sim.dynamics) and the stack's
(quadlog.controllers.kernel) arrays, the outputs ``ROWS`` (n, NR), ``OUTS`` (n, kernel.NO),
``KS`` (n,) int64 (the stamp index of each row).
"""

from __future__ import annotations

import math

import numpy as np

from quadlog._jit import jit, jitable
from quadlog.controllers import kernel as _k
from quadlog.sim import dynamics as _dyn

DONE, DIVERGED_STATE, DIVERGED_POSITION, DIVERGED_ATTITUDE, NEED_ESTIMATE, NEED_STACK = range(6)
# settings
(F_LAG, F_TAU_M, F_LO, F_HI, F_AIRMODE, F_LIMITS, F_ATT_LIM, F_ATT_FOR, F_POS_LIM, F_SD,
 F_HAS_RE, F_HAS_OE, F_VISION, F_PYSTACK) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 13, 14, 15)
NF = 16
# carry: applied wrench, attitude-divergence start (nan: none), rows kept, the divergence's
# figure (the position error, the attitude's start time), saturation of the last step
CY_F, CY_TAU, CY_ATT_SINCE, CY_NROWS, CY_FIGURE, CY_SAT = 0, 1, 4, 5, 6, 7
NCY = 8
NR = 46  # t_s, reflight._STATE_COLS, saturated (0/1)


@jitable
def _norm3(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


@jitable
def _mul9(a: tuple, b: np.ndarray) -> tuple:
    """Row-major 3x3 product a b (b: 9 floats)."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


@jitable
def _phase_a(k: int, F: np.ndarray, Cy: np.ndarray, t_l: np.ndarray, NSUB: np.ndarray,
             HSUB: np.ndarray, TOFF: np.ndarray, PT: np.ndarray, VT: np.ndarray,
             SE: np.ndarray, VE: np.ndarray, RE: np.ndarray, OE: np.ndarray, Y: np.ndarray,
             C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray,
             harm: np.ndarray, fan: np.ndarray, T: np.ndarray, Tsp: np.ndarray, A: np.ndarray,
             X: np.ndarray, R: np.ndarray) -> int:
    """The plant to stamp k, the state checks, what the controller sees (X; the vision
    estimator's s and e_v are Python's), the row's state part (R)."""
    t = t_l[k]
    n = NSUB[k]
    if n > 0:
        if F[F_LAG] != 0.0:
            _dyn.motors_run(Y, t_l[k - 1], n, HSUB[k], T, (Tsp[0], Tsp[1], Tsp[2], Tsp[3]),
                            F[F_TAU_M], A, C, kt, kD, tab, harm, fan, TOFF[k])
        else:
            _dyn.rk4_run(Y, t_l[k - 1], n, HSUB[k], Cy[CY_F], Cy[CY_TAU], Cy[CY_TAU + 1],
                         Cy[CY_TAU + 2], C, kt, kD, tab, harm, fan, TOFF[k])
    tot = 0.0
    for i in range(13):
        tot += Y[i]
    if not math.isfinite(tot):
        return DIVERGED_STATE
    sx, sy, sz = Y[0] - PT[k, 0], Y[1] - PT[k, 1], Y[2] - PT[k, 2]
    ex, ey, ez = Y[3] - VT[k, 0], Y[4] - VT[k, 1], Y[5] - VT[k, 2]
    ep = _norm3(sx - F[F_SD], sy - F[F_SD + 1], sz - F[F_SD + 2])
    if ep > F[F_POS_LIM]:
        Cy[CY_FIGURE] = ep
        return DIVERGED_POSITION
    R9t = _dyn.quat_R9(Y[6], Y[7], Y[8], Y[9])
    R9 = _mul9(R9t, RE[k]) if F[F_HAS_RE] != 0.0 else R9t
    om = ((Y[10] + OE[k, 0], Y[11] + OE[k, 1], Y[12] + OE[k, 2]) if F[F_HAS_OE] != 0.0
          else (Y[10], Y[11], Y[12]))
    # the row: t, p, v, R (true), Omega true, Omega seen, p_target, s_true, e_v_true, then
    # s, e_v seen, f, tau applied, accel, dt (filled after the step)
    R[0] = t
    for i in range(6):
        R[1 + i] = Y[i]
    for i in range(9):
        R[7 + i] = R9t[i]
    for i in range(3):
        R[16 + i] = Y[10 + i]
        R[19 + i] = om[i]
        R[22 + i] = PT[k, i]
    R[25], R[26], R[27], R[28], R[29], R[30] = sx, sy, sz, ex, ey, ez
    X[_k.X_S], X[_k.X_S + 1], X[_k.X_S + 2] = sx + SE[k, 0], sy + SE[k, 1], sz + SE[k, 2]
    X[_k.X_EV], X[_k.X_EV + 1], X[_k.X_EV + 2] = ex + VE[k, 0], ey + VE[k, 1], ez + VE[k, 2]
    for i in range(9):
        X[_k.X_R + i] = R9[i]
    for i in range(3):
        X[_k.X_OM + i] = om[i]
    return DONE


@jitable
def _record(k: int, F: np.ndarray, Cy: np.ndarray, t_l: np.ndarray, dts: np.ndarray,
            Y: np.ndarray, C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray,
            harm: np.ndarray, fan: np.ndarray, T: np.ndarray, Tsp: np.ndarray, A: np.ndarray,
            Ai: np.ndarray, X: np.ndarray, O: np.ndarray, R: np.ndarray, ROWS: np.ndarray,
            OUTS: np.ndarray, KS: np.ndarray) -> int:
    """After the stack's step (its outputs O): the actuators (the mixer's limits, then the
    lag's setpoints and the wrench of the lagging motors now), the acceleration, the row kept;
    the attitude divergence check."""
    f, tx, ty, tz = O[_k.O_F], O[_k.O_TAU], O[_k.O_TAU + 1], O[_k.O_TAU + 2]
    fa, ax, ay, az, sat = _dyn.saturate(A, Ai, F[F_LO], F[F_HI], int(F[F_AIRMODE]), f, tx, ty,
                                        tz)
    if F[F_LIMITS] == 0.0:  # applied as commanded; saturated says the motors could not
        fa, ax, ay, az = f, tx, ty, tz
    if F[F_LAG] != 0.0:
        sp = _dyn.to_motors(Ai, fa, ax, ay, az)
        Tsp[0], Tsp[1], Tsp[2], Tsp[3] = sp[0], sp[1], sp[2], sp[3]
        w = _dyn.from_motors(A, (T[0], T[1], T[2], T[3]))  # what the lagging motors give now
        fa, ax, ay, az = w[0], w[1], w[2], w[3]
    Cy[CY_F], Cy[CY_TAU], Cy[CY_TAU + 1], Cy[CY_TAU + 2] = fa, ax, ay, az
    Cy[CY_SAT] = 1.0 if sat else 0.0
    acc, _ = _dyn.accel(Y, t_l[k], fa, C, kt, kD, tab, harm, fan)
    for i in range(6):
        R[31 + i] = X[i]
    R[37], R[38], R[39], R[40] = fa, ax, ay, az
    R[41], R[42], R[43] = acc[0], acc[1], acc[2]
    R[44] = dts[k]
    R[45] = 1.0 if sat else 0.0
    j = int(Cy[CY_NROWS])
    ROWS[j, :] = R
    OUTS[j, :] = O
    KS[j] = k
    Cy[CY_NROWS] = j + 1
    t = t_l[k]
    eR = _norm3(O[_k.O_ER], O[_k.O_ER + 1], O[_k.O_ER + 2])
    if eR > F[F_ATT_LIM]:
        if math.isnan(Cy[CY_ATT_SINCE]):
            Cy[CY_ATT_SINCE] = t
        elif t - Cy[CY_ATT_SINCE] >= F[F_ATT_FOR]:
            Cy[CY_FIGURE] = Cy[CY_ATT_SINCE]
            return DIVERGED_ATTITUDE
    else:
        Cy[CY_ATT_SINCE] = math.nan
    return DONE


RESUME_NONE, RESUME_STACK, RESUME_RECORD = 0, 1, 2


@jit
def run(k0: int, k1: int, resume: int, F: np.ndarray, Cy: np.ndarray, t_l: np.ndarray,
        dts: np.ndarray, NSUB: np.ndarray, HSUB: np.ndarray, TOFF: np.ndarray, PT: np.ndarray,
        VT: np.ndarray, SE: np.ndarray, VE: np.ndarray, RE: np.ndarray, OE: np.ndarray,
        Y: np.ndarray, C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray,
        harm: np.ndarray, fan: np.ndarray, T: np.ndarray, Tsp: np.ndarray, A: np.ndarray,
        Ai: np.ndarray, P: np.ndarray, S: np.ndarray, W: np.ndarray, X: np.ndarray,
        O: np.ndarray, R: np.ndarray, ROWS: np.ndarray, OUTS: np.ndarray, KS: np.ndarray
        ) -> tuple[int, int]:
    """Fly steps k0 .. k1 - 1 (see the module docstring). ``resume`` after a hand-off at k0:
    RESUME_STACK (X holds the estimate: the compiled stack steps, then the row) or
    RESUME_RECORD (O holds the Python stack's outputs: the row)."""
    k = k0
    if resume != RESUME_NONE:
        if resume == RESUME_STACK and _k.step(P, S, t_l[k], dts[k], X, False, W, O) != 0:
            return DIVERGED_STATE, k  # an input the stack refuses (not finite)
        code = _record(k, F, Cy, t_l, dts, Y, C, kt, kD, tab, harm, fan, T, Tsp, A, Ai, X, O,
                       R, ROWS, OUTS, KS)
        if code != DONE:
            return code, k
        k += 1
    while k < k1:
        code = _phase_a(k, F, Cy, t_l, NSUB, HSUB, TOFF, PT, VT, SE, VE, RE, OE, Y, C, kt, kD,
                        tab, harm, fan, T, Tsp, A, X, R)
        if code != DONE:
            return code, k
        if F[F_VISION] != 0.0:
            return NEED_ESTIMATE, k
        if F[F_PYSTACK] != 0.0:
            return NEED_STACK, k
        if _k.step(P, S, t_l[k], dts[k], X, False, W, O) != 0:
            return DIVERGED_STATE, k  # an input the stack refuses (not finite)
        code = _record(k, F, Cy, t_l, dts, Y, C, kt, kD, tab, harm, fan, T, Tsp, A, Ai, X, O, R,
                       ROWS, OUTS, KS)
        if code != DONE:
            return code, k
        k += 1
    return DONE, k1
