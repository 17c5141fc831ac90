"""The re-flight: the simulator's plant flown by a controller from a config, closed loop, on
a recorded flight's reconstructed disturbances, target and initial state.

One re-flight (:func:`reflight`) takes a :class:`ReflightInputs` (what the reconstruction of
a log gives, quadlog.whatif.reconstruct; :func:`inputs_from_reconstruction`) and a Config:

* the plant is :class:`quadlog.sim.plant.QuadPlant` (4a)-(4d), the simulator's RK4 with the
  wrench held over each controller period and steps <= 1/plant_hz (1 kHz: ERRATA "Sample
  rate"), started from the reconstructed state (p, v, R, Omega) at the first command stamp;
* its disturbances are the reconstructed d_f(t) [m/s^2] (world) and d_tau(t) [N m] (body),
  through the plant's ``dist(t, px, py, pz, R9)`` (time only: the counterfactual assumes the
  disturbances do not depend on the state; one that does, like the landing scenario's fan, is
  carried along the logged path);
* the controller is the one :class:`quadlog.controllers.stack.ControllerStack`, built from the
  config, stepped at the log's command stamps: t = seconds since the first stamp, dt = the
  period to the next stamp (the last reuses the previous one), as the replay does;
* what the controller sees (``estimator``):

  - ``"replayed-error"`` (default): the re-flown truth plus the flight's estimation error at
    each stamp (logged estimate minus mocap truth of s and e_v; of R and Omega too when the
    reconstruction gives the IMU's error), so a counterfactual controller is given the same
    errors the flown one had;
  - ``"ideal"``: the re-flown truth;
  - ``"vision"``: the tag rendered from the re-flown pose with the simulator's camera
    (quadlog.vision.render) at the camera rate, the real detection and the onboard Kalman
    filter (quadlog.estimation.onboard, the simulator's and the replay's), IMU from the
    re-flown truth; slower;

* the actuators: :func:`actuator_model`, the simulator's quad-X mixer with the per-motor limits
  of the config's [vehicle] and PX4's sequential desaturation (quadlog.sim.plant.QuadXMixer),
  then, with ``vehicle.motor_lag``, the motors' first-order lag (quadlog.sim.plant.MotorLag,
  flown by ``QuadPlant.advance_motors`` as the simulator does). Whether the limits clip the
  applied wrench is ``actuator_limits``; in either case each step says whether the commanded
  wrench was outside the limits (``saturated``).

Divergence (:class:`DivergenceRule`): ||e_R|| > pi/2 continuously for 0.5 s, a true position
error ||s - s_d|| beyond 10 m, or a non-finite state stop the run; it is marked ``diverged``
with the time, and the rows before are kept.

Pure numpy (no I/O library): rendering and detection are imported lazily for ``vision``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import pandas as pd

from quadlog.config import Config
from quadlog.errors import QuadlogError, UsageError
from quadlog.sim.plant import DistArrays, DistFn, MotorLag, QuadPlant, QuadXMixer
from quadlog.whatif.columns import Columns, LazyFrame

ESTIMATORS = ("replayed-error", "ideal", "vision")

#: what an actuator model returns: (applied f [N], applied tau [N m], outside the limits)
Actuate = Callable[[float, Sequence[float]], tuple[float, tuple[float, float, float], bool]]


@dataclass(frozen=True)
class DivergenceRule:
    """When a re-flight counts as diverged: ||e_R|| > ``attitude_rad`` for ``attitude_for_s``
    without a break, or ||s_true - s_d|| > ``position_m``."""

    attitude_rad: float = math.pi / 2
    attitude_for_s: float = 0.5
    position_m: float = 10.0


@dataclass
class ReflightInputs:
    """What one re-flight needs (from the reconstruction of a log), at the N command stamps.

    ``stamps_ns`` (N,) int64 sorted unique command stamps; ``p0, v0`` (3,) [m, m/s] world,
    ``R0`` (3, 3) body FRD -> world, ``omega0`` (3,) [rad/s] body: the state at stamps_ns[0];
    ``p_t, v_t`` (N, 3) the target's position and velocity; ``dist`` the plant's disturbance
    function (time in seconds since stamps_ns[0]); ``dist_time_only``: it ignores the attitude;
    ``s_err, e_v_err`` (N, 3) the flight's estimation error (estimate - truth) of s and e_v;
    ``R_err`` (N, 3, 3) the IMU attitude error as a body rotation (R_imu = R_true R_err) and
    ``omega_err`` (N, 3) its rate error [rad/s], or None; ``log_ns`` (N,) the log time of each
    stamp (the overlay's timeline); ``R_t`` (N, 3, 3) the target's attitude (vision only).
    """

    stamps_ns: np.ndarray
    p0: np.ndarray
    v0: np.ndarray
    R0: np.ndarray
    omega0: np.ndarray
    p_t: np.ndarray
    v_t: np.ndarray
    dist: DistFn | None = None
    dist_time_only: bool = True
    s_err: np.ndarray | None = None
    e_v_err: np.ndarray | None = None
    R_err: np.ndarray | None = None
    omega_err: np.ndarray | None = None
    log_ns: np.ndarray | None = None
    R_t: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)
    #: (t_s (M,), D (M, 6)): the disturbance as the piecewise-linear interpolation of D on
    #: these knots with the ends held (quadlog.whatif.reconstruct.disturbance_fn's); when
    #: given, the re-flight flies :class:`KnotDist` on them (the same numbers without a
    #: search per call) and ``dist`` is not used
    dist_knots: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n(self) -> int:
        return int(np.asarray(self.stamps_ns).shape[0])


@dataclass
class Reflight:
    """One re-flown run: ``traces`` (one row per command stamp flown, trace column names as
    the replay's where they mean the same, docs/INTERFACES.md "Traces"), ``status`` "ok" or
    "diverged", ``diverged_t_s`` (time since the first stamp when the run was stopped),
    ``diverged_detail`` and notes."""

    name: str
    estimator: str
    #: a DataFrame when read; held as the loop's arrays (quadlog.whatif.columns) until then
    traces: pd.DataFrame = LazyFrame()
    status: str = "ok"
    diverged_t_s: float | None = None
    diverged_detail: str | None = None
    n_planned: int = 0
    actuator_limits: bool = True
    notes: list[str] = field(default_factory=list)


#: one disturbance value: d_f x, y, z [m/s^2, world], d_tau x, y, z [N m, body]
_D6 = tuple[float, float, float, float, float, float]


class KnotDist:
    """The piecewise-linear disturbance of quadlog.whatif.reconstruct.disturbance_fn (linear
    in t between the knots, the end values held outside), evaluated with a cursor instead of a
    bisection: the plant asks for non-decreasing times within a re-flight (the RK4 stage times
    of each advance at once through :meth:`at_times`, then the acceleration at the step's
    start), so the cursor only moves forward; an earlier time restarts it. The formula is the
    same, so are the floats (tested)."""

    def __init__(self, t_s: np.ndarray, D: np.ndarray) -> None:
        self.ts = np.asarray(t_s, dtype=np.float64).tolist()
        self.D = np.asarray(D, dtype=np.float64).reshape(len(self.ts), 6).tolist()
        self.n = len(self.ts)
        self.j = 0
        self.first = cast(_D6, tuple(self.D[0]))
        self.last = cast(_D6, tuple(self.D[-1]))
        self._arrays: Any = None

    def arrays(self) -> Any:
        """The compiled form (quadlog.sim.dynamics: the knots), what the plant flies."""
        from quadlog.sim import dynamics as _dyn

        if self._arrays is None:  # built once: every run of a sweep flies the same knots
            z = _dyn.no_dist()
            self._arrays = _dyn.DistArrays(
                np.asarray(self.ts, dtype=np.float64),
                np.asarray(self.D, dtype=np.float64).reshape(self.n, 6), z.tab, z.harm,
                z.fan, True)
        return self._arrays

    def __call__(self, t: float, px: float, py: float, pz: float, R9: Any) -> _D6:
        return self.at_times((t,))[0]

    def at_times(self, times: Sequence[float]) -> list[_D6]:
        """The values at sorted times (the plant's fused RK4 asks for all the stage times of
        one advance at once; :meth:`__call__` is this for one time)."""
        ts, D = self.ts, self.D
        t_first, t_last = ts[0], ts[-1]
        j = self.j
        lo, hi = ts[j], ts[j + 1]
        out: list[_D6] = []
        for t in times:
            if not (lo <= t < hi):
                if t <= t_first:
                    out.append(self.first)
                    continue
                if t >= t_last:
                    out.append(self.last)
                    continue
                if t < lo:
                    j = 0
                while t >= ts[j + 1]:
                    j += 1
                lo, hi = ts[j], ts[j + 1]
                self.j = j
            u = (t - lo) / (hi - lo)
            a = D[j]
            b = D[j + 1]
            out.append((a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]),
                        a[2] + u * (b[2] - a[2]), a[3] + u * (b[3] - a[3]),
                        a[4] + u * (b[4] - a[4]), a[5] + u * (b[5] - a[5])))
        return out


def actuator_model(cfg: Config, limits: bool = True) -> Actuate:
    """The vehicle's actuators as one function ``(f, tau) -> (f_applied, tau_applied,
    saturated)``: the quad-X mixer with per-motor thrusts in [motor_thrust_min,
    motor_thrust_max] and PX4's sequential desaturation (:class:`quadlog.sim.plant.QuadXMixer`,
    the simulator's); ``saturated`` says the commanded wrench was outside the limits. With
    ``limits`` False the command is applied as it is (the paper's simulations) and
    ``saturated`` still says whether the motors could have produced it. The motors' lag, when
    the config has it, is applied after this function, in :func:`reflight`. (The re-flight's
    compiled loop applies the same compiled mixer, quadlog.sim.dynamics.saturate.)"""
    mixer = QuadXMixer(cfg.vehicle)

    def act(f: float, tau: Sequence[float]) -> tuple[float, tuple[float, float, float], bool]:
        fa, ta, sat = mixer.saturate(f, tau)
        if limits:
            return fa, ta, sat
        return float(f), (float(tau[0]), float(tau[1]), float(tau[2])), sat

    return act


#: the state columns of the traces, in row order after stamp_ns, t_s, log_ns
_STATE_COLS = ([f"p_vehicle_{a}" for a in "xyz"] + [f"v_vehicle_{a}" for a in "xyz"]
               + [f"R_{i}{j}" for i in range(3) for j in range(3)]
               + [f"Omega_true_{a}" for a in "xyz"] + [f"Omega_{a}" for a in "xyz"]
               + [f"p_target_{a}" for a in "xyz"] + [f"s_true_{a}" for a in "xyz"]
               + [f"e_v_true_{a}" for a in "xyz"] + [f"s_{a}" for a in "xyz"]
               + [f"e_v_{a}" for a in "xyz"] + ["f_applied"]
               + [f"tau_applied_{a}" for a in "xyz"] + [f"accel_{a}" for a in "xyz"]
               + ["dt_s"])


def _rows3(a: np.ndarray | None, n: int, what: str, notes: list[str]) -> np.ndarray:
    """(N, 3) float64; None -> zeros; non-finite rows -> zero with a note."""
    if a is None:
        return np.zeros((n, 3))
    x = np.asarray(a, dtype=np.float64).reshape(n, 3)
    bad = np.asarray(~np.isfinite(x).all(axis=1), dtype=bool)
    if bad.any():
        notes.append(f"{int(bad.sum())} steps without a {what} (no estimate or no truth there): "
                     "replayed as zero error")
        x = np.where(bad[:, None], 0.0, x)
    return np.ascontiguousarray(x)


_A = np.ndarray
_Arrs = tuple[_A, _A, _A, _A, _A, _A, _A, _A, _A, _A, _A]


@dataclass
class _Prepared:
    """What a re-flight flies that depends on the inputs alone, not on the config: the stamps'
    times and periods, the plant's sub-steps to each stamp, the per-stamp target and
    estimation errors as float64 arrays, the disturbance (its compiled knots). Built once per
    ReflightInputs, estimator and plant rate (:func:`_prepared`), shared by every run of a
    what-if or a sweep."""

    stamps: np.ndarray
    t_l: list[float]
    dts: list[float]
    arrs: _Arrs  # t, dt, nsub, hsub, toff, PT, VT, SE, VE, RE, OE
    has_re: bool
    has_oe: bool
    dist: Any
    D: DistArrays | None  # the disturbance's compiled arrays (None: a Python function)
    notes: list[str]


def _split_all(t: np.ndarray, max_step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(n, h) of QuadPlant._split for every stamp k >= 1 (from t[k-1] to t[k]; 0, 0 when the
    stamp is not ahead): the same floats, n = max(1, ceil(span / max_step - 1e-9)) and
    h = span / n, element-wise."""
    span = np.diff(t)
    n = np.maximum(1.0, np.ceil(span / max_step_s - 1e-9))
    ok = span > 0.0
    nsub = np.zeros(len(t), dtype=np.int64)
    hsub = np.zeros(len(t))
    nsub[1:] = np.where(ok, n, 0.0).astype(np.int64)
    hsub[1:] = np.where(ok, span / n, 0.0)
    return nsub, hsub


def _prepared(inp: ReflightInputs, estimator: str, plant_hz: float) -> _Prepared:
    """The inputs' part of a re-flight (:class:`_Prepared`), kept on ``inp`` for the next run
    with the same estimator and plant rate (a new array given to a field starts afresh; the
    arrays are not to be changed in place between runs)."""
    key = (estimator, plant_hz, *(id(getattr(inp, f)) for f in (
        "stamps_ns", "p_t", "v_t", "s_err", "e_v_err", "R_err", "omega_err", "dist",
        "dist_knots")))
    cache = inp.__dict__.setdefault("_prepared", {})
    hit = cache.get(key)
    if hit is not None:
        return cast(_Prepared, hit)
    n = inp.n
    notes: list[str] = []
    stamps = np.asarray(inp.stamps_ns, dtype=np.int64)
    t_a = (stamps - int(stamps[0])) * 1e-9
    dt_a = np.empty(n)
    dt_a[:-1] = np.diff(stamps) * 1e-9
    dt_a[-1] = dt_a[-2]
    replay_err = estimator == "replayed-error"
    se = _rows3(inp.s_err if replay_err else None, n, "s estimation error", notes)
    ve = _rows3(inp.e_v_err if replay_err else None, n, "e_v estimation error", notes)
    Re = None
    oe = None
    if replay_err and inp.R_err is not None:
        Re = np.asarray(inp.R_err, dtype=np.float64).reshape(n, 3, 3)
        ok = np.asarray(np.isfinite(Re).all(axis=(1, 2)), dtype=bool)
        Re = np.ascontiguousarray(np.where(ok[:, None, None], Re, np.eye(3)).reshape(n, 9))
    if replay_err and inp.omega_err is not None:
        oe = _rows3(inp.omega_err, n, "gyro error", notes)
    dist: Any = inp.dist
    D = None
    if inp.dist_knots is not None:
        dist = KnotDist(*inp.dist_knots)
        from quadlog.sim.plant import dist_arrays

        D = dist_arrays(dist)
    nsub, hsub = _split_all(t_a, 1.0 / float(plant_hz))
    f64 = np.float64
    arrs = (t_a, dt_a, nsub, hsub, np.zeros(n, dtype=np.int64),
            np.ascontiguousarray(np.asarray(inp.p_t, dtype=f64).reshape(n, 3)),
            np.ascontiguousarray(np.asarray(inp.v_t, dtype=f64).reshape(n, 3)), se, ve,
            Re if Re is not None else np.zeros((n, 9)),
            oe if oe is not None else np.zeros((n, 3)))
    prep = _Prepared(stamps, t_a.tolist(), dt_a.tolist(), arrs, Re is not None,
                     oe is not None, dist, D, notes)
    cache.clear()  # one entry: the last estimator and rate
    cache[key] = prep
    return prep


def reflight(inp: ReflightInputs, cfg: Config, *, name: str = "baseline",
             estimator: str = "replayed-error", actuator_limits: bool = True,
             plant_hz: float = 1000.0, divergence: DivergenceRule | None = None,
             stack_factory: Callable[[Config], Any] | None = None,
             vision: Any = None) -> Reflight:
    """Fly ``cfg``'s controller on ``inp`` (see the module docstring). Never raises for a
    diverging run (it is marked diverged); raises UsageError for a bad estimator name and
    QuadlogError for inputs it cannot fly (no stamps).

    What depends on ``inp`` alone (the stamps' sub-steps, the per-stamp arrays, the
    disturbance's knots) is prepared once and kept on ``inp`` for the next run
    (:func:`_prepared`); the traces are the loop's arrays until read as a DataFrame
    (quadlog.whatif.columns). The steps run compiled and keep no Python objects per step, so
    the garbage collector is left alone (pausing it made its next full pass, over every
    object of the process, land on each run: 24 ms of a sweep's candidate)."""
    return _reflight(inp, cfg, name, estimator, actuator_limits, plant_hz, divergence,
                     stack_factory, vision)


def _reflight(inp: ReflightInputs, cfg: Config, name: str, estimator: str,
              actuator_limits: bool, plant_hz: float, divergence: DivergenceRule | None,
              stack_factory: Callable[[Config], Any] | None, vision: Any) -> Reflight:
    if estimator not in ESTIMATORS:
        raise UsageError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    n = inp.n
    if n < 2:
        raise QuadlogError(f"the re-flight needs at least 2 command stamps, got {n}")
    rule = divergence or DivergenceRule()
    prep = _prepared(inp, estimator, float(plant_hz))
    notes = list(prep.notes)
    stamps, t_l, dts = prep.stamps, prep.t_l, prep.dts
    Re_l, oe_l = prep.has_re, prep.has_oe
    dist = prep.dist
    from quadlog._jit import compiling_notice, notices_off
    from quadlog.controllers import kernel as _k
    from quadlog.whatif import loop as _L

    with notices_off():  # the plant's and the stack's entries are not what is flown here
        plant = QuadPlant(cfg.vehicle, dist, max_step_s=1.0 / float(plant_hz))
    plant.dist_time_only = bool(inp.dist_time_only)
    plant.set_state(0.0, np.asarray(inp.p0, dtype=float).tolist(),
                    np.asarray(inp.v0, dtype=float).tolist(), np.asarray(inp.R0, dtype=float),
                    np.asarray(inp.omega0, dtype=float).tolist())
    veh = cfg.vehicle
    mixer = QuadXMixer(veh)
    # the motors' first-order lag (vehicle.motor_lag, with the limits on), as the simulator
    # flies it: the motors start at hover thrust (the simulator's state before its first
    # command) and follow the saturated setpoints; the plant gets the lag's mean wrench
    lag_on = bool(actuator_limits and veh.motor_limits and veh.motor_lag)
    lag = MotorLag.at_hover(veh, mixer)
    if lag_on:
        notes.append(f"motor lag on (time constant {veh.motor_time_constant:g} s): the motors "
                     "start at hover thrust at the first command")
    stack: Any = None
    if stack_factory is None:
        from quadlog.controllers.stack import ControllerStack

        with notices_off():
            stack = ControllerStack(cfg)
        py_stack = stack._osqp is not None  # the QP is solved in Python
    else:
        stack = stack_factory(cfg)
        py_stack = True
    vis = None
    if estimator == "vision":
        from quadlog.whatif.vision import VisionEstimator

        vis = vision if vision is not None else VisionEstimator(cfg, inp)
    compiling_notice(_L.run, *((_k.call,) if py_stack else ()))
    D = prep.D if prep.D is not None else plant._arrays
    if D is None:  # a Python disturbance of time alone: its values at every stage time
        times: list[float] = []
        toff = prep.arrs[4]
        for k in range(1, n):
            toff[k] = len(times)
            if prep.arrs[2][k]:
                times.extend(plant._stage_times(t_l[k - 1], int(prep.arrs[2][k]),
                                                float(prep.arrs[3][k])))
        D = plant._dist(times if times else [0.0])
    F = np.zeros(_L.NF)
    F[_L.F_LAG] = 1.0 if lag_on else 0.0
    F[_L.F_TAU_M] = float(getattr(veh, "motor_time_constant", 1.0) or 1.0)
    F[_L.F_LO], F[_L.F_HI], F[_L.F_AIRMODE] = mixer.t_min, mixer.t_max, mixer.airmode_code
    F[_L.F_LIMITS] = 1.0 if actuator_limits else 0.0
    F[_L.F_ATT_LIM], F[_L.F_ATT_FOR], F[_L.F_POS_LIM] = (rule.attitude_rad, rule.attitude_for_s,
                                                         rule.position_m)
    F[_L.F_SD:_L.F_SD + 3] = [float(x) for x in cfg.controller.s_d]
    F[_L.F_HAS_RE] = 1.0 if Re_l else 0.0
    F[_L.F_HAS_OE] = 1.0 if oe_l else 0.0
    F[_L.F_VISION] = 1.0 if vis is not None else 0.0
    F[_L.F_PYSTACK] = 1.0 if py_stack else 0.0
    Cy = np.zeros(_L.NCY)
    Cy[_L.CY_F] = cfg.vehicle.m * cfg.vehicle.g
    Cy[_L.CY_ATT_SINCE] = math.nan
    arrs = prep.arrs
    Tsp = lag.T.copy()
    P = stack.P if stack_factory is None else _k.params(cfg)
    S = stack.S if stack_factory is None else _k.new_state()
    W, X, O, Rw = np.zeros(_k.NW), np.zeros(_k.NX), np.zeros(_k.NO), np.zeros(_L.NR)
    ROWS, OUTS = np.zeros((n, _L.NR)), np.zeros((n, _k.NO))
    KS = np.zeros(n, dtype=np.int64)
    statuses: list[str] = []  # the Python stack's qp_status per row (else the codes')
    common = (plant.C, *D[:5], lag.T, Tsp, mixer.A, mixer.A_inv)
    k, resume = 0, _L.RESUME_NONE
    while True:
        code, k = _L.run(k, n, resume, F, Cy, *arrs, plant.y, *common, P, S, W, X, O, Rw, ROWS,
                         OUTS, KS)
        if code not in (_L.NEED_ESTIMATE, _L.NEED_STACK):
            break
        if code == _L.NEED_ESTIMATE:
            assert vis is not None
            plant.t = t_l[k]
            R9 = X[_k.X_R:_k.X_R + 9].tolist()
            om = X[_k.X_OM:_k.X_OM + 3].tolist()
            est = vis.estimate(k, int(stamps[k]), plant, float(Cy[_L.CY_F]), R9, om)
            if est is None:  # no tag fix yet: the onboard controller has not started
                k, resume = k + 1, _L.RESUME_NONE
                if k >= n:
                    code = _L.DONE
                    break
                continue
            X[_k.X_S:_k.X_S + 3] = est[0]
            X[_k.X_EV:_k.X_EV + 3] = est[1]
        resume = _L.RESUME_STACK
        if py_stack:
            out = stack.step(t_l[k], dts[k], X[0:3].copy(), X[3:6].copy(),
                             X[6:15].reshape(3, 3).copy(), X[15:18].copy())
            O[:] = _row_values(out)
            statuses.append(str(out.qp_status))
            resume = _L.RESUME_RECORD
    plant.t = t_l[min(k, n - 1)]
    status, div_t, div_detail = "ok", None, None
    if code == _L.DIVERGED_STATE:
        status, div_t, div_detail = "diverged", t_l[k], "the re-flown state is not finite"
    elif code == _L.DIVERGED_POSITION:
        status, div_t = "diverged", t_l[k]
        div_detail = (f"true position error ||s - s_d|| = {Cy[_L.CY_FIGURE]:.3g} m > "
                      f"{rule.position_m:g} m")
    elif code == _L.DIVERGED_ATTITUDE:
        status, div_t = "diverged", t_l[k]
        div_detail = (f"||e_R|| > {rule.attitude_rad:.4g} rad from t = "
                      f"{Cy[_L.CY_FIGURE]:.3f} s for {rule.attitude_for_s:g} s")
    if vis is not None:
        notes.extend(vis.notes)
    nr = int(Cy[_L.CY_NROWS])
    ki = KS[:nr]
    log_a = np.asarray(inp.log_ns, dtype=np.int64) if inp.log_ns is not None else stamps
    traces = _columns(stamps[ki], log_a[ki], ROWS[:nr], OUTS[:nr],
                      statuses if py_stack else None, cfg)
    r = Reflight(name=name, estimator=estimator, traces=traces, status=status,
                 diverged_t_s=div_t, diverged_detail=div_detail, n_planned=n,
                 actuator_limits=actuator_limits, notes=inp.notes + notes)
    return r


def _row_values(out: Any) -> list[float]:
    """A Python stack's step outputs in the kernel's output order (ROW_KEYS; flags as 0/1)."""
    from quadlog.controllers.stack import ROW_KEYS

    vals = out.as_values() if hasattr(out, "as_values") else [out.as_row()[k] for k in ROW_KEYS]
    return [float(v) for v in vals[:-1]] + [-1.0]


def _columns(stamp_ns: np.ndarray, log_ns: np.ndarray, rows: np.ndarray, outs: np.ndarray,
             statuses: list[str] | None, cfg: Config) -> Columns:
    """The traces as columns (the DataFrame is built when read: quadlog.whatif.columns):
    inputs/state (rows: t_s, _STATE_COLS, saturated), the stack's
    outputs (outs, ROW_KEYS in the kernel's order; ``statuses`` the Python stack's qp_status
    texts, else the codes'), saturation and the clearances |s_z| - gamma (on what the
    controller saw, and on truth)."""
    from quadlog.controllers import kernel as _k
    from quadlog.controllers.cbf_qp import STATUS_TEXT
    from quadlog.controllers.stack import ROW_KEYS

    cols: dict[str, Any] = {"stamp_ns": stamp_ns, "t_s": rows[:, 0], "log_ns": log_ns}
    for j, c in enumerate(_STATE_COLS):
        cols[c] = rows[:, 1 + j]
    nf = len(ROW_KEYS) - 4
    for j, key in enumerate(ROW_KEYS[:nf]):
        cols[key] = outs[:, j]
    cols["cbf_active"] = outs[:, _k.O_ACTIVE] != 0.0
    cols["psi_guard"] = outs[:, _k.O_GUARD] != 0.0
    cols["qp_iter"] = outs[:, _k.O_ITER].astype(np.int64)
    if statuses is not None:
        cols["qp_status"] = np.array(statuses, dtype=object)
    else:
        text = np.array(STATUS_TEXT, dtype=object)
        cols["qp_status"] = text[outs[:, _k.O_STATUS].astype(np.int64)]
    cols["saturated"] = rows[:, 1 + len(_STATE_COLS)] != 0.0
    gamma = float(cfg.requirements.gamma_m)  # the required clearance, not the flown
    cols["clearance_m"] = np.abs(cols["s_z"]) - gamma
    cols["clearance_true_m"] = np.abs(cols["s_true_z"]) - gamma
    return Columns(cols, len(stamp_ns))
