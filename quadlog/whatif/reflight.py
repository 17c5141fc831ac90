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
from itertools import chain, islice
from typing import Any, cast

import numpy as np
import pandas as pd

from quadlog._heap import gc_paused
from quadlog.config import Config
from quadlog.errors import QuadlogError, UsageError
from quadlog.sim.plant import DistFn, MotorLag, QuadPlant, QuadXMixer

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
    traces: pd.DataFrame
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
    the config has it, is applied after this function, in :func:`reflight`."""
    mixer = QuadXMixer(cfg.vehicle)
    Ai = [[float(x) for x in row] for row in mixer.A_inv]
    t_min, t_max = mixer.t_min, mixer.t_max

    def act(f: float, tau: Sequence[float]) -> tuple[float, tuple[float, float, float], bool]:
        t0, t1, t2 = float(tau[0]), float(tau[1]), float(tau[2])
        # the mixer's own first test (all motor thrusts within [t_min, t_max]: unchanged), in
        # floats, with a margin: within 1e-9 N of a bound (round-off) the mixer decides
        inside = True
        clearly_out = False
        for r in Ai:
            x = r[0] * f + r[1] * t0 + r[2] * t1 + r[3] * t2
            if x < t_min + 1e-9 or x > t_max - 1e-9:
                inside = False
                if x < t_min - 1e-9 or x > t_max + 1e-9:
                    clearly_out = True
                    break
        if inside:
            return float(f), (t0, t1, t2), False
        if not limits and clearly_out:  # applied as commanded; the motors could not make it
            return float(f), (t0, t1, t2), True
        fa, ta, sat = mixer.limit(f, tau)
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


def _rows3(a: np.ndarray | None, n: int, what: str, notes: list[str]) -> list[list[float]]:
    """(N, 3) as lists of floats; None -> zeros; non-finite rows -> zero with a note."""
    if a is None:
        return [[0.0, 0.0, 0.0]] * n
    x = np.asarray(a, dtype=np.float64).reshape(n, 3)
    bad = np.asarray(~np.isfinite(x).all(axis=1), dtype=bool)
    if bad.any():
        notes.append(f"{int(bad.sum())} steps without a {what} (no estimate or no truth there): "
                     "replayed as zero error")
        x = np.where(bad[:, None], 0.0, x)
    return x.tolist()


def reflight(inp: ReflightInputs, cfg: Config, *, name: str = "baseline",
             estimator: str = "replayed-error", actuator_limits: bool = True,
             plant_hz: float = 1000.0, divergence: DivergenceRule | None = None,
             stack_factory: Callable[[Config], Any] | None = None,
             vision: Any = None) -> Reflight:
    """Fly ``cfg``'s controller on ``inp`` (see the module docstring). Never raises for a
    diverging run (it is marked diverged); raises UsageError for a bad estimator name and
    QuadlogError for inputs it cannot fly (no stamps).

    Runs with the cyclic garbage collector paused (quadlog._heap.gc_paused): it kept
    walking the rows kept so far, 0.3 s of a 1.4 s re-flight of 60 s."""
    with gc_paused():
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
    notes: list[str] = []
    stamps = np.asarray(inp.stamps_ns, dtype=np.int64)
    t0 = int(stamps[0])
    t_l = ((stamps - t0) * 1e-9).tolist()
    dts = (np.diff(stamps) * 1e-9).tolist()
    dts.append(dts[-1])
    pt_l = np.asarray(inp.p_t, dtype=np.float64).reshape(n, 3).tolist()
    vt_l = np.asarray(inp.v_t, dtype=np.float64).reshape(n, 3).tolist()
    replay_err = estimator == "replayed-error"
    se_l = _rows3(inp.s_err if replay_err else None, n, "s estimation error", notes)
    ve_l = _rows3(inp.e_v_err if replay_err else None, n, "e_v estimation error", notes)
    Re_l = oe_l = None
    if replay_err and inp.R_err is not None:
        Re = np.asarray(inp.R_err, dtype=np.float64).reshape(n, 3, 3)
        ok = np.asarray(np.isfinite(Re).all(axis=(1, 2)), dtype=bool)
        Re = np.where(ok[:, None, None], Re, np.eye(3))
        Re_l = Re.reshape(n, 9).tolist()
    if replay_err and inp.omega_err is not None:
        oe_l = _rows3(inp.omega_err, n, "gyro error", notes)

    dist = inp.dist
    if inp.dist_knots is not None:
        dist = KnotDist(*inp.dist_knots)
    plant = QuadPlant(cfg.vehicle, dist, max_step_s=1.0 / float(plant_hz))
    plant.dist_time_only = bool(inp.dist_time_only)
    plant.set_state(0.0, np.asarray(inp.p0, dtype=float).tolist(),
                    np.asarray(inp.v0, dtype=float).tolist(), np.asarray(inp.R0, dtype=float),
                    np.asarray(inp.omega0, dtype=float).tolist())
    act = actuator_model(cfg, actuator_limits)
    # the motors' first-order lag (vehicle.motor_lag, with the limits on), as the simulator
    # flies it: the motors start at hover thrust (the simulator's state before its first
    # command) and follow the saturated setpoints; the plant gets the lag's mean wrench
    veh = cfg.vehicle
    lag: MotorLag | None = None
    lag_mixer: QuadXMixer | None = None
    T_sp: np.ndarray | None = None
    if actuator_limits and veh.motor_limits and veh.motor_lag:
        lag_mixer = QuadXMixer(veh)
        lag = MotorLag.at_hover(veh, lag_mixer)
        T_sp = lag.T.copy()
        notes.append(f"motor lag on (time constant {veh.motor_time_constant:g} s): the motors "
                     "start at hover thrust at the first command")
    if stack_factory is None:
        from quadlog.controllers.stack import ControllerStack

        stack = ControllerStack(cfg)
    else:
        stack = stack_factory(cfg)
    vis = None
    if estimator == "vision":
        from quadlog.whatif.vision import VisionEstimator

        vis = vision if vision is not None else VisionEstimator(cfg, inp)
    sdx, sdy, sdz = (float(x) for x in cfg.controller.s_d)
    att_lim, att_for, pos_lim = rule.attitude_rad, rule.attitude_for_s, rule.position_m
    att_since: float | None = None
    rows: list[list[float]] = []
    outs: list[tuple[Any, ...]] = []
    sats: list[bool] = []
    ks: list[int] = []
    status, div_t, div_detail = "ok", None, None
    f_app, tau_app = cfg.vehicle.m * cfg.vehicle.g, (0.0, 0.0, 0.0)
    for k in range(n):
        t = t_l[k]
        if lag is None:
            plant.advance(t, f_app, tau_app)
        else:
            assert lag_mixer is not None and T_sp is not None
            plant.advance_motors(t, T_sp, lag, lag_mixer)
        st = plant.state
        px, py, pz, vx, vy, vz = st[0], st[1], st[2], st[3], st[4], st[5]
        pt, vt = pt_l[k], vt_l[k]
        s_true = [px - pt[0], py - pt[1], pz - pt[2]]
        ev_true = [vx - vt[0], vy - vt[1], vz - vt[2]]
        epx, epy, epz = s_true[0] - sdx, s_true[1] - sdy, s_true[2] - sdz
        ep = math.sqrt(epx * epx + epy * epy + epz * epz)
        if not math.isfinite(sum(st)):
            status, div_t, div_detail = "diverged", t, "the re-flown state is not finite"
            break
        if ep > pos_lim:
            status, div_t = "diverged", t
            div_detail = f"true position error ||s - s_d|| = {ep:.3g} m > {pos_lim:g} m"
            break
        R9t = plant.R9
        R9 = list(R9t)
        om_true = [st[10], st[11], st[12]]
        if Re_l is not None:
            R9 = _mul9(R9, Re_l[k])
        om = om_true if oe_l is None else [om_true[0] + oe_l[k][0], om_true[1] + oe_l[k][1],
                                           om_true[2] + oe_l[k][2]]
        if vis is not None:
            est = vis.estimate(k, int(stamps[k]), plant, f_app, R9, om)
            if est is None:  # no tag fix yet: the onboard controller has not started
                continue
            s_used, ev_used = est
        else:
            se, ve = se_l[k], ve_l[k]
            s_used = [s_true[0] + se[0], s_true[1] + se[1], s_true[2] + se[2]]
            ev_used = [ev_true[0] + ve[0], ev_true[1] + ve[1], ev_true[2] + ve[2]]
        out = stack.step(t, dts[k], s_used, ev_used, R9, om)
        f_app, tau_app, sat = act(out._f, out._tau)
        if lag is not None:
            assert lag_mixer is not None
            T_sp = lag_mixer.to_motors(f_app, tau_app)
            f_app, tau_app = lag_mixer.from_motors(lag.T)  # what the lagging motors give at t
        acc, _ = plant.acceleration(f_app)
        rows.append([t, px, py, pz, vx, vy, vz, *R9t, *om_true, *om,
                     *pt, *s_true, *ev_true, *s_used, *ev_used, f_app, *tau_app, *acc, dts[k]])
        outs.append(out.as_values())
        sats.append(sat)
        ks.append(k)
        e = out._e_R
        eR = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        if eR > att_lim:
            if att_since is None:
                att_since = t
            elif t - att_since >= att_for:
                status, div_t = "diverged", t
                div_detail = (f"||e_R|| > {att_lim:.4g} rad from t = {att_since:.3f} s for "
                              f"{att_for:g} s")
                break
        else:
            att_since = None
    if vis is not None:
        notes.extend(vis.notes)
    ki = np.array(ks, dtype=np.int64)
    log_a = np.asarray(inp.log_ns, dtype=np.int64) if inp.log_ns is not None else stamps
    traces = _frame(stamps[ki], log_a[ki], rows, outs, sats, cfg)
    r = Reflight(name=name, estimator=estimator, traces=traces, status=status,
                 diverged_t_s=div_t, diverged_detail=div_detail, n_planned=n,
                 actuator_limits=actuator_limits, notes=inp.notes + notes)
    return r


def _mul9(a: list[float], b: list[float]) -> list[float]:
    """Row-major 3x3 product a b."""
    return [a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8]]


def _frame(stamp_ns: np.ndarray, log_ns: np.ndarray, rows: list[list[float]],
           outs: list[tuple[Any, ...]], sats: list[bool], cfg: Config) -> pd.DataFrame:
    """The traces as a DataFrame: inputs/state, the stack's outputs (ROW_KEYS), saturation and
    the clearances |s_z| - gamma (on what the controller saw, and on truth)."""
    from quadlog.controllers.stack import ROW_KEYS

    cols: dict[str, Any] = {}
    n = len(rows)
    if n:
        w = len(rows[0])  # fromiter over the flattened rows: half the time of np.array
        A = np.fromiter(chain.from_iterable(rows), dtype=np.float64, count=n * w).reshape(n, w)
        cols["stamp_ns"] = stamp_ns
        cols["t_s"] = A[:, 0]
        cols["log_ns"] = log_ns
        for j, c in enumerate(_STATE_COLS):
            cols[c] = A[:, 1 + j]
        # ROW_KEYS: floats, then cbf_active, psi_guard (bool), qp_iter (int), qp_status (str)
        nf = len(ROW_KEYS) - 4
        F = np.fromiter(chain.from_iterable(islice(o, nf) for o in outs), dtype=np.float64,
                        count=n * nf).reshape(n, nf)
        for j, k in enumerate(ROW_KEYS[:nf]):
            cols[k] = F[:, j]
        for k, vals in zip(ROW_KEYS[nf:], list(zip(*(o[nf:] for o in outs), strict=True)),
                           strict=True):
            if isinstance(vals[0], str):
                cols[k] = np.array(vals, dtype=object)
            else:
                cols[k] = np.array(vals)
    else:
        cols["stamp_ns"] = np.zeros(0, dtype=np.int64)
        cols["t_s"] = np.zeros(0)
        cols["log_ns"] = np.zeros(0, dtype=np.int64)
        for c in _STATE_COLS:
            cols[c] = np.zeros(0)
        for k in ROW_KEYS:
            cols[k] = np.zeros(0)
    cols["saturated"] = np.array(sats, dtype=bool)
    gamma = float(cfg.requirements.gamma_m)  # the required clearance, not the flown
    cols["clearance_m"] = np.abs(cols["s_z"]) - gamma
    cols["clearance_true_m"] = np.abs(cols["s_true_z"]) - gamma
    return pd.DataFrame(cols)
