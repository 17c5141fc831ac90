"""ControllerStack: the paper's full controller, one step in the ERRATA's order.

One step at time t with inputs s [m], e_v [m/s] (world, z down), R (body FRD -> world) and
Omega [rad/s] (body), covering the period dt [s] (ERRATA "Discretisation for replay"):

1. eta_hat = z + alpha e_v                                               (13)
2. nominal U (23); M_b(t - t_reset) (20) and the tight bound; CBF-QP (43) -> U_c
   (or the APF baseline, or U_c = U when the safety layer is off)
3. f = -m U_c^T R e3 (24); R_d from U_c (25)
4. Omega_d, dOmega_d from the differentiator's current x2, x3            (26)-(27)
5. e_R, e_Omega, ebar, D, tau                                            (29)-(35)
6. update z (driven by U_c), x1..x3 (towards this step's R_d), V_T with this step's values

``reset`` sets the ERRATA initial values z = -alpha e_v, x1 = R_d(0), x2 = x3 = 0, V_T = 0
(R_d(0) from steps 1-3 evaluated at the reset inputs). The first ``step`` resets implicitly.

Schemes (``controller.scheme``): "euler" (default, the reference) integrates every internal
state with one forward-Euler step over dt; "exact" uses the exact zero-order-hold solution of
the linear observer, ``exact_substeps`` Euler sub-steps for the differentiator (default 1: the
differentiator's input R_d is a ZOH staircase and sub-stepping makes its derivative estimate
worse, see differentiator.py) and Euler for V_T, which is exact with ebar held over the step.

Speed: the hot path is plain float arithmetic on tuples (see ``_f3``); StepOutput keeps the
tuples and builds numpy arrays only when a field is read. The state is explicit
(:class:`StackState`): copy it, save it (``to_dict``), restore it (``set_state``) and the
continuation is bit-identical.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.config import Config
from quadlog.controllers import attitude as _att
from quadlog.controllers import attitude_ref as _ref
from quadlog.controllers import cbf_qp as _cbf
from quadlog.controllers import differentiator as _lev
from quadlog.controllers import observer as _obs
from quadlog.controllers import pbvs as _pbvs
from quadlog.controllers.apf import apf_accel_z
from quadlog.errors import QuadlogError

_AX = ("x", "y", "z")
_VEC_FIELDS = ("tau", "U", "U_c", "eta_hat", "Omega_d", "dOmega_d", "e_R", "e_Omega", "ebar",
               "V_T", "e_p")
_SCALAR_FIELDS = ("f", "M_b", "M_b_tight", "h", "qp_slack", "cbf_active", "psi_guard",
                  "qp_iter", "qp_status")
#: keys of StepOutput.as_row(), in order (docs/INTERFACES.md "Traces")
ROW_KEYS: tuple[str, ...] = (
    ("f",) + tuple(f"tau_{a}" for a in _AX)
    + tuple(f"{n}_{a}" for n in _VEC_FIELDS[1:] for a in _AX)
    + tuple(f"R_d_{r}{c}" for r in range(3) for c in range(3))
    + _SCALAR_FIELDS[1:]
)


def _arr(t: tuple[float, ...], shape: tuple[int, ...] | None = None) -> np.ndarray:
    a = np.array(t, dtype=np.float64)
    return a.reshape(shape) if shape else a


class StepOutput:
    """What one step computed. Fields (numpy float64 unless noted): ``f`` [N], ``tau`` (3,)
    [N m], ``U``, ``U_c``, ``eta_hat`` (3,) [m/s^2], ``M_b``, ``M_b_tight`` [m/s^2], ``h``
    [m^2], ``qp_slack`` [m^2/s^2], ``cbf_active`` (bool), ``R_d`` (3, 3), ``Omega_d`` [rad/s],
    ``dOmega_d`` [rad/s^2], ``e_R`` [rad], ``e_Omega``, ``ebar`` [rad/s], ``V_T`` [N m],
    ``e_p`` [m], ``psi_guard`` (bool), ``qp_iter`` (int), ``qp_status`` (str).

    Arrays are built on first access from the float tuples the step produced (fresh copies:
    mutating one does not affect the stack). ``V_T`` is the value used in this step's tau.
    """

    __slots__ = ("_f", "_tau", "_U", "_U_c", "_eta_hat", "_M_b", "_M_b_tight", "_h", "_qp_slack",
                 "cbf_active", "_R_d", "_Omega_d", "_dOmega_d", "_e_R", "_e_Omega", "_ebar",
                 "_V_T", "_e_p", "psi_guard", "qp_iter", "qp_status")

    def __init__(self, f: float, tau: tuple, U: tuple, U_c: tuple, eta_hat: tuple, M_b: float,
                 M_b_tight: float, h: float, qp_slack: float, cbf_active: bool, R_d: tuple,
                 Omega_d: tuple, dOmega_d: tuple, e_R: tuple, e_Omega: tuple, ebar: tuple,
                 V_T: tuple, e_p: tuple, psi_guard: bool, qp_iter: int, qp_status: str) -> None:
        self._f = f
        self._tau = tau
        self._U = U
        self._U_c = U_c
        self._eta_hat = eta_hat
        self._M_b = M_b
        self._M_b_tight = M_b_tight
        self._h = h
        self._qp_slack = qp_slack
        self.cbf_active = cbf_active
        self._R_d = R_d
        self._Omega_d = Omega_d
        self._dOmega_d = dOmega_d
        self._e_R = e_R
        self._e_Omega = e_Omega
        self._ebar = ebar
        self._V_T = V_T
        self._e_p = e_p
        self.psi_guard = psi_guard
        self.qp_iter = qp_iter
        self.qp_status = qp_status

    # scalars
    f = property(lambda self: np.float64(self._f), doc="thrust [N] (24)")
    M_b = property(lambda self: np.float64(self._M_b), doc="observer error bound (20) [m/s^2]")
    M_b_tight = property(lambda self: np.float64(self._M_b_tight), doc="ERRATA tight bound")
    h = property(lambda self: np.float64(self._h), doc="barrier h(s) (40) [m^2]")
    qp_slack = property(lambda self: np.float64(self._qp_slack), doc="B - A U_c [m^2/s^2]")
    # vectors / matrices
    tau = property(lambda self: _arr(self._tau), doc="torque (35) [N m], body FRD")
    U = property(lambda self: _arr(self._U), doc="nominal command (23) [m/s^2]")
    U_c = property(lambda self: _arr(self._U_c), doc="applied command after (43) [m/s^2]")
    eta_hat = property(lambda self: _arr(self._eta_hat), doc="observer estimate (13) [m/s^2]")
    R_d = property(lambda self: _arr(self._R_d, (3, 3)), doc="desired attitude (25)")
    Omega_d = property(lambda self: _arr(self._Omega_d), doc="desired rate (26) [rad/s]")
    dOmega_d = property(lambda self: _arr(self._dOmega_d), doc="(27) [rad/s^2]")
    e_R = property(lambda self: _arr(self._e_R), doc="attitude error (29) [rad]")
    e_Omega = property(lambda self: _arr(self._e_Omega), doc="rate error (30) [rad/s]")
    ebar = property(lambda self: _arr(self._ebar), doc="e_Omega + kr1 e_R (33) [rad/s]")
    V_T = property(lambda self: _arr(self._V_T), doc="RISE integral (36) [N m]")
    e_p = property(lambda self: _arr(self._e_p), doc="position error (21) [m]")

    def as_values(self) -> tuple[Any, ...]:
        """The trace values in ``ROW_KEYS`` order (floats; cbf_active and psi_guard bool,
        qp_iter int, qp_status str): what :meth:`as_row` zips with the keys, without the dict
        (the replay stores one tuple per step)."""
        return ((self._f,) + self._tau + self._U + self._U_c + self._eta_hat + self._Omega_d
                + self._dOmega_d + self._e_R + self._e_Omega + self._ebar + self._V_T + self._e_p
                + tuple(self._R_d) + (self._M_b, self._M_b_tight, self._h, self._qp_slack,
                                      self.cbf_active, self.psi_guard, self.qp_iter,
                                      self.qp_status))

    def as_row(self) -> dict[str, Any]:
        """Flat dict with the docs/INTERFACES.md "Traces" naming (keys: ``ROW_KEYS``)."""
        return dict(zip(ROW_KEYS, self.as_values(), strict=True))

    def __repr__(self) -> str:
        return (f"StepOutput(f={self._f:.6g}, tau={tuple(round(x, 6) for x in self._tau)}, "
                f"cbf_active={self.cbf_active}, qp_status={self.qp_status!r})")


_STATE_ARRAYS = {"z": (3,), "x1": (3, 3), "x2": (3, 3), "x3": (3, 3), "V_T": (3,),
                 "R_d_prev": (3, 3)}


@dataclass(frozen=True, eq=False)
class StackState:
    """The complete internal state of a :class:`ControllerStack` (read-only numpy arrays).

    ``z`` (3,) observer auxiliary [m/s^2]; ``x1, x2, x3`` (3, 3) differentiator states (R_d and
    its first two derivatives); ``V_T`` (3,) RISE integral [N m]; ``R_d_prev`` (3, 3) the last
    R_d (used by the (25) guard); ``t_reset`` [s] the time M_b counts from; ``initialized``.
    """

    z: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    x3: np.ndarray
    V_T: np.ndarray
    R_d_prev: np.ndarray
    t_reset: float
    initialized: bool

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (floats and nested lists); exact round trip via from_dict."""
        d: dict[str, Any] = {k: getattr(self, k).tolist() for k in _STATE_ARRAYS}
        d["t_reset"] = float(self.t_reset)
        d["initialized"] = bool(self.initialized)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StackState:
        """Inverse of :meth:`to_dict`; a missing key or a wrong shape raises QuadlogError."""
        try:
            arrays = {}
            for k, shape in _STATE_ARRAYS.items():
                a = np.array(d[k], dtype=np.float64)
                if a.shape != shape:
                    raise QuadlogError(f"controller state: {k} has shape {a.shape}, "
                                       f"expected {shape}")
                a.setflags(write=False)
                arrays[k] = a
            return cls(t_reset=float(d["t_reset"]), initialized=bool(d["initialized"]),
                       **arrays)
        except KeyError as err:
            raise QuadlogError(f"controller state: missing key {err.args[0]!r}") from None
        except (TypeError, ValueError) as err:
            raise QuadlogError(f"controller state: {err}") from None

    def __eq__(self, other: object) -> bool:
        """Exact (bitwise-value) equality of every field."""
        if not isinstance(other, StackState):
            return NotImplemented
        return (all(np.array_equal(getattr(self, k), getattr(other, k)) for k in _STATE_ARRAYS)
                and self.t_reset == other.t_reset and self.initialized == other.initialized)

    __hash__ = None  # type: ignore[assignment]  # holds arrays: not hashable

    def copy(self) -> StackState:
        """Independent copy (the arrays are read-only, so this is rarely needed)."""
        return StackState.from_dict(self.to_dict())


def _vec(v: Any) -> list[float]:
    """A 3-vector as a list of floats (fast paths: a list of 3 floats, used as it is — the
    stack never keeps or changes its inputs — and float64 arrays of shape (3,))."""
    if type(v) is list and len(v) == 3 and type(v[0]) is type(v[1]) is type(v[2]) is float:
        return v
    if type(v) is np.ndarray and v.shape == (3,):
        return v.tolist()
    a = np.asarray(v, dtype=np.float64)
    if a.size != 3:
        raise ValueError(f"expected a 3-vector, got shape {a.shape}")
    return a.reshape(3).tolist()


def _mat(M: Any) -> list[float]:
    """A 3x3 matrix as 9 floats, row-major (a flat list of 9 floats is used as it is)."""
    if type(M) is list and len(M) == 9 and all(type(x) is float for x in M):
        return M
    if type(M) is np.ndarray and M.shape == (3, 3):
        return M.ravel().tolist()
    a = np.asarray(M, dtype=np.float64)
    if a.size != 9:
        raise ValueError(f"expected a 3x3 matrix, got shape {a.shape}")
    return a.reshape(9).tolist()


_I9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_Z9 = (0.0,) * 9


class ControllerStack:
    """The controller of the paper, one implementation for the simulator and for replay.

    >>> stack = ControllerStack(load_config())
    >>> stack.reset(s, e_v, R, t=0.0)
    >>> out = stack.step(t, dt, s, e_v, R, Omega)   # -> StepOutput; out.f, out.tau, ...
    """

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        c, v = cfg.controller, cfg.vehicle
        self._m, self._g = float(v.m), float(v.g)
        self._J = tuple(float(x) for row in v.J for x in row)
        self._alpha = c.alpha
        self._b1, self._b2, self._kp, self._kv = c.b1, c.b2, c.kp, c.kv
        self._kx = (c.kx1, c.kx2, c.kx3)
        self._kr1, self._kr2, self._kr3 = c.kr1, c.kr2, c.kr3
        self._beta, self._rise_sign = c.beta, int(c.rise_sign)
        self._k1, self._k2, self._gamma = c.k1, c.k2, c.gamma
        self._s_d = tuple(float(x) for x in c.s_d)
        self._psi_d = c.psi_d
        self._eta2, self._E0 = c.eta_dot_bound, c.eta_err0_bound
        self._use_tight = c.mb_bound == "tight"
        self._mode = "apf" if c.apf else ("cbf" if c.cbf else "off")
        self._apf = (c.apf_gain, c.apf_influence)
        self._exact = c.scheme == "exact"
        self._nsub = int(c.exact_substeps)
        self._psi_tol = float(c.psi_guard_tol)
        self._osqp: _cbf.OsqpCbfSolver | None = None
        if c.qp_solver == "osqp" and self._mode == "cbf":
            self._osqp = _cbf.OsqpCbfSolver()
        self._clear()

    def _clear(self) -> None:
        self._z: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._x1: tuple[float, ...] = _I9
        self._x2: tuple[float, ...] = _Z9
        self._x3: tuple[float, ...] = _Z9
        self._VT: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._Rd_prev: tuple[float, ...] | None = None
        self._t_reset = 0.0
        self._initialized = False

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> StackState:
        """A frozen snapshot of every internal integrator (see :class:`StackState`)."""
        def ro(t: tuple[float, ...], shape: tuple[int, ...]) -> np.ndarray:
            a = np.array(t, dtype=np.float64).reshape(shape)
            a.setflags(write=False)
            return a
        Rd = self._Rd_prev if self._Rd_prev is not None else _I9
        return StackState(z=ro(self._z, (3,)), x1=ro(self._x1, (3, 3)), x2=ro(self._x2, (3, 3)),
                          x3=ro(self._x3, (3, 3)), V_T=ro(self._VT, (3,)),
                          R_d_prev=ro(Rd, (3, 3)), t_reset=float(self._t_reset),
                          initialized=bool(self._initialized))

    def set_state(self, state: StackState) -> None:
        """Restore a snapshot taken with :attr:`state` (continuation is bit-identical)."""
        self._z = tuple(np.asarray(state.z, dtype=np.float64).tolist())
        self._x1 = tuple(np.asarray(state.x1, dtype=np.float64).ravel().tolist())
        self._x2 = tuple(np.asarray(state.x2, dtype=np.float64).ravel().tolist())
        self._x3 = tuple(np.asarray(state.x3, dtype=np.float64).ravel().tolist())
        self._VT = tuple(np.asarray(state.V_T, dtype=np.float64).tolist())
        self._Rd_prev = (tuple(np.asarray(state.R_d_prev, dtype=np.float64).ravel().tolist())
                         if state.initialized else None)
        self._t_reset = float(state.t_reset)
        self._initialized = bool(state.initialized)

    @property
    def initialized(self) -> bool:
        return self._initialized

    # ------------------------------------------------------------------ reset
    def reset(self, s: Any, e_v: Any, R: Any, t: float = 0.0) -> None:
        """ERRATA initial values: z = -alpha e_v, x1 = R_d(0), x2 = x3 = 0, V_T = 0; M_b's
        clock starts at ``t`` [s]. R_d(0) comes from steps 1-3 at these inputs."""
        sv, ev, Rm = _vec(s), _vec(e_v), _mat(R)
        self._check(sv, ev, Rm, (0.0, 0.0, 0.0), t, 0.0)
        a = self._alpha
        self._z = (-a * ev[0], -a * ev[1], -a * ev[2])
        self._t_reset = float(t)
        self._Rd_prev = None
        self._VT = (0.0, 0.0, 0.0)
        eta = _obs.eta_hat(self._z, ev, a)  # = 0 by construction
        _, U_c, *_ = self._outer(t, sv, ev, eta)
        Rd, _ = _ref.desired_attitude(U_c, self._psi_d, None, self._psi_tol)
        self._x1, self._x2, self._x3 = tuple(Rd), _Z9, _Z9
        self._Rd_prev = Rd
        self._initialized = True

    # ------------------------------------------------------------------ step
    def _check(self, s: list[float], e_v: list[float], R: list[float], Om: Any, t: float,
               dt: float) -> None:
        tot = sum(s) + sum(e_v) + sum(R) + Om[0] + Om[1] + Om[2] + t + dt
        if not math.isfinite(tot):
            raise QuadlogError(f"controller input is not finite at t = {t!r} s "
                               "(NaN or inf in s, e_v, R, Omega, t or dt)")
        if dt < 0.0:
            raise QuadlogError(f"controller period dt = {dt!r} s is negative at t = {t!r} s")

    def _outer(self, t: float, s: list[float], e_v: list[float], eta: tuple
               ) -> tuple[tuple, tuple, tuple, float, float, float, float, bool, int, str]:
        """Step 2: U (23), M_b (20), h (40), safety layer -> U_c."""
        e_p = _pbvs.position_error(s, self._s_d)
        U = _pbvs.nominal_U(e_p, e_v, eta, self._b1, self._b2, self._kp, self._kv, self._g)
        tr = t - self._t_reset
        Mb = _obs.M_b_paper(tr, self._alpha, self._eta2, self._E0)
        Mbt = _obs.M_b_tight(tr, self._alpha, self._eta2, self._E0)
        a_z, B = _cbf.cbf_constraint(s, e_v, eta, Mbt if self._use_tight else Mb,
                                     self._k1, self._k2, self._gamma, self._g)
        mode = self._mode
        it = 0
        if mode == "cbf":
            if self._osqp is None:
                U_c, active, slack, status = _cbf.solve_closed_form(U, a_z, B)
            else:
                U_c, active, slack, status, it = self._osqp.solve(U, a_z, B)
        elif mode == "apf":
            U_c = (U[0], U[1], U[2] + apf_accel_z(s[2], self._apf[0], self._apf[1]))
            active, slack, status = False, B - a_z * U_c[2], "apf"
        else:
            U_c, active, slack, status = U, False, B - a_z * U[2], "off"
        return e_p, U_c, U, Mb, Mbt, B, slack, active, it, status

    def step(self, t: float, dt: float, s: Any, e_v: Any, R: Any, Omega: Any, *,
             U_applied: Any = None) -> StepOutput:
        """One controller step at time ``t`` [s] covering the period ``dt`` [s] (ERRATA order).

        s [m], e_v [m/s] in the world frame (z down), R (3, 3) body FRD -> world, Omega [rad/s]
        body. Returns a :class:`StepOutput`; f and tau are what the vehicle should apply now.

        ``U_applied`` (optional, [m/s^2], world): the outer-loop command that was actually
        applied over this period, when it is not this step's U_c — e.g. a replay of logged
        commands, U_applied = -(f_log / m) R e3. The observer (13) is then driven by it (ERRATA
        (13)); everything else is unchanged. Works with both schemes.
        """
        sv, ev, Rm, Om = _vec(s), _vec(e_v), _mat(R), _vec(Omega)
        self._check(sv, ev, Rm, Om, t, dt)
        if not self._initialized:
            self.reset(s, e_v, R, t)
        a = self._alpha
        # 1. (13)
        eta = _obs.eta_hat(self._z, ev, a)
        # 2. (23), (20), (43)
        e_p, U_c, U, Mb, Mbt, _B, slack, active, it, status = self._outer(t, sv, ev, eta)
        h = _cbf.barrier_h(sv, self._gamma)
        # 3. (24), (25)
        f = _pbvs.thrust(U_c, Rm, self._m)
        Rd, guard = _ref.desired_attitude(U_c, self._psi_d, self._Rd_prev, self._psi_tol)
        # 4. (26)-(27) from the differentiator's current x2, x3
        Od, dOd = _ref.desired_rates(Rd, self._x2, self._x3)
        # 5. (29)-(35)
        VT = self._VT
        tau, e_R, e_O, eb = _att.rise_control(Rm, Rd, Om, Od, dOd, VT, self._J,
                                              self._kr1, self._kr2, self._kr3)
        # 6. integrators, with this step's values
        kx1, kx2, kx3 = self._kx
        U_obs = U_c if U_applied is None else _vec(U_applied)
        if self._exact:
            self._z = _obs.z_step_exact(self._z, ev, U_obs, a, self._g, dt)
            if self._nsub > 1:
                self._x1, self._x2, self._x3 = _lev.levant_step_substeps(
                    self._x1, self._x2, self._x3, Rd, kx1, kx2, kx3, dt, self._nsub)
            else:
                self._x1, self._x2, self._x3 = _lev.levant_step_euler(
                    self._x1, self._x2, self._x3, Rd, kx1, kx2, kx3, dt)
        else:
            self._z = _obs.z_step_euler(self._z, ev, U_obs, a, self._g, dt)
            self._x1, self._x2, self._x3 = _lev.levant_step_euler(
                self._x1, self._x2, self._x3, Rd, kx1, kx2, kx3, dt)
        self._VT = _att.V_T_step(VT, eb, self._kr2, self._kr3, self._beta, self._rise_sign, dt)
        self._Rd_prev = Rd
        return StepOutput(f, tau, U, U_c, eta, Mb, Mbt, h, slack, active, Rd, Od, dOd, e_R, e_O,
                          eb, VT, e_p, guard, it, status)

    def step_arrays(self, t: Any, dt: Any, s: Any, e_v: Any, R: Any, Omega: Any
                    ) -> dict[str, np.ndarray]:
        """Run :meth:`step` over N rows of inputs — t (N,), dt (N,) or a scalar, s (N, 3),
        e_v (N, 3), R (N, 3, 3), Omega (N, 3) — and return the trace columns
        (``ROW_KEYS`` -> arrays of length N; bools as bool arrays, qp_status as object)."""
        t = np.asarray(t, dtype=np.float64)
        n = t.shape[0]
        dt_a = np.broadcast_to(np.asarray(dt, dtype=np.float64), (n,))
        s_l = np.asarray(s, dtype=np.float64).reshape(n, 3).tolist()
        ev_l = np.asarray(e_v, dtype=np.float64).reshape(n, 3).tolist()
        R_a = np.asarray(R, dtype=np.float64).reshape(n, 9).tolist()
        Om_l = np.asarray(Omega, dtype=np.float64).reshape(n, 3).tolist()
        t_l, dt_l = t.tolist(), dt_a.tolist()
        rows = [self.step(t_l[i], dt_l[i], s_l[i], ev_l[i], [R_a[i][0:3], R_a[i][3:6],
                          R_a[i][6:9]], Om_l[i]).as_row() for i in range(n)]
        out: dict[str, np.ndarray] = {}
        for k in ROW_KEYS:
            col = [r[k] for r in rows]
            if k in ("cbf_active", "psi_guard"):
                out[k] = np.array(col, dtype=bool)
            elif k == "qp_iter":
                out[k] = np.array(col, dtype=np.int64)
            elif k == "qp_status":
                out[k] = np.array(col, dtype=object)
            else:
                out[k] = np.array(col, dtype=np.float64)
        return out
