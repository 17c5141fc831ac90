"""The simulator's event loop, compiled (quadlog.sim.runner states the timeline and what each
event does; this is its code): the plant to the event's time (the motors' lag or the wrench
held), then truth, mocap, IMU or a control step; camera frames are Python's.

:func:`run` processes events e0 .. e1 - 1 in time order and returns ``(code, e)``:

* ``DONE`` (e = e1); ``DIVERGED`` at the control event e (the state is not finite or
  |s| > 1e4 m);
* ``NEED_FRAME``: a camera event (rendering, detection and the vision estimator's frame
  update are Python's; only when frames feed something, ``F_FRAMES``): the plant is at its
  time; Python resumes at e + 1 (``RESUME_NEXT``);
* ``NEED_ESTIMATE`` (the vision estimator): Python puts s, e_v for the control event e into
  X and resumes with ``RESUME_EST`` (or ``RESUME_NEXT``: no estimate yet, no command);
* ``NEED_STACK`` (a stack that is not compiled: the OSQP solver or a stack_factory's):
  Python steps it on X, puts its outputs in O and its state before the step in the row's
  CS, and resumes with ``RESUME_STACK``.

So a noisy-truth flight with no frames to render runs in one call, and the vision estimator
calls back once per frame and per control step it estimates.

Every random draw is made before the loop from the run's numpy Generators in the order the
models draw them (quadlog.sim.sensors: a Generator's standard_normal(n) draws the n of n
calls): ``IMU_N`` (n_imu, 9), ``MOC_N`` (n_mocap, 12: the vehicle's 6, the target's 6),
``EST`` (n_control, 6: the noisy-truth estimate's noise rows, taken in turn by the control
steps that estimate); the recording's stamps (``IMU_S``, a pure function of the event times
and the stamp streams) likewise.

Arrays (float64 unless noted): ``EV_T``, ``EV_K`` (int64) the events' times [ns] and kinds;
``F`` settings (``F_*``); ``Cy`` the carry (``CY_*``); ``I`` int64 counters (``I_*``); the
plant's (quadlog.sim.dynamics), the target's (quadlog.sim.disturbances), the stack's
(quadlog.controllers.kernel) arrays; outputs ``ROWS`` (n_control, NRW) with ``RS`` (n_control,
2) int64 (stamp, event), ``CS`` (n_control, 33) the controller's state before each step,
``IMU_OUT`` (n_imu, 15): R (9), omega, accel; ``MOC_OUT`` (n_mocap, 24): p, R of the
vehicle, then of the target; ``TRU_OUT`` (n_truth, NTR).
"""

from __future__ import annotations

import math

import numpy as np

from quadlog._jit import jit, jitable
from quadlog.controllers import kernel as _k
from quadlog.sim import disturbances as _tg
from quadlog.sim import dynamics as _dyn
from quadlog.sim import sensors as _sn

for _fn in (_tg.target_velocity, _tg.target_acceleration, _tg.target_position, _tg.target_yaw,
            _sn.quat_mul, _sn.quat_exp, _sn.quat_to_R9, _sn.imu_measure, _sn.mocap_measure,
            _sn.cascade):
    jitable(_fn)

DONE, DIVERGED, NEED_FRAME, NEED_ESTIMATE, NEED_STACK = range(5)
RESUME_NONE, RESUME_NEXT, RESUME_EST, RESUME_STACK = range(4)
K_TRUTH, K_MOCAP, K_IMU, K_CAMERA, K_CONTROL = range(5)
# settings
(F_LAG, F_MIXER, F_LO, F_HI, F_AIRMODE, F_TAU_M, F_MAX_STEP, F_DT_CTRL, F_IMU_ATT, F_IMU_GN,
 F_IMU_AN, F_MOC_PN, F_MOC_AN, F_VISION, F_PYSTACK) = range(15)
F_GB, F_AB = 15, 18  # the IMU's gyro and accel biases (3 each)
F_FRAMES = 21  # camera frames feed something (the vision estimator, the log): hand them over
NF = 22
# carry: applied wrench (f, tau), the motors' collective now, the plant's time
CY_F, CY_TAU, CY_FNOW, CY_T = 0, 1, 4, 5
NCY = 6
# int64 settings and counters
(I_T0, I_JIT, I_FIRST, I_NROWS, I_NEST, I_NIMU, I_NMOC, I_NTRU, I_PICK) = range(9)
NI = 9
# a control row
(R_T, R_STRUE, R_EVTRUE, R_S, R_EV, R_F, R_TAU, R_FAPP, R_TAUAPP, R_U, R_UC, R_ETA, R_MB,
 R_MBT, R_H, R_ACTIVE, R_ETAF, R_P, R_V, R_PT, R_ACC, R_ER, R_SAT) = (
    0, 1, 4, 7, 10, 13, 14, 17, 18, 21, 24, 27, 30, 31, 32, 33, 34, 37, 40, 43, 46, 49, 52)
NRW = 53
# a truth row: p, v, R (9), Omega, p_t, v_t, cos psi, sin psi, dpsi, d (6), eta_f
(T_P, T_V, T_R, T_OM, T_PT, T_VT, T_C, T_S, T_DPSI, T_D, T_ETAF) = (
    0, 3, 6, 15, 18, 21, 24, 25, 26, 27, 33)
NTR = 36


@jit
def cascade_run(w: np.ndarray, sig: np.ndarray, a: float, x: np.ndarray,
                out: np.ndarray) -> None:
    """:func:`quadlog.sim.sensors.cascade` from Python."""
    _sn.cascade(w, sig, a, x, out)


@jitable
def _y13(Y: np.ndarray) -> tuple:
    return (Y[0], Y[1], Y[2], Y[3], Y[4], Y[5], Y[6], Y[7], Y[8], Y[9], Y[10], Y[11], Y[12])


@jitable
def _advance(t_s: float, F: np.ndarray, Cy: np.ndarray, Y: np.ndarray, C: np.ndarray,
             kt: np.ndarray, kD: np.ndarray, tab: np.ndarray, harm: np.ndarray,
             fan: np.ndarray, T: np.ndarray, Tsp: np.ndarray, A: np.ndarray) -> None:
    """The plant from its time to t_s in equal RK4 steps <= max_step (QuadPlant.advance /
    advance_motors: n = max(1, ceil(span / max_step - 1e-9)), h = span / n), then the plant's
    time is t_s; with the lag, the motors' collective now."""
    t = Cy[CY_T]
    span = t_s - t
    if span <= 0.0:
        if span > -1e-12:
            Cy[CY_T] = t_s
    else:
        n = max(1, math.ceil(span / F[F_MAX_STEP] - 1e-9))
        h = span / n
        if F[F_LAG] != 0.0:
            _dyn.motors_run(Y, t, n, h, T, (Tsp[0], Tsp[1], Tsp[2], Tsp[3]), F[F_TAU_M], A, C,
                            kt, kD, tab, harm, fan, 0)
        else:
            _dyn.rk4_run(Y, t, n, h, Cy[CY_F], Cy[CY_TAU], Cy[CY_TAU + 1], Cy[CY_TAU + 2], C,
                         kt, kD, tab, harm, fan, 0)
        Cy[CY_T] = t_s
    if F[F_LAG] != 0.0:
        Cy[CY_FNOW] = _dyn.from_motors(A, (T[0], T[1], T[2], T[3]))[0]


@jitable
def _imu(t_s: float, F: np.ndarray, Cy: np.ndarray, I: np.ndarray, Y: np.ndarray,
         C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray, harm: np.ndarray,
         fan: np.ndarray, IMU_N: np.ndarray, IMU_OUT: np.ndarray) -> None:
    """An IMU sample of the true attitude, rates and specific force (ImuModel.measure)."""
    i = I[I_NIMU]
    _, sf = _dyn.accel(Y, Cy[CY_T], Cy[CY_FNOW], C, kt, kD, tab, harm, fan)
    R9, om, acc = _sn.imu_measure((Y[6], Y[7], Y[8], Y[9]), (Y[10], Y[11], Y[12]), sf,
                                  IMU_N[i], F[F_IMU_ATT], F[F_IMU_GN], F[F_IMU_AN],
                                  (F[F_GB], F[F_GB + 1], F[F_GB + 2]),
                                  (F[F_AB], F[F_AB + 1], F[F_AB + 2]))
    for j in range(9):
        IMU_OUT[i, j] = R9[j]
    for j in range(3):
        IMU_OUT[i, 9 + j] = om[j]
        IMU_OUT[i, 12 + j] = acc[j]
    I[I_NIMU] = i + 1


@jitable
def _mocap(t_s: float, F: np.ndarray, I: np.ndarray, Y: np.ndarray, TG: np.ndarray,
           TV: np.ndarray, MOC_N: np.ndarray, MOC_OUT: np.ndarray) -> None:
    """Mocap poses of the vehicle and of the target (MocapModel.measure, the vehicle first)."""
    i = I[I_NMOC]
    pt = _tg.target_position(TG, TV, t_s)
    psi, _ = _tg.target_yaw(TG, TV, t_s)
    pv, Rv = _sn.mocap_measure((Y[0], Y[1], Y[2]), (Y[6], Y[7], Y[8], Y[9]), MOC_N[i, 0:6],
                               F[F_MOC_PN], F[F_MOC_AN])
    pg, Rg = _sn.mocap_measure(pt, (math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)),
                               MOC_N[i, 6:12], F[F_MOC_PN], F[F_MOC_AN])
    for j in range(3):
        MOC_OUT[i, j] = pv[j]
        MOC_OUT[i, 12 + j] = pg[j]
    for j in range(9):
        MOC_OUT[i, 3 + j] = Rv[j]
        MOC_OUT[i, 15 + j] = Rg[j]
    I[I_NMOC] = i + 1


@jitable
def _truth(t_s: float, I: np.ndarray, Y: np.ndarray, kt: np.ndarray, kD: np.ndarray,
           tab: np.ndarray, harm: np.ndarray, fan: np.ndarray, TG: np.ndarray,
           TV: np.ndarray, TRU_OUT: np.ndarray) -> None:
    """The truth row: the vehicle's state, the target's kinematics, d_f, d_tau, eta_f (7)."""
    i = I[I_NTRU]
    y = _y13(Y)
    pt = _tg.target_position(TG, TV, t_s)
    vt = _tg.target_velocity(TG, TV, t_s)
    at = _tg.target_acceleration(TG, TV, t_s)
    psi, dpsi = _tg.target_yaw(TG, TV, t_s)
    R9 = _dyn.quat_R9(Y[6], Y[7], Y[8], Y[9])
    d = _dyn.dist_value(kt, kD, tab, harm, fan, 0, t_s, y)
    R = TRU_OUT[i]
    for j in range(6):
        R[T_P + j] = Y[j]
        R[T_D + j] = d[j]
    for j in range(9):
        R[T_R + j] = R9[j]
    for j in range(3):
        R[T_OM + j] = Y[10 + j]
        R[T_PT + j] = pt[j]
        R[T_VT + j] = vt[j]
        R[T_ETAF + j] = -at[j] + d[j]
    R[T_C], R[T_S], R[T_DPSI] = math.cos(psi), math.sin(psi), dpsi
    I[I_NTRU] = i + 1


@jitable
def _pick_imu(q: int, I: np.ndarray, IMU_S: np.ndarray) -> int:
    """The newest logged IMU sample with stamp <= q (the later-logged one on equal stamps;
    ImuHistory.at), -1 if none. IMU_S rows: stamp, log time, logged (0/1), event time [ns];
    a stamp is at most I_JIT after its event time, which ends the backward scan."""
    best = -1
    bs = 0
    i = I[I_NIMU] - 1
    while i >= 0:
        if IMU_S[i, 2] != 0:
            s = IMU_S[i, 0]
            if s <= q and (best < 0 or s > bs):
                best = i
                bs = s
        if best >= 0 and I[I_T0] + IMU_S[i, 3] + I[I_JIT] < bs:
            break
        i -= 1
    return best


@jitable
def _control_head(e: int, t_ns: int, t_s: float, F: np.ndarray, I: np.ndarray, Y: np.ndarray,
                  TG: np.ndarray, TV: np.ndarray, IMU_S: np.ndarray, IMU_OUT: np.ndarray,
                  EST: np.ndarray, X: np.ndarray, ROWS: np.ndarray, RS: np.ndarray) -> int:
    """The control event up to the estimate: the divergence check, the true relative state,
    the IMU sample the controller uses (X's R, Omega), the noisy-truth estimate (X's s, e_v).
    Returns DONE, DIVERGED, NEED_ESTIMATE, or RESUME_NEXT (no IMU sample yet: no command)."""
    j = I[I_NROWS]
    R = ROWS[j]
    pt = _tg.target_position(TG, TV, t_s)
    vt = _tg.target_velocity(TG, TV, t_s)
    tot = 0.0
    big = 0.0
    for i in range(13):
        tot += Y[i]
    R[R_T] = t_s
    for i in range(3):
        R[R_STRUE + i] = Y[i] - pt[i]
        R[R_EVTRUE + i] = Y[3 + i] - vt[i]
        R[R_PT + i] = pt[i]
        big = max(big, abs(R[R_STRUE + i]))
    if not math.isfinite(tot) or big > 1e4:
        return DIVERGED
    stamp = I[I_T0] + t_ns
    RS[j, 0] = stamp
    RS[j, 1] = e
    k = _pick_imu(stamp, I, IMU_S)
    if k < 0:
        return RESUME_NEXT
    I[I_PICK] = k
    for i in range(9):
        X[_k.X_R + i] = IMU_OUT[k, i]
    for i in range(3):
        X[_k.X_OM + i] = IMU_OUT[k, 9 + i]
    if F[F_VISION] != 0.0:
        return NEED_ESTIMATE
    n = EST[I[I_NEST]]
    I[I_NEST] += 1
    for i in range(3):
        X[_k.X_S + i] = R[R_STRUE + i] + n[i]
        X[_k.X_EV + i] = R[R_EVTRUE + i] + n[3 + i]
    return DONE


@jitable
def _control_stack(F: np.ndarray, I: np.ndarray, P: np.ndarray, S: np.ndarray,
                   W: np.ndarray, X: np.ndarray, O: np.ndarray, ROWS: np.ndarray,
                   RS: np.ndarray, CS: np.ndarray) -> int:
    """The stack's step on X at the command's time (t from the first command's stamp): the
    state before it into CS (the implicit reset first), then the step into O. Returns DONE,
    DIVERGED (an input the stack refuses) or NEED_STACK."""
    j = I[I_NROWS]
    stamp = RS[j, 0]
    if I[I_FIRST] < 0:
        I[I_FIRST] = stamp
    if F[F_PYSTACK] != 0.0:
        return NEED_STACK
    t = (stamp - I[I_FIRST]) * 1e-9
    if S[_k.S_INIT] == 0.0 and _k.reset(P, S, t, X, W) != 0:
        return DIVERGED
    for i in range(33):  # z, x1, x2, x3, V_T
        CS[j, i] = S[i]
    if _k.step(P, S, t, F[F_DT_CTRL], X, False, W, O) != 0:
        return DIVERGED
    return DONE


@jitable
def _control_tail(t_s: float, F: np.ndarray, Cy: np.ndarray, I: np.ndarray, Y: np.ndarray,
                  C: np.ndarray, kt: np.ndarray, kD: np.ndarray, tab: np.ndarray,
                  harm: np.ndarray, fan: np.ndarray, TG: np.ndarray, TV: np.ndarray,
                  Tsp: np.ndarray, A: np.ndarray, Ai: np.ndarray, X: np.ndarray,
                  O: np.ndarray, ROWS: np.ndarray) -> None:
    """After the stack's step (O): the mixer's limits and the lag's setpoints (or the command
    applied as it is), the row (eta_f (7) on the truth, the acceleration with the motors'
    collective now), the row kept."""
    j = I[I_NROWS]
    R = ROWS[j]
    f, tx, ty, tz = O[_k.O_F], O[_k.O_TAU], O[_k.O_TAU + 1], O[_k.O_TAU + 2]
    sat = False
    if F[F_MIXER] != 0.0:
        fa, ax, ay, az, sat = _dyn.saturate(A, Ai, F[F_LO], F[F_HI], int(F[F_AIRMODE]), f,
                                            tx, ty, tz)
        if F[F_LAG] != 0.0:
            sp = _dyn.to_motors(Ai, fa, ax, ay, az)
            Tsp[0], Tsp[1], Tsp[2], Tsp[3] = sp[0], sp[1], sp[2], sp[3]
        else:
            Cy[CY_FNOW] = fa
    else:
        fa, ax, ay, az = f, tx, ty, tz
        Cy[CY_FNOW] = fa
    Cy[CY_F], Cy[CY_TAU], Cy[CY_TAU + 1], Cy[CY_TAU + 2] = fa, ax, ay, az
    acc, _ = _dyn.accel(Y, Cy[CY_T], Cy[CY_FNOW], C, kt, kD, tab, harm, fan)
    at = _tg.target_acceleration(TG, TV, R[R_T])
    d = _dyn.dist_value(kt, kD, tab, harm, fan, 0, R[R_T], _y13(Y))
    for i in range(3):
        R[R_S + i] = X[_k.X_S + i]
        R[R_EV + i] = X[_k.X_EV + i]
        R[R_TAU + i] = O[_k.O_TAU + i]
        R[R_U + i] = O[_k.O_U + i]
        R[R_UC + i] = O[_k.O_UC + i]
        R[R_ETA + i] = O[_k.O_ETA + i]
        R[R_ETAF + i] = -at[i] + d[i]
        R[R_P + i] = Y[i]
        R[R_V + i] = Y[3 + i]
        R[R_ACC + i] = acc[i]
        R[R_ER + i] = O[_k.O_ER + i]
    R[R_F] = f
    R[R_FAPP], R[R_TAUAPP], R[R_TAUAPP + 1], R[R_TAUAPP + 2] = fa, ax, ay, az
    R[R_MB], R[R_MBT], R[R_H] = O[_k.O_MB], O[_k.O_MBT], O[_k.O_H]
    R[R_ACTIVE] = O[_k.O_ACTIVE]
    R[R_SAT] = 1.0 if sat else 0.0
    I[I_NROWS] = j + 1


@jit
def run(e: int, e1: int, resume: int, EV_T: np.ndarray, EV_K: np.ndarray, F: np.ndarray,
        Cy: np.ndarray, I: np.ndarray, Y: np.ndarray, C: np.ndarray, kt: np.ndarray,
        kD: np.ndarray, tab: np.ndarray, harm: np.ndarray, fan: np.ndarray, TG: np.ndarray,
        TV: np.ndarray, T: np.ndarray, Tsp: np.ndarray, A: np.ndarray, Ai: np.ndarray,
        P: np.ndarray, S: np.ndarray, W: np.ndarray, X: np.ndarray, O: np.ndarray,
        IMU_N: np.ndarray, IMU_S: np.ndarray, IMU_OUT: np.ndarray, MOC_N: np.ndarray,
        MOC_OUT: np.ndarray, TRU_OUT: np.ndarray, EST: np.ndarray, ROWS: np.ndarray,
        RS: np.ndarray, CS: np.ndarray) -> tuple[int, int]:
    """Process events e .. e1 - 1 (see the module docstring); ``resume`` after a hand-off at
    event e: RESUME_NEXT (go on with e + 1), RESUME_EST (X holds the estimate: the stack's
    step, then the row), RESUME_STACK (O holds the Python stack's outputs: the row)."""
    if resume != RESUME_NONE:
        if resume == RESUME_EST:
            code = _control_stack(F, I, P, S, W, X, O, ROWS, RS, CS)
            if code != DONE:
                return code, e
        if resume != RESUME_NEXT:
            _control_tail(EV_T[e] * 1e-9, F, Cy, I, Y, C, kt, kD, tab, harm, fan, TG, TV, Tsp,
                          A, Ai, X, O, ROWS)
        e += 1
    while e < e1:
        t_ns = EV_T[e]
        t_s = t_ns * 1e-9
        kind = EV_K[e]
        _advance(t_s, F, Cy, Y, C, kt, kD, tab, harm, fan, T, Tsp, A)
        if kind == K_CONTROL:
            code = _control_head(e, t_ns, t_s, F, I, Y, TG, TV, IMU_S, IMU_OUT, EST, X, ROWS,
                                 RS)
            if code == RESUME_NEXT:
                e += 1
                continue
            if code != DONE:
                return code, e
            code = _control_stack(F, I, P, S, W, X, O, ROWS, RS, CS)
            if code != DONE:
                return code, e
            _control_tail(t_s, F, Cy, I, Y, C, kt, kD, tab, harm, fan, TG, TV, Tsp, A, Ai, X,
                          O, ROWS)
        elif kind == K_IMU:
            _imu(t_s, F, Cy, I, Y, C, kt, kD, tab, harm, fan, IMU_N, IMU_OUT)
        elif kind == K_MOCAP:
            _mocap(t_s, F, I, Y, TG, TV, MOC_N, MOC_OUT)
        elif kind == K_CAMERA:
            if F[F_FRAMES] != 0.0:
                return NEED_FRAME, e
        else:
            _truth(t_s, I, Y, kt, kD, tab, harm, fan, TG, TV, TRU_OUT)
        e += 1
    return DONE, e1
