"""The replay's step loop, compiled (quadlog.replay.loop states what a step does and drives this
a block of steps at a time): per step the ZOH sample choice, the time-jump rule, the skips,
the reset, ``--resync``, the observer drive (13), the stack's step (quadlog.controllers.kernel)
and the trace row.

:func:`run` does steps j0 .. j1 - 1 of a block and returns ``(code, j)``:

* ``DONE`` (j = j1);
* ``NEED_STATE`` at j (a state source that is not a held sample stream, the onboard estimator's:
  Python asks it for step j's s, e_v, puts them into X and SRC and resumes with
  ``RESUME_STATE``, or counts the step as ``no_state_yet`` and resumes at j + 1);
* ``REFUSED`` at j (the stack refused an input; the error code in ``C[C_ERR]``).

Per-block inputs (length B): ``G`` grid stamps [ns], ``GL`` their log times, ``DT`` the dt to
the next stamp [s], ``II`` the IMU sample index (newest stamp <= t, -1: none), ``ZI`` the held
state's index (same rule), ``FL`` / ``TL`` the logged commands (NaN: none). Whole-stream
inputs: the IMU (``IR`` (n, 9) row-major, ``IW`` (n, 3)), the held state stream (``ZN``,
``ZS``, ``ZE``), the onboard controller's states for ``--resync`` (``RN``, ``RV`` (m, 33)).

Carry ``C`` (float64, ``C_*``): last dt, need-reset flag, whether t0 is set, the replay's
drive settings, resync's next time and period, skip counters, the error code; ``T0`` (int64,
1): the first replayed stamp. Outputs, one column per row r (``C[C_NROWS]`` rows so far), so
that each trace column is one contiguous array: ``RI`` (4, B) int64 stamp, log stamp, n_tags,
the row's step j in the block; ``RF`` (NRF, B) floats (t_s, s, e_v, R, Omega, age, dt_use,
f_log, tau_log); ``RB`` (3, B) bool: stale, a time jump after it, resynced at it; ``RO``
(kernel.NO, B) the stack's outputs.
"""

from __future__ import annotations

import math

import numpy as np

from quadlog._jit import jit, jitable
from quadlog.controllers import kernel as _k

DONE, NEED_STATE, REFUSED = 0, 1, 2
RESUME_NONE, RESUME_STATE = 0, 1

(C_LAST_DT, C_NEED_RESET, C_HAS_T0, C_MAX_DT, C_DRIVE, C_MASS, C_ZOH, C_STALE_AFTER,
 C_RS_ON, C_RS_NEXT, C_RS_PERIOD, C_RS_N, C_SK_IMU, C_SK_STATE, C_SK_NAN, C_SK_JUMP, C_NROWS,
 C_ERR, C_ERR_T, C_ERR_DT) = range(20)
NC = 20
# the source's answer for the row (age, stale, n_tags), filled by Python for NEED_STATE
SRC_AGE, SRC_STALE, SRC_NTAGS = 0, 1, 2
# float row columns
RF_T, RF_S, RF_EV, RF_R, RF_OM, RF_AGE, RF_DT, RF_F, RF_TAU = 0, 1, 4, 7, 16, 19, 20, 21, 22
NRF = 25


@jitable
def resync_at(RN: np.ndarray, RV: np.ndarray, C: np.ndarray, t_ns: int, t_s: float,
              S: np.ndarray) -> bool:
    """``--resync``: when ``t_s`` has reached the schedule's next time and the log holds the
    onboard controller's state at exactly ``t_ns``, set the stack's z, x1-x3, V_T to it (R_d's
    previous value and M_b's clock are kept) and move the schedule on past ``t_s``. Whether it
    was set."""
    if t_s + 1e-12 < C[C_RS_NEXT]:
        return False
    i = int(np.searchsorted(RN, t_ns))
    if i >= RN.shape[0] or RN[i] != t_ns:
        return False  # no onboard state at this stamp: try the next step
    for q in range(33):
        S[_k.S_Z + q] = RV[i, q]  # z, x1, x2, x3, V_T are contiguous in the state
    S[_k.S_HASPREV] = 1.0
    S[_k.S_INIT] = 1.0
    C[C_RS_N] += 1.0
    while C[C_RS_NEXT] <= t_s + 1e-12:
        C[C_RS_NEXT] += C[C_RS_PERIOD]
    return True


@jitable
def _phase_a(j: int, C: np.ndarray, II: np.ndarray, ZI: np.ndarray, G: np.ndarray,
             ZN: np.ndarray, ZS: np.ndarray, ZE: np.ndarray, X: np.ndarray,
             SRC: np.ndarray) -> int:
    """The IMU and state availability of step j: 0 the state is in X / SRC, 1 skipped,
    2 the source is Python's (NEED_STATE)."""
    if II[j] < 0:
        C[C_SK_IMU] += 1.0
        return 1
    if C[C_ZOH] == 0.0:
        return 2
    i = ZI[j]
    if i < 0:
        C[C_SK_STATE] += 1.0
        return 1
    for q in range(3):
        X[_k.X_S + q] = ZS[i, q]
        X[_k.X_EV + q] = ZE[i, q]
    age = (G[j] - ZN[i]) * 1e-9
    SRC[SRC_AGE] = age
    SRC[SRC_STALE] = 1.0 if age > C[C_STALE_AFTER] else 0.0
    SRC[SRC_NTAGS] = -1.0
    return 0


@jitable
def _phase_b(j: int, C: np.ndarray, T0: np.ndarray, G: np.ndarray, GL: np.ndarray,
             DT: np.ndarray, II: np.ndarray, FL: np.ndarray, TL: np.ndarray, IR: np.ndarray,
             IW: np.ndarray, RN: np.ndarray, RV: np.ndarray, P: np.ndarray, S: np.ndarray,
             W: np.ndarray, X: np.ndarray, O: np.ndarray, SRC: np.ndarray, RI: np.ndarray,
             RF: np.ndarray, RB: np.ndarray, RO: np.ndarray) -> int:
    """Step j with its state in X: the finiteness test, the reset, --resync, the stack's step,
    the row. 0 done, 1 skipped (non-finite inputs), 2 the stack refused an input."""
    i = II[j]
    dt = DT[j]
    jump = dt > C[C_MAX_DT]
    dt_use = C[C_LAST_DT] if jump else dt
    for q in range(9):
        X[_k.X_R + q] = IR[i, q]
    for q in range(3):
        X[_k.X_OM + q] = IW[i, q]
    # one finiteness test on the sums (NaN/inf anywhere makes them non-finite), in the order
    # of the inputs s, e_v, R, Omega
    tot = 0.0
    for a, b in ((_k.X_S, 3), (_k.X_EV, 3), (_k.X_R, 9), (_k.X_OM, 3)):
        part = 0.0
        for q in range(b):
            part += X[a + q]
        tot += part
    if not math.isfinite(tot):
        C[C_SK_NAN] += 1.0
        return 1
    t_ns = G[j]
    if C[C_HAS_T0] == 0.0:
        T0[0] = t_ns
        C[C_HAS_T0] = 1.0
    t_s = (t_ns - T0[0]) * 1e-9
    use_ua = False
    if C[C_NEED_RESET] != 0.0:
        om = (X[_k.X_OM], X[_k.X_OM + 1], X[_k.X_OM + 2])
        X[_k.X_OM], X[_k.X_OM + 1], X[_k.X_OM + 2] = 0.0, 0.0, 0.0  # the reset takes no rates
        code = _k.reset(P, S, t_s, X, W)
        X[_k.X_OM], X[_k.X_OM + 1], X[_k.X_OM + 2] = om[0], om[1], om[2]
        if code != 0:
            C[C_ERR], C[C_ERR_T], C[C_ERR_DT] = code, t_s, 0.0
            return 2
        C[C_NEED_RESET] = 0.0
    synced = False
    if C[C_RS_ON] != 0.0:
        synced = resync_at(RN, RV, C, t_ns, t_s, S)
    f = FL[j]
    if C[C_DRIVE] != 0.0 and math.isfinite(f):
        # the observer (13) takes the command applied on board (ERRATA (13))
        c = -(f / C[C_MASS])
        X[_k.X_UA], X[_k.X_UA + 1], X[_k.X_UA + 2] = c * IR[i, 2], c * IR[i, 5], c * IR[i, 8]
        use_ua = True
    code = _k.step(P, S, t_s, dt_use, X, use_ua, W, O)
    if code != 0:
        C[C_ERR], C[C_ERR_T], C[C_ERR_DT] = code, t_s, dt_use
        return 2
    r = int(C[C_NROWS])
    RI[0, r], RI[1, r], RI[2, r], RI[3, r] = t_ns, GL[j], int(SRC[SRC_NTAGS]), j
    RF[RF_T, r] = t_s
    for q in range(18):
        RF[RF_S + q, r] = X[q]  # s, e_v, R, Omega
    RF[RF_AGE, r] = SRC[SRC_AGE]
    RF[RF_DT, r] = dt_use
    RF[RF_F, r] = f
    RF[RF_TAU, r], RF[RF_TAU + 1, r], RF[RF_TAU + 2, r] = TL[j, 0], TL[j, 1], TL[j, 2]
    RB[0, r] = SRC[SRC_STALE] != 0.0
    RB[1, r] = jump
    RB[2, r] = synced
    for q in range(_k.NO):
        RO[q, r] = O[q]
    C[C_NROWS] = r + 1
    if jump:
        C[C_SK_JUMP] += 1.0
        C[C_NEED_RESET] = 1.0
    else:
        C[C_LAST_DT] = dt
    return 0


@jit
def run(j0: int, j1: int, resume: int, C: np.ndarray, T0: np.ndarray, G: np.ndarray,
        GL: np.ndarray, DT: np.ndarray, II: np.ndarray, ZI: np.ndarray, FL: np.ndarray,
        TL: np.ndarray, IR: np.ndarray, IW: np.ndarray, ZN: np.ndarray, ZS: np.ndarray,
        ZE: np.ndarray, RN: np.ndarray, RV: np.ndarray, P: np.ndarray, S: np.ndarray,
        W: np.ndarray, X: np.ndarray, O: np.ndarray, SRC: np.ndarray, RI: np.ndarray,
        RF: np.ndarray, RB: np.ndarray, RO: np.ndarray) -> tuple[int, int]:
    """Steps j0 .. j1 - 1 of the block (see the module docstring); ``resume`` RESUME_STATE:
    step j0's state is in X and SRC (Python's source answered)."""
    j = j0
    if resume == RESUME_STATE:
        if _phase_b(j, C, T0, G, GL, DT, II, FL, TL, IR, IW, RN, RV, P, S, W, X, O, SRC, RI, RF,
                    RB, RO) == 2:
            return REFUSED, j
        j += 1
    while j < j1:
        a = _phase_a(j, C, II, ZI, G, ZN, ZS, ZE, X, SRC)
        if a == 2:
            return NEED_STATE, j
        if a == 0 and _phase_b(j, C, T0, G, GL, DT, II, FL, TL, IR, IW, RN, RV, P, S, W, X, O,
                               SRC, RI, RF, RB, RO) == 2:
            return REFUSED, j
        j += 1
    return DONE, j1
