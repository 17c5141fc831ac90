"""The controller stack's step, compiled: the laws of this package, in the ERRATA's order, on
flat float arrays (the one implementation behind ControllerStack, the simulator, the replay
and the what-if re-flight).

Layout (all float64):

* parameters ``P`` (:func:`params`, built once from a Config): indices ``P_*``;
* state ``S`` (``NS`` floats, changed in place): z (3), x1, x2, x3 (9 each, row-major),
  V_T (3), R_d_prev (9), t_reset, initialized (0/1), has_prev (0/1);
* inputs ``X`` (``NX``): s (3), e_v (3), R (9, row-major), Omega (3), U_applied (3);
* outputs ``O`` (``NO``): the trace values in ROW_KEYS order (quadlog.controllers.stack), with
  cbf_active and psi_guard as 0/1, qp_iter, and the status code (cbf_qp.STATUS_TEXT; -1: the
  OSQP status kept in Python) last.

A step is :func:`step_pre` (the checks, the implicit reset, (13), (23), (20), the constraint
of (43)) then the safety layer (:func:`safety`: closed-form CBF, APF or off) then
:func:`step_post` ((24)-(36) and the integrators). :func:`step` runs the three; with the OSQP
solver the Python stack runs the first and the last around its QP (the loop is split at the
QP), so each equation is still written once. The reset needs U_c too and is split the same way
(:func:`reset_pre`, :func:`reset_post`).

Error codes returned by the entry points: 0 ok, 1 a non-finite input, 2 a negative dt.
"""

from __future__ import annotations

import math

import numpy as np

from quadlog._jit import jit, jitable
from quadlog.config import Config
from quadlog.controllers import _f3
from quadlog.controllers import apf as _apf
from quadlog.controllers import attitude as _att
from quadlog.controllers import attitude_ref as _ref
from quadlog.controllers import cbf_qp as _cbf
from quadlog.controllers import differentiator as _lev
from quadlog.controllers import observer as _obs
from quadlog.controllers import pbvs as _pbvs

for _fn in (_f3.cross, _f3.dot, _f3.norm, _f3.mat_vec, _f3.mat_T_vec, _f3.mat_T_mat,
            _f3.mat_mat, _f3.skew_vee_T_mat, _f3.log_so3, _f3.C_times, _apf.apf_accel_z,
            _att.rise_control, _att._sgn, _att.V_T_dot, _att.V_T_step, _ref._from_r1_r3,
            _ref.desired_attitude9,
            _ref.desired_rates, _cbf.barrier_h, _cbf.cbf_constraint, _cbf.solve_closed_form,
            _lev.levant_elem, _lev.levant_elem_substeps, _obs.eta_hat, _obs.z_step_euler,
            _obs.z_step_exact, _obs.M_b_paper, _obs.M_b_tight, _pbvs.position_error,
            _pbvs.nominal_U, _pbvs.thrust):
    jitable(_fn)

# -- parameters
(P_M, P_G, P_J, P_ALPHA, P_B1, P_B2, P_KP, P_KV, P_KX, P_KR1, P_KR2, P_KR3, P_BETA,
 P_RISE_SIGN, P_K1, P_K2, P_GAMMA, P_SD, P_PSI_D, P_ETA2, P_E0, P_TIGHT, P_MODE, P_APF_GAIN,
 P_APF_INFL, P_EXACT, P_NSUB, P_PSI_TOL) = (0, 1, 2, 11, 12, 13, 14, 15, 16, 19, 20, 21, 22, 23,
                                            24, 25, 26, 27, 30, 31, 32, 33, 34, 35, 36, 37, 38,
                                            39)
NP = 40
MODE_CBF, MODE_APF, MODE_OFF = 0, 1, 2
# -- state
S_Z, S_X1, S_X2, S_X3, S_VT, S_RDP, S_TRESET, S_INIT, S_HASPREV = 0, 3, 12, 21, 30, 33, 42, 43, 44
NS = 45
# -- inputs
X_S, X_EV, X_R, X_OM, X_UA = 0, 3, 6, 15, 18
NX = 21
# -- outputs (ROW_KEYS order)
O_F, O_TAU, O_U, O_UC, O_ETA, O_OMD, O_DOMD, O_ER, O_EO, O_EB, O_VT, O_EP, O_RD = (
    0, 1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 34)
O_MB, O_MBT, O_H, O_SLACK, O_ACTIVE, O_GUARD, O_ITER, O_STATUS = 43, 44, 45, 46, 47, 48, 49, 50
NO = 51
# -- what step_pre hands to the safety layer and to step_post (scratch W)
W_ETA, W_EP, W_U, W_MB, W_MBT, W_AZ, W_B = 0, 3, 6, 9, 10, 11, 12
NW = 13


def params(cfg: Config) -> np.ndarray:
    """The flat parameter array of a Config's controller and vehicle."""
    c, v = cfg.controller, cfg.vehicle
    P = np.zeros(NP)
    P[P_M], P[P_G] = float(v.m), float(v.g)
    P[P_J:P_J + 9] = [float(x) for row in v.J for x in row]
    P[P_ALPHA], P[P_B1], P[P_B2], P[P_KP], P[P_KV] = c.alpha, c.b1, c.b2, c.kp, c.kv
    P[P_KX:P_KX + 3] = (c.kx1, c.kx2, c.kx3)
    P[P_KR1], P[P_KR2], P[P_KR3], P[P_BETA] = c.kr1, c.kr2, c.kr3, c.beta
    P[P_RISE_SIGN] = int(c.rise_sign)
    P[P_K1], P[P_K2], P[P_GAMMA] = c.k1, c.k2, c.gamma
    P[P_SD:P_SD + 3] = [float(x) for x in c.s_d]
    P[P_PSI_D], P[P_ETA2], P[P_E0] = c.psi_d, c.eta_dot_bound, c.eta_err0_bound
    P[P_TIGHT] = 1.0 if c.mb_bound == "tight" else 0.0
    P[P_MODE] = MODE_APF if c.apf else (MODE_CBF if c.cbf else MODE_OFF)
    P[P_APF_GAIN], P[P_APF_INFL] = c.apf_gain, c.apf_influence
    P[P_EXACT] = 1.0 if c.scheme == "exact" else 0.0
    P[P_NSUB] = int(c.exact_substeps)
    P[P_PSI_TOL] = float(c.psi_guard_tol)
    return P


def new_state() -> np.ndarray:
    """A cleared state (not initialized: the first step resets)."""
    S = np.zeros(NS)
    for i in (0, 4, 8):
        S[S_X1 + i] = 1.0
        S[S_RDP + i] = 1.0
    return S


@jitable
def _v3(A: np.ndarray, i: int) -> tuple[float, float, float]:
    return (A[i], A[i + 1], A[i + 2])


@jitable
def _m9(A: np.ndarray, i: int) -> tuple[float, float, float, float, float, float, float, float,
                                         float]:
    return (A[i], A[i + 1], A[i + 2], A[i + 3], A[i + 4], A[i + 5], A[i + 6], A[i + 7], A[i + 8])


@jitable
def _put(A: np.ndarray, i: int, v: tuple) -> None:
    for j in range(len(v)):
        A[i + j] = v[j]


@jitable
def _check(t: float, dt: float, X: np.ndarray) -> int:
    tot = t + dt
    for i in range(NX - 3):
        tot += X[i]
    if not math.isfinite(tot):
        return 1
    if dt < 0.0:
        return 2
    return 0


@jitable
def _outer(P: np.ndarray, S: np.ndarray, t: float, X: np.ndarray, W: np.ndarray) -> None:
    """Steps 1-2 up to the safety layer: eta_hat (13), e_p (21), U (23), M_b (20), the tight
    bound and the constraint (a_z, B) of (43), into W."""
    s, ev = _v3(X, X_S), _v3(X, X_EV)
    a = P[P_ALPHA]
    eta = _obs.eta_hat(_v3(S, S_Z), ev, a)
    e_p = _pbvs.position_error(s, _v3(P, P_SD))
    U = _pbvs.nominal_U(e_p, ev, eta, P[P_B1], P[P_B2], P[P_KP], P[P_KV], P[P_G])
    tr = t - S[S_TRESET]
    Mb = _obs.M_b_paper(tr, a, P[P_ETA2], P[P_E0])
    Mbt = _obs.M_b_tight(tr, a, P[P_ETA2], P[P_E0])
    a_z, B = _cbf.cbf_constraint(s, ev, eta, Mbt if P[P_TIGHT] != 0.0 else Mb, P[P_K1],
                                 P[P_K2], P[P_GAMMA], P[P_G])
    _put(W, W_ETA, eta)
    _put(W, W_EP, e_p)
    _put(W, W_U, U)
    W[W_MB], W[W_MBT], W[W_AZ], W[W_B] = Mb, Mbt, a_z, B


@jitable
def safety(P: np.ndarray, X: np.ndarray, W: np.ndarray
           ) -> tuple[tuple[float, float, float], bool, float, int]:
    """The safety layer (43) in closed form, the APF baseline or none: (U_c, active, slack,
    status code)."""
    U = _v3(W, W_U)
    a_z, B = W[W_AZ], W[W_B]
    mode = P[P_MODE]
    if mode == MODE_CBF:
        return _cbf.solve_closed_form(U, a_z, B)
    if mode == MODE_APF:
        U_c = (U[0], U[1], U[2] + _apf.apf_accel_z(X[X_S + 2], P[P_APF_GAIN], P[P_APF_INFL]))
        return U_c, False, B - a_z * U_c[2], _cbf.APF
    return (U[0], U[1], U[2]), False, B - a_z * U[2], _cbf.OFF


@jitable
def reset_pre(P: np.ndarray, S: np.ndarray, t: float, X: np.ndarray, W: np.ndarray) -> int:
    """The reset's first half: ERRATA initial values z = -alpha e_v, V_T = 0, M_b's clock at
    t; then steps 1-2 up to the safety layer (W)."""
    code = _check(t, 0.0, X)
    if code != 0:
        return code
    a = P[P_ALPHA]
    for i in range(3):
        S[S_Z + i] = -a * X[X_EV + i]
        S[S_VT + i] = 0.0
    S[S_TRESET] = t
    S[S_HASPREV] = 0.0
    _outer(P, S, t, X, W)
    return 0


@jitable
def reset_post(P: np.ndarray, S: np.ndarray, U_c: tuple[float, float, float]) -> None:
    """The reset's second half: x1 = R_d(0) from U_c (25), x2 = x3 = 0."""
    Rd, _ = _ref.desired_attitude9(U_c, P[P_PSI_D], _m9(S, S_RDP), False, P[P_PSI_TOL])
    _put(S, S_X1, Rd)
    _put(S, S_RDP, Rd)
    for i in range(9):
        S[S_X2 + i] = 0.0
        S[S_X3 + i] = 0.0
    S[S_HASPREV] = 1.0
    S[S_INIT] = 1.0


@jitable
def step_pre(P: np.ndarray, S: np.ndarray, t: float, dt: float, X: np.ndarray,
             W: np.ndarray) -> int:
    """A step's first half (the checks, then steps 1-2 up to the safety layer into W). The
    stack must be initialized (``S[S_INIT]``; :func:`step` resets when it is not)."""
    code = _check(t, dt, X)
    if code != 0:
        return code
    _outer(P, S, t, X, W)
    return 0


@jitable
def step_post(P: np.ndarray, S: np.ndarray, t: float, dt: float, X: np.ndarray, use_Ua: bool,
              W: np.ndarray, U_c: tuple[float, float, float], active: bool, slack: float,
              it: int, status: int, O: np.ndarray) -> None:
    """A step's second half: (40), (24)-(36), the integrators with this step's values; the
    trace values into O."""
    s, ev, Rm, Om = _v3(X, X_S), _v3(X, X_EV), _m9(X, X_R), _v3(X, X_OM)
    a, g = P[P_ALPHA], P[P_G]
    h = _cbf.barrier_h(s, P[P_GAMMA])
    f = _pbvs.thrust(U_c, Rm, P[P_M])
    Rd, guard = _ref.desired_attitude9(U_c, P[P_PSI_D], _m9(S, S_RDP), S[S_HASPREV] != 0.0,
                                       P[P_PSI_TOL])
    x2, x3 = _m9(S, S_X2), _m9(S, S_X3)
    Od, dOd = _ref.desired_rates(Rd, x2, x3)
    VT = _v3(S, S_VT)
    tau, e_R, e_O, eb = _att.rise_control(Rm, Rd, Om, Od, dOd, VT, _m9(P, P_J), P[P_KR1],
                                          P[P_KR2], P[P_KR3])
    z = _v3(S, S_Z)
    U_obs = _v3(X, X_UA) if use_Ua else U_c
    if P[P_EXACT] != 0.0:
        z = _obs.z_step_exact(z, ev, U_obs, a, g, dt)
    else:
        z = _obs.z_step_euler(z, ev, U_obs, a, g, dt)
    nsub = int(P[P_NSUB]) if P[P_EXACT] != 0.0 else 1
    k1, k2, k3 = P[P_KX], P[P_KX + 1], P[P_KX + 2]
    for i in range(9):
        if nsub > 1:
            n1, n2, n3 = _lev.levant_elem_substeps(S[S_X1 + i], x2[i], x3[i], Rd[i], k1, k2, k3,
                                                   dt, nsub)
        else:
            n1, n2, n3 = _lev.levant_elem(S[S_X1 + i], x2[i], x3[i], Rd[i], k1, k2, k3, dt)
        S[S_X1 + i], S[S_X2 + i], S[S_X3 + i] = n1, n2, n3
    _put(S, S_Z, z)
    _put(S, S_VT, _att.V_T_step(VT, eb, P[P_KR2], P[P_KR3], P[P_BETA], int(P[P_RISE_SIGN]), dt))
    _put(S, S_RDP, Rd)
    S[S_HASPREV] = 1.0
    # outputs, ROW_KEYS order
    O[O_F] = f
    _put(O, O_TAU, tau)
    _put(O, O_U, _v3(W, W_U))
    _put(O, O_UC, U_c)
    _put(O, O_ETA, _v3(W, W_ETA))
    _put(O, O_OMD, Od)
    _put(O, O_DOMD, dOd)
    _put(O, O_ER, e_R)
    _put(O, O_EO, e_O)
    _put(O, O_EB, eb)
    _put(O, O_VT, VT)
    _put(O, O_EP, _v3(W, W_EP))
    _put(O, O_RD, Rd)
    O[O_MB], O[O_MBT], O[O_H], O[O_SLACK] = W[W_MB], W[W_MBT], h, slack
    O[O_ACTIVE] = 1.0 if active else 0.0
    O[O_GUARD] = 1.0 if guard else 0.0
    O[O_ITER] = it
    O[O_STATUS] = status


@jitable
def reset(P: np.ndarray, S: np.ndarray, t: float, X: np.ndarray, W: np.ndarray) -> int:
    """The reset with the compiled safety layer (closed-form CBF, APF, off)."""
    code = reset_pre(P, S, t, X, W)
    if code != 0:
        return code
    U_c, _, _, _ = safety(P, X, W)
    reset_post(P, S, U_c)
    return 0


@jitable
def step(P: np.ndarray, S: np.ndarray, t: float, dt: float, X: np.ndarray, use_Ua: bool,
         W: np.ndarray, O: np.ndarray) -> int:
    """One whole step with the compiled safety layer (resets first when not initialized;
    nothing changes when an input is refused)."""
    code = _check(t, dt, X)
    if code != 0:
        return code
    if S[S_INIT] == 0.0:
        code = reset(P, S, t, X, W)
        if code != 0:
            return code
    code = step_pre(P, S, t, dt, X, W)
    if code != 0:
        return code
    U_c, active, slack, status = safety(P, X, W)
    step_post(P, S, t, dt, X, use_Ua, W, U_c, active, slack, 0, status, O)
    return 0


OP_STEP, OP_RESET = 0, 1
OP_CHECK, OP_RESET_PRE, OP_RESET_POST, OP_STEP_PRE, OP_STEP_POST = 2, 3, 4, 5, 6


@jit
def call(op: int, P: np.ndarray, S: np.ndarray, t: float, dt: float, X: np.ndarray,
         use_Ua: bool, W: np.ndarray, O: np.ndarray) -> int:
    """The stack's one entry from Python (one compiled function, one signature): ``op``
    OP_STEP (:func:`step`), OP_RESET (:func:`reset`) with the compiled safety layer; the
    OSQP stack's halves OP_CHECK, OP_RESET_PRE, OP_RESET_POST, OP_STEP_PRE, OP_STEP_POST,
    whose U_c, active, slack and iterations come in O[O_UC:O_UC + 3], O[O_ACTIVE],
    O[O_SLACK], O[O_ITER] (the QP's answer, written there by the caller)."""
    if op == OP_STEP:
        return step(P, S, t, dt, X, use_Ua, W, O)
    if op == OP_RESET:
        return reset(P, S, t, X, W)
    if op == OP_CHECK:
        return _check(t, dt, X)
    if op == OP_RESET_PRE:
        return reset_pre(P, S, t, X, W)
    U_c = (O[O_UC], O[O_UC + 1], O[O_UC + 2])
    if op == OP_RESET_POST:
        reset_post(P, S, U_c)
        return 0
    if op == OP_STEP_PRE:
        return step_pre(P, S, t, dt, X, W)
    step_post(P, S, t, dt, X, use_Ua, W, U_c, O[O_ACTIVE] != 0.0, O[O_SLACK], int(O[O_ITER]),
              -1, O)
    return 0
