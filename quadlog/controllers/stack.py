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

Speed: the step is compiled (quadlog.controllers.kernel, on flat float arrays; the laws of
this package compiled inside it); StepOutput keeps the step's output array and builds the
fields only when one is read. The state is explicit (:class:`StackState`): copy it, save it
(``to_dict``), restore it (``set_state``) and the continuation is bit-identical.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.config import Config
from quadlog.controllers import cbf_qp as _cbf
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


_NF = len(ROW_KEYS) - 4  # the float columns; then cbf_active, psi_guard, qp_iter, qp_status
_O_SLICES = {"tau": (1, 4), "U": (4, 7), "U_c": (7, 10), "eta_hat": (10, 13), "Omega_d": (13, 16),
             "dOmega_d": (16, 19), "e_R": (19, 22), "e_Omega": (22, 25), "ebar": (25, 28),
             "V_T": (28, 31), "e_p": (31, 34)}


def _vec_field(name: str, doc: str) -> property:
    i, j = _O_SLICES[name]
    return property(lambda self: self._o[i:j].copy(), doc=doc)


class StepOutput:
    """What one step computed. Fields (numpy float64 unless noted): ``f`` [N], ``tau`` (3,)
    [N m], ``U``, ``U_c``, ``eta_hat`` (3,) [m/s^2], ``M_b``, ``M_b_tight`` [m/s^2], ``h``
    [m^2], ``qp_slack`` [m^2/s^2], ``cbf_active`` (bool), ``R_d`` (3, 3), ``Omega_d`` [rad/s],
    ``dOmega_d`` [rad/s^2], ``e_R`` [rad], ``e_Omega``, ``ebar`` [rad/s], ``V_T`` [N m],
    ``e_p`` [m], ``psi_guard`` (bool), ``qp_iter`` (int), ``qp_status`` (str).

    Built from the step's output array (``ROW_KEYS`` order, quadlog.controllers.kernel); each
    field read is a fresh copy (mutating one does not affect the stack). ``V_T`` is the value
    used in this step's tau.
    """

    __slots__ = ("_o", "qp_status")

    def __init__(self, o: np.ndarray, qp_status: str) -> None:
        self._o = o
        self.qp_status = qp_status

    # scalars
    f = property(lambda self: np.float64(self._o[0]), doc="thrust [N] (24)")
    M_b = property(lambda self: np.float64(self._o[43]), doc="observer error bound (20) [m/s^2]")
    M_b_tight = property(lambda self: np.float64(self._o[44]), doc="ERRATA tight bound")
    h = property(lambda self: np.float64(self._o[45]), doc="barrier h(s) (40) [m^2]")
    qp_slack = property(lambda self: np.float64(self._o[46]), doc="B - A U_c [m^2/s^2]")
    cbf_active = property(lambda self: bool(self._o[47] != 0.0), doc="the CBF changed U")
    psi_guard = property(lambda self: bool(self._o[48] != 0.0), doc="the (25) guard engaged")
    qp_iter = property(lambda self: int(self._o[49]), doc="OSQP iterations (0: closed form)")
    # vectors / matrices
    tau = _vec_field("tau", "torque (35) [N m], body FRD")
    U = _vec_field("U", "nominal command (23) [m/s^2]")
    U_c = _vec_field("U_c", "applied command after (43) [m/s^2]")
    eta_hat = _vec_field("eta_hat", "observer estimate (13) [m/s^2]")
    R_d = property(lambda self: self._o[34:43].reshape(3, 3).copy(), doc="desired attitude (25)")
    Omega_d = _vec_field("Omega_d", "desired rate (26) [rad/s]")
    dOmega_d = _vec_field("dOmega_d", "(27) [rad/s^2]")
    e_R = _vec_field("e_R", "attitude error (29) [rad]")
    e_Omega = _vec_field("e_Omega", "rate error (30) [rad/s]")
    ebar = _vec_field("ebar", "e_Omega + kr1 e_R (33) [rad/s]")
    V_T = _vec_field("V_T", "RISE integral (36) [N m]")
    e_p = _vec_field("e_p", "position error (21) [m]")

    def as_values(self) -> tuple[Any, ...]:
        """The trace values in ``ROW_KEYS`` order (floats; cbf_active and psi_guard bool,
        qp_iter int, qp_status str): what :meth:`as_row` zips with the keys, without the dict
        (the replay stores one tuple per step)."""
        v = self._o.tolist()
        return (*v[:_NF], v[47] != 0.0, v[48] != 0.0, int(v[49]), self.qp_status)

    def as_row(self) -> dict[str, Any]:
        """Flat dict with the docs/INTERFACES.md "Traces" naming (keys: ``ROW_KEYS``)."""
        return dict(zip(ROW_KEYS, self.as_values(), strict=True))

    def __repr__(self) -> str:
        o = self._o
        return (f"StepOutput(f={o[0]:.6g}, tau={tuple(round(x, 6) for x in o[1:4].tolist())}, "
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


def _put3(X: np.ndarray, i: int, v: Any, what: str) -> None:
    """A 3-vector into X[i:i+3] (lists, tuples, arrays)."""
    if type(v) is np.ndarray and v.size == 3:
        X[i:i + 3] = v.reshape(3)
        return
    try:
        if len(v) == 3:
            X[i], X[i + 1], X[i + 2] = v
            return
    except TypeError:
        pass
    a = np.asarray(v, dtype=np.float64)
    if a.size != 3:
        raise ValueError(f"expected a 3-vector for {what}, got shape {a.shape}")
    X[i:i + 3] = a.reshape(3)


def _put9(X: np.ndarray, i: int, M: Any) -> None:
    """A 3x3 matrix into X[i:i+9], row-major (arrays, nested or flat sequences)."""
    if type(M) is np.ndarray and M.shape == (3, 3):
        X[i:i + 9] = M.reshape(9)
        return
    if type(M) in (list, tuple) and len(M) == 9:
        X[i:i + 9] = M
        return
    a = np.asarray(M, dtype=np.float64)
    if a.size != 9:
        raise ValueError(f"expected a 3x3 matrix, got shape {a.shape}")
    X[i:i + 9] = a.reshape(9)


def ro_eye() -> np.ndarray:
    """A read-only identity (the R_d_prev of a stack that has no previous R_d)."""
    a = np.eye(3)
    a.setflags(write=False)
    return a


class ControllerStack:
    """The controller of the paper, one implementation for the simulator and for replay.

    >>> stack = ControllerStack(load_config())
    >>> stack.reset(s, e_v, R, t=0.0)
    >>> out = stack.step(t, dt, s, e_v, R, Omega)   # -> StepOutput; out.f, out.tau, ...

    The step is compiled (quadlog.controllers.kernel); with ``controller.qp_solver = "osqp"``
    the QP (43) is solved here in Python between the kernel's two halves.
    """

    def __init__(self, cfg: Config) -> None:
        from quadlog.controllers import kernel as _k

        self._k = _k
        self.cfg = cfg
        c = cfg.controller
        self.P = _k.params(cfg)
        self.S = _k.new_state()
        self._X = np.zeros(_k.NX)
        self._W = np.zeros(_k.NW)
        self._osqp: _cbf.OsqpCbfSolver | None = None
        if c.qp_solver == "osqp" and not c.apf and c.cbf:
            self._osqp = _cbf.OsqpCbfSolver()
        self._announced = False  # the compiling notice, at the first compiled call

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> StackState:
        """A frozen snapshot of every internal integrator (see :class:`StackState`)."""
        k, S = self._k, self.S

        def ro(i: int, shape: tuple[int, ...]) -> np.ndarray:
            n = int(np.prod(shape))
            a = S[i:i + n].reshape(shape).copy()
            a.setflags(write=False)
            return a
        init = bool(S[k.S_INIT] != 0.0)
        Rd = ro(k.S_RDP, (3, 3)) if S[k.S_HASPREV] != 0.0 else ro_eye()
        return StackState(z=ro(k.S_Z, (3,)), x1=ro(k.S_X1, (3, 3)), x2=ro(k.S_X2, (3, 3)),
                          x3=ro(k.S_X3, (3, 3)), V_T=ro(k.S_VT, (3,)), R_d_prev=Rd,
                          t_reset=float(S[k.S_TRESET]), initialized=init)

    def set_state(self, state: StackState) -> None:
        """Restore a snapshot taken with :attr:`state` (continuation is bit-identical)."""
        k, S = self._k, self.S
        S[k.S_Z:k.S_Z + 3] = np.asarray(state.z, dtype=np.float64).reshape(3)
        S[k.S_X1:k.S_X1 + 9] = np.asarray(state.x1, dtype=np.float64).reshape(9)
        S[k.S_X2:k.S_X2 + 9] = np.asarray(state.x2, dtype=np.float64).reshape(9)
        S[k.S_X3:k.S_X3 + 9] = np.asarray(state.x3, dtype=np.float64).reshape(9)
        S[k.S_VT:k.S_VT + 3] = np.asarray(state.V_T, dtype=np.float64).reshape(3)
        init = bool(state.initialized)
        S[k.S_RDP:k.S_RDP + 9] = (np.asarray(state.R_d_prev, dtype=np.float64).reshape(9)
                                  if init else np.eye(3).reshape(9))
        S[k.S_HASPREV] = 1.0 if init else 0.0
        S[k.S_TRESET] = float(state.t_reset)
        S[k.S_INIT] = 1.0 if init else 0.0

    @property
    def initialized(self) -> bool:
        return bool(self.S[self._k.S_INIT] != 0.0)

    # ------------------------------------------------------------------ inputs
    def _inputs(self, s: Any, e_v: Any, R: Any, Omega: Any, U_applied: Any = None
                ) -> np.ndarray:
        k, X = self._k, self._X
        _put3(X, k.X_S, s, "s")
        _put3(X, k.X_EV, e_v, "e_v")
        _put9(X, k.X_R, R)
        _put3(X, k.X_OM, Omega, "Omega")
        if U_applied is not None:
            _put3(X, k.X_UA, U_applied, "U_applied")
        return X

    def _raise(self, code: int, t: float, dt: float) -> None:
        if code == 1:
            raise QuadlogError(f"controller input is not finite at t = {t!r} s "
                               "(NaN or inf in s, e_v, R, Omega, t or dt)")
        raise QuadlogError(f"controller period dt = {dt!r} s is negative at t = {t!r} s")

    def _qp(self, O: np.ndarray) -> str:
        """The OSQP solve of (43) on the kernel's step_pre output (self._W); its U_c, active,
        slack and iterations into O (where the kernel's post half reads them); the status."""
        k, W = self._k, self._W
        assert self._osqp is not None
        U = (float(W[k.W_U]), float(W[k.W_U + 1]), float(W[k.W_U + 2]))
        U_c, active, slack, status, it = self._osqp.solve(U, float(W[k.W_AZ]), float(W[k.W_B]))
        O[k.O_UC:k.O_UC + 3] = U_c
        O[k.O_ACTIVE], O[k.O_SLACK], O[k.O_ITER] = float(active), slack, it
        return status

    def _call(self, op: int, t: float, dt: float, X: np.ndarray, use_ua: bool, O: np.ndarray
              ) -> None:
        if not self._announced:  # here, not when built: a loop may use P and S itself
            from quadlog._jit import compiling_notice

            compiling_notice(self._k.call)
            self._announced = True
        code = self._k.call(op, self.P, self.S, t, dt, X, use_ua, self._W, O)
        if code:
            self._raise(code, t, dt)

    # ------------------------------------------------------------------ reset
    def reset(self, s: Any, e_v: Any, R: Any, t: float = 0.0) -> None:
        """ERRATA initial values: z = -alpha e_v, x1 = R_d(0), x2 = x3 = 0, V_T = 0; M_b's
        clock starts at ``t`` [s]. R_d(0) comes from steps 1-3 at these inputs."""
        k = self._k
        X = self._inputs(s, e_v, R, (0.0, 0.0, 0.0))
        t = float(t)
        O = np.zeros(k.NO)
        if self._osqp is None:
            self._call(k.OP_RESET, t, 0.0, X, False, O)
            return
        self._call(k.OP_RESET_PRE, t, 0.0, X, False, O)
        self._qp(O)
        self._call(k.OP_RESET_POST, t, 0.0, X, False, O)

    # ------------------------------------------------------------------ step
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
        k = self._k
        X = self._inputs(s, e_v, R, Omega, U_applied)
        t, dt = float(t), float(dt)
        O = np.empty(k.NO)
        use_ua = U_applied is not None
        if self._osqp is None:
            self._call(k.OP_STEP, t, dt, X, use_ua, O)
            return StepOutput(O, _cbf.STATUS_TEXT[int(O[k.O_STATUS])])
        self._call(k.OP_CHECK, t, dt, X, use_ua, O)
        if not self.initialized:
            self.reset(X[0:3].copy(), X[3:6].copy(), X[6:15].copy(), t)
        self._call(k.OP_STEP_PRE, t, dt, X, use_ua, O)
        status = self._qp(O)
        self._call(k.OP_STEP_POST, t, dt, X, use_ua, O)
        return StepOutput(O, status)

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
