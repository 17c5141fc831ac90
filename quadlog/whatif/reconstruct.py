"""Reconstruction of a logged flight for the closed-loop counterfactual replay (``quadlog whatif``).

From the streams of one log (already read by bagio, paper frames: world z down, body FRD) this
module reconstructs what a re-flight of the plant (4a)-(4d) needs, on the log's command stamps:

* the initial state x0 = (p, v, R, Omega) at the first command of the window: the vehicle's
  mocap aided by the double-integrated IMU (p, v), the IMU orientation and gyro (R, Omega);
* the target's trajectory p_t, v_t, a_t (and attitude) from its mocap pose by a Savitzky-Golay
  smoothing differentiator (window ``[whatif] sg_window_s``);
* the external disturbances of the plant as time series, low-passed at ``[whatif]
  bandwidth_hz``:
  - d_f of (4b) [m/s^2, world] from the IMU's specific force, the applied thrust and the
    attitude: d_f = R (a_imu - b_a) + (f/m) R e3 (b_a: the accelerometer bias, fitted with
    the mocap positions); without an accelerometer from the mocap acceleration,
    d_f = a - g e3 + (f/m) R e3. NOT the paper's eta_f = -dv_t/dt + d_f of (7): the target's
    acceleration is reconstructed separately and is not part of d_f;
  - d_tau of (4d) [N m, body] from the gyro, J and the applied torque, in the integrated form
    D = J Omega + integral(Omega x J Omega - tau_applied), d_tau = d/dt of the low-passed D
    (the difference of two large numbers when the torques are large: only the low-passed
    d_tau is recoverable);
* the wrench that acted (commanded is not applied): the simulator's logged applied wrench
  (/sim/actuator/wrench), or the config's quad-X mixer model, or the commands themselves, each
  with the assumption stated;
* the flight estimator's error: the logged /estimator/relative_state minus the mocap truth of
  s and e_v, so that a counterfactual controller can be given the same errors;
* on the way, the clocks: jittered IMU stamps are put back on the IMU's regular clock, and the
  mocap clock's offset to the onboard clock is fitted and removed when significant.

Every formula is derived in docs/equations.md, section "What-if reconstruction". Pure numpy /
scipy: no I/O library (the streams come from :mod:`quadlog.whatif.load` or
``quadlog.bagio.open_log(path).read_many([...])``).

Limitation (stated in every Reconstruction's ``assumptions``): the disturbances are functions of
time reconstructed along the logged path; a disturbance that depends on the state (the fan of the
experiments grows near the fan) is carried along the logged path, not re-evaluated on the
re-flown one.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadlog.config import Config
from quadlog.errors import MissingTopicError, QuadlogError
from quadlog.estimation.clock_inputs import (
    APPLIED,
    NO_ACCELEROMETER,
    applied_wrench,
    filter_span,
    fit_clock,
    fit_span,
    imu_on_clock,
    long_window_fit,
    present,
    sorted_stream,
    window_commands,
    world_accel,
)
from quadlog.estimation.inertial import (
    AppliedWrench,
    InertialModel,
    interp3,
    lstsq_fit,
    slerp,
)
from quadlog.estimation.mocap_clock import ClockFit
from quadlog.whatif.filters import (
    BAND_GAIN,
    beyond,
    derivative_lowpassed,
    lowpass,
    lowpassed_with_noise,
    savgol,
)
from quadlog.whatif.mocap_accel import track_acceleration

#: the estimator options of a re-flight and what each needs from the log
ESTIMATOR_NEEDS: dict[str, tuple[str, ...]] = {
    "replayed-error": ("mocap_vehicle", "mocap_target", "command", "relative_state"),
    "ideal": ("mocap_vehicle", "mocap_target", "command"),
    "vision": ("mocap_vehicle", "mocap_target", "command", "image"),
}
#: what the roles are called in messages
ROLE_TEXT = {"mocap_vehicle": "mocap of the vehicle", "mocap_target": "mocap of the target",
             "command": "logged commands", "relative_state": "the logged estimate of s "
             "and e_v (role relative_state: [topics] relative_state or --topic "
             "relative_state=TOPIC)", "image": "camera images", "imu": "IMU"}
#: the simulator's applied-wrench topic as a stream key: APPLIED (quadlog.estimation.clock_inputs)
#: polynomial order of the smoothing of the vehicle's mocap residual beyond the integrated IMU
#: acceleration (a slow drift: a constant acceleration error is quadratic)
TRACK_POLYORDER = 2

DistFn = Callable[[float, float, float, float, Any],
                  tuple[float, float, float, float, float, float]]


@dataclass(frozen=True)
class PlantState:
    """A state of the plant (4a)-(4d): p [m], v [m/s] world z down, R (3, 3) body FRD -> world,
    omega [rad/s] body FRD (``QuadPlant.set_state(t, p, v, R, omega)`` takes it as is)."""

    p: np.ndarray
    v: np.ndarray
    R: np.ndarray
    omega: np.ndarray


@dataclass(frozen=True)
class Reconstruction:
    """A logged flight reconstructed for a re-flight (module docstring; docs/equations.md).

    All (N, ...) arrays are on the log's command stamps of the window, N >= 2.
    """

    #: (N,) the command stamps, seconds from the window's first command t0 (t_s[0] = 0)
    t_s: np.ndarray
    #: (N,) int64, the same stamps in ns (the log's timeline)
    stamp_ns: np.ndarray
    #: the plant's state at t0 (mocap p, v; IMU R, Omega)
    x0: PlantState
    #: (N, 3) target position [m], velocity [m/s], acceleration [m/s^2] (world), Savitzky-Golay
    target_p: np.ndarray
    target_v: np.ndarray
    target_a: np.ndarray
    #: (N, 3, 3) target attitude (target -> world), None when not reconstructed
    target_R: np.ndarray | None
    #: (N, 3) force disturbance d_f of (4b) [m/s^2, world], low-passed; NOT eta_f
    d_f: np.ndarray
    #: (N, 3) torque disturbance d_tau of (4d) [N m, body], low-passed at ``bandwidth_hz``
    d_tau: np.ndarray
    #: (N, 3) logged estimate minus mocap truth of s [m] and e_v [m/s] (None: no logged
    #: estimate); NaN before the first logged estimate
    est_err_s: np.ndarray | None
    est_err_ev: np.ndarray | None
    #: (N,) [N] and (N, 3) [N m, FRD]: the logged commands
    f_log: np.ndarray
    tau_log: np.ndarray
    #: what acted, same shapes: the mean of the acting wrench over each command period
    applied_f: np.ndarray
    applied_tau: np.ndarray
    #: which source each series came from, e.g. {"d_f": "...", "d_tau": "...", "target": ...}
    sources: dict[str, str]
    #: estimated noise (std) of each reconstructed series, same keys as the fields [SI units]
    noise: dict[str, float]
    #: the assumptions the reconstruction rests on (plain sentences, for the output)
    assumptions: list[str]
    #: low-pass bandwidth of d_f and d_tau [Hz] (2nd-order Butterworth, forward-backward)
    bandwidth_hz: float
    #: the Savitzky-Golay window of the mocap differentiator [s] and its polynomial order
    sg_window_s: float = 0.5
    sg_polyorder: int = 3
    #: (N,) bool: the applied wrench differs from the command (saturation), None if unknown
    saturated: np.ndarray | None = None
    #: (3,) accelerometer bias removed [m/s^2, body] (zeros when not estimated)
    accel_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    #: estimator option -> None (available) or why it is not (see :func:`estimator_options`)
    estimators: dict[str, str | None] = field(default_factory=dict)

    #: (N, 3) the mocap truth of s = p - p_t [m] and e_v = v - v_t [m/s] (the vehicle's
    #: mocap + IMU track minus the target's Savitzky-Golay track)
    s_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ev_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: the mocap clock offset removed from the mocap stamps [s] (0: none removed)
    mocap_clock_offset_s: float = 0.0
    #: the fitted offset, removed or not, and its standard error [s] (None: not fitted);
    #: the rule of quadlog.estimation.mocap_clock decides, ``mocap_clock_why`` says why
    mocap_clock_fit_s: float | None = None
    mocap_clock_fit_sigma_s: float | None = None
    mocap_clock_why: str = ""
    #: (N, 3, 3) the onboard attitude estimate's error as a body rotation (R_imu = R_mocap
    #: R_err; None without an IMU orientation and a mocap attitude; NaN outside the mocap).
    #: A replayed-error re-flight gives it to the controller, as it gives est_err_s /
    #: est_err_ev. ``est_err_omega`` (N, 3) [rad/s]: the gyro's error, None: a log has no
    #: truth of the rates (the gyro minus its low-passed self was tried: it holds the
    #: flight's own fast rates, 2.6 rad/s RMS on Sim B against 0.003 of gyro noise)
    est_err_R: np.ndarray | None = None
    est_err_omega: np.ndarray | None = None
    #: how d_f's acceleration was had without an accelerometer (quadlog.whatif.mocap_accel):
    #: ``velocity_source`` "logged <topic>" (its velocity differentiated once) or
    #: "differentiated" (the positions twice), the Savitzky-Golay ``window_s`` chosen from the
    #: track's ``rate_hz`` and the bandwidth, its ``gain_at_bandwidth``; with an
    #: accelerometer ``velocity_source`` says so and ``window_s`` is None
    d_f_smoothing: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of command stamps N."""
        return int(self.t_s.shape[0])


#: what each estimator option needs, in words
NEEDS_TEXT = {"replayed-error": "the logged estimate + mocap + commands",
              "ideal": "mocap + commands", "vision": "mocap + commands + camera images"}


def estimator_options(roles: Iterable[str]) -> dict[str, str | None]:
    """For each estimator option of a re-flight: None if the log allows it, else why not
    ("lacks X, Y"). ``roles``: the roles the log has (``log.roles``; "image_compressed"
    counts as "image")."""
    have = set(roles)
    if "image_compressed" in have:
        have.add("image")
    out: dict[str, str | None] = {}
    for name, needs in ESTIMATOR_NEEDS.items():
        missing = [r for r in needs if r not in have]
        out[name] = None if not missing else "lacks " + ", ".join(ROLE_TEXT[r] for r in missing)
    return out


def _options_text(opts: Mapping[str, str | None]) -> str:
    """One clause naming the estimator options that remain, and why the others do not."""
    ok = [k for k, v in opts.items() if v is None]
    if not ok:
        return ("no estimator option remains (" + ", ".join(f"{k} needs {NEEDS_TEXT[k]}"
                                                            for k in opts) + ")")
    why = "; ".join(f"{k} {v}" for k, v in opts.items() if v is not None)
    return f"estimator options that remain: {', '.join(ok)}" + (f" ({why})" if why else "")


@dataclass
class _Track:
    """The vehicle's position and velocity: P, V (the double and single integral of the IMU's
    world acceleration, on the IMU's stamps) plus the Savitzky-Golay smoothed residual
    r = p_mocap - P and its derivative (on a uniform grid of the mocap stamps)."""

    ti: np.ndarray
    P: np.ndarray
    V: np.ndarray
    tr: np.ndarray
    r: np.ndarray
    dr: np.ndarray
    noise: tuple[float, float]  # std of p, v in the interior [m, m/s]
    edge_noise: tuple[float, float]  # the same at the track's first and last samples
    short: str = ""

    def at(self, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p, v at tq; beyond the mocap samples the residual continues along its slope (it
        holds the velocity: held, it would freeze the position)."""
        r = interp3(tq, self.tr, self.r) + beyond(tq, self.tr, self.dr)
        p = r + interp3(tq, self.ti, self.P)
        v = interp3(tq, self.tr, self.dr) + interp3(tq, self.ti, self.V)
        return p, v


def _inertial_track(model: InertialModel, tv: np.ndarray, p: np.ndarray, clock: ClockFit,
                    window_s: float, fit_bias: bool, what: str) -> tuple[_Track, np.ndarray]:
    """Mocap positions aided by the IMU and the accelerometer bias: (track, b_a).

    The IMU's prediction p = p0 + v0 t + P - M b_a (:class:`InertialModel`); the mocap
    stamps' offset ``clock`` (quadlog.estimation.clock_inputs.fit_clock, the fit the replay
    makes too) is removed when its rule says so; then p0, v0 and b_a
    are fitted by least squares to the mocap positions over the span (``fit_bias``; else
    b_a = 0). What remains, r = p_mocap - P + M b_a, is a slow drift (integrated noise),
    smoothed by Savitzky-Golay of order TRACK_POLYORDER over ``window_s``; p = P - M b_a + r_s,
    v = V - (dM/dt) b_a + dr_s/dt. Mocap samples outside the span are not used."""
    G = model.G

    def select(delta: float) -> tuple[np.ndarray, np.ndarray]:
        """(times on the IMU's clock, positions) of the mocap samples within the span."""
        tc = tv - delta
        k = (tc >= G[0]) & (tc <= G[-1])
        return tc[k], p[k]

    b = np.zeros(3)
    tm, pm = select(0.0)
    if len(tm) < 2:
        raise QuadlogError(f"{what}: {len(tm)} mocap samples within the IMU's time span "
                           f"[{G[0]:.3f}, {G[-1]:.3f}] s: too few for the vehicle's track")
    if clock.applied:
        tm, pm = select(clock.offset_s)
        if len(tm) < 2:  # the rule keeps the shift within 2 % of the log: cannot happen
            raise QuadlogError(f"{what}: the mocap clock offset "
                               f"{1e3 * clock.offset_s:+.1f} ms leaves {len(tm)} samples")
    if fit_bias and len(tm) >= 20:
        A, Pm, _ = model.design(tm)
        b = lstsq_fit(A, pm - Pm)[6:9]
    P, V = model.with_bias(b)
    r = pm - interp3(tm, G, P)
    sm = savgol(tm, r, window_s, TRACK_POLYORDER, what)
    return (_Track(G, P, V, sm.t, sm.p, sm.v, (sm.noise[0], sm.noise[1]),
                   (sm.edge_noise[0], sm.edge_noise[1]), sm.short), b)


# ---------------------------------------------------------------------------------------------
# the wrench that acted


def _mixer_apply(cfg: Config, f: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                       np.ndarray]:
    """The config's quad-X mixer (quadlog.sim.plant.QuadXMixer) applied to every command:
    (f, tau, saturated)."""
    from quadlog.sim.plant import QuadXMixer

    return QuadXMixer(cfg.vehicle).saturate_all(f, tau)


def _exceeds_mixer(cfg: Config, f: np.ndarray, tau: np.ndarray) -> float:
    """Fraction of commands outside the quad-X mixer's motor range of the config."""
    from quadlog.sim.plant import QuadXMixer

    mixer = QuadXMixer(cfg.vehicle)
    T = np.column_stack([f, tau]) @ mixer.A_inv.T
    lo = float(getattr(cfg.vehicle, "motor_thrust_min", 0.0))
    bad = (T.min(axis=1) < lo - 1e-9) | (T.max(axis=1) > mixer.t_max + 1e-9)
    return float(np.mean(bad)) if len(bad) else 0.0


# ---------------------------------------------------------------------------------------------
# helpers


_get = present  # the stream of a role, None when absent or empty
_sorted = sorted_stream  # sorted, repeated stamps and non-finite samples dropped


def _logged_velocity(stream: Any, base: int) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(t [s from ``base``], v (K, 3) [m/s, world], topic) of the samples of a pose stream that
    carry a velocity (quadlog.bagio.streams.PoseStream.v), None when none does."""
    v = getattr(stream, "v", None)
    if v is None or not len(v) or not np.isfinite(np.asarray(v, float)).all(axis=1).any():
        return None
    ns, vv = _sorted(stream, "v")
    return (ns - base) * 1e-9, vv, str(getattr(stream, "topic", "") or "the vehicle's pose")


def _rates_from_attitude(t: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body rates from an attitude track: Omega = Log(R_k^T R_k+1)/dt at interval midpoints."""
    from quadlog.geometry.so3 import log_so3

    dR = np.einsum("nji,njk->nik", R[:-1], R[1:])
    w = log_so3(dR) / np.diff(t)[:, None]
    return 0.5 * (t[:-1] + t[1:]), w


# ---------------------------------------------------------------------------------------------
# the reconstruction


def reconstruct(streams_or_log: Mapping[str, Any] | Any, cfg: Config, *,
                t0_s: float | None = None, t1_s: float | None = None,
                sg_window_s: float | None = None, bandwidth_hz: float | None = None,
                actuators: str = "auto", accel_bias: str = "auto",
                mocap_clock: str = "auto", imu_stamps: str = "auto",
                roles: Iterable[str] | None = None,
                path: str | None = None
                ) -> Reconstruction:
    """Reconstruct a logged flight for a re-flight (module docstring, docs/equations.md).

    Args:
        streams_or_log: ``{role: stream}`` as ``Log.read_many`` returns it (roles "command",
            "mocap_vehicle", "mocap_target", "imu", "relative_state"; optional "applied": the
            simulator's /sim/actuator/wrench as a command-like stream with ``stamp_ns, f, tau``),
            or an open ``quadlog.bagio`` Log (read with :func:`quadlog.whatif.load.read_streams`).
        cfg: the config of the flight (vehicle m, g, J; mixer; ``[whatif]`` keys).
        t0_s, t1_s: the window, seconds from the log's first command stamp (default: all).
        sg_window_s, bandwidth_hz: override ``cfg.whatif.sg_window_s`` / ``bandwidth_hz``.
        actuators: "auto" (the logged applied wrench if present, else the config's motor model
            when ``vehicle.motor_limits`` is on, else commanded = applied), "logged",
            "mixer" (the config's quad-X mixer limits on the commands), "commanded".
        accel_bias: "auto"/"mocap" (estimate the accelerometer bias against the mocap
            positions), "none".
        mocap_clock: "auto" (fit the mocap clock's offset to the IMU's with the bias and
            remove it when >= 2 ms and 5 standard errors), "none" (stamps as given).
        imu_stamps: "auto" (put jittered IMU stamps back on their regular clock when they sit
            on one, :func:`regular_stamps`), "as-logged".
        roles: the roles the log has (for the estimator options; default the stream keys).
        path: the log's path, for messages.

    Raises:
        MissingTopicError: no commands or no mocap of both bodies (nothing can be
            reconstructed); the message names what is missing and the estimator options.
        QuadlogError: too short a window, an unknown option.
    """
    if hasattr(streams_or_log, "read_many"):
        from quadlog.whatif.load import read_streams

        log = streams_or_log
        path = path or str(getattr(log, "path", "") or "") or None
        roles = list(getattr(log, "roles", {}) or []) if roles is None else roles
        streams: Mapping[str, Any] = read_streams(log)
    else:
        streams = streams_or_log
    if actuators not in ("auto", "logged", "mixer", "commanded"):
        raise QuadlogError(f"unknown actuators option {actuators!r}; choose auto, logged, "
                           "mixer or commanded")
    if imu_stamps not in ("auto", "as-logged"):
        raise QuadlogError(f"unknown imu_stamps option {imu_stamps!r}; choose auto or "
                           "as-logged")
    if mocap_clock not in ("auto", "none"):
        raise QuadlogError(f"unknown mocap_clock option {mocap_clock!r}; choose auto or none")
    if accel_bias not in ("auto", "mocap", "none"):
        raise QuadlogError(f"unknown accel_bias option {accel_bias!r}; choose auto, mocap "
                           "or none")
    have = [r for r in streams if _get(streams, r) is not None]
    role_list = list(roles) if roles is not None else have
    # a role listed by the log but empty counts as missing
    role_set = [r for r in role_list if r not in streams or _get(streams, r) is not None]
    opts = estimator_options(role_set)
    missing = [r for r in ("command", "mocap_vehicle", "mocap_target")
               if _get(streams, r) is None]
    if missing:
        raise MissingTopicError(
            f"no what-if reconstruction possible: no "
            f"{', no '.join(ROLE_TEXT[r] for r in missing)} in the log (the initial state, "
            "the target's trajectory and the disturbances need mocap of both bodies and the "
            "commands"
            + ("; a target at rest can be given as a fixed pad, [replay] target_position "
               "in --baseline-config or a -c file"
               if "mocap_target" in missing else "")
            + f"); {_options_text(opts)}", path=path)

    wi = getattr(cfg, "whatif", None)
    W = float(sg_window_s if sg_window_s is not None else getattr(wi, "sg_window_s", 0.5))
    po = int(getattr(wi, "sg_polyorder", 3))
    WI = float(getattr(wi, "inertial_window_s", 0.5))
    B = float(bandwidth_hz if bandwidth_hz is not None else getattr(wi, "bandwidth_hz", 5.0))
    if not (W > 0 and B > 0):
        raise QuadlogError(f"sg_window_s and bandwidth_hz must be > 0, got {W}, {B}")
    veh = cfg.vehicle
    m, g = float(veh.m), float(veh.g)
    J = np.asarray(veh.J_array, dtype=float)
    e3 = np.array([0.0, 0.0, 1.0])
    assumptions = ["the disturbances are functions of time, reconstructed along the logged "
                   "path: a disturbance that depends on the state (position, attitude: the "
                   "fan of the experiments) is carried along the logged path, not "
                   "re-evaluated on the re-flown one"]
    sources: dict[str, str] = {}
    noise: dict[str, float] = {}

    # -- commands and the window -----------------------------------------------------------
    # (the stages the mocap clock fit reads are quadlog.estimation.clock_inputs', which the
    # replay calls too in the same order: its fit is this one to the bit)
    dropped: list[str] = []
    cmd = window_commands(streams["command"], t0_s, t1_s, dropped, path)
    sel, stamp_ns, base, t_s = cmd.sel, cmd.stamp_ns, cmd.base, cmd.t_s
    f_all, tau_all = cmd.f, cmd.tau
    f_log, tau_log = f_all[sel], tau_all[sel]
    tc_all = cmd.tc_all  # every command on the window's clock
    gap_s = float(getattr(getattr(cfg, "replay", None), "max_dt_s", 0.1))
    gaps = np.nonzero(np.diff(t_s) > gap_s)[0]
    if gaps.size:
        worst = int(gaps[np.argmax(np.diff(t_s)[gaps])])
        assumptions.append(f"{gaps.size} gap{'s' if gaps.size > 1 else ''} in the commands "
                           f"longer than {gap_s:g} s "
                           f"([replay] max_dt_s; the longest {t_s[worst + 1] - t_s[worst]:.3f} s"
                           f" at t = {t_s[worst]:.3f} s): the last command is taken as held "
                           "through them, and d_f, d_tau there rest on that")
    # the data used: the window plus a margin for the filters (within the command span)
    span = filter_span(cmd, W, B)

    # -- the applied wrench ----------------------------------------------------------------
    def mixer(f: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _mixer_apply(cfg, f, tau)

    act = applied_wrench(veh, cmd, _get(streams, APPLIED), actuators, mixer, dropped, path)
    mode, w_all, lag_s, wrench = act.mode, act.w, act.lag_s, act.wrench
    if mode == "logged":
        sources["applied"] = "logged applied wrench (/sim/actuator/wrench)"
        assumptions.append("applied = the logged applied wrench of the simulator's mixer "
                           f"({act.n_inexact} command stamps without one took the "
                           "newest earlier sample)")
    elif mode == "mixer":
        sources["applied"] = "the config's quad-X mixer model on the logged commands"
        assumptions.append("applied = the quad-X mixer of the config (vehicle.arm_length, "
                           "motor_thrust_max, yaw_moment_coeff) applied to each command")
    else:
        sources["applied"] = "the logged commands (commanded = applied)"
        frac = _exceeds_mixer(cfg, f_log, tau_log)
        why = ("actuators = 'commanded'" if actuators == "commanded"
               else "no applied-wrench topic and no motor model in the config")
        assumptions.append(f"commanded = applied ({why}); "
                           f"{100 * frac:.1f} % of the commands lie outside the config's "
                           "quad-X motor range: if the vehicle saturated there, the "
                           "difference lands in d_f and d_tau")
    if lag_s > 0:
        assumptions.append(f"first-order motor lag of {lag_s:g} s (vehicle.motor_time_constant)"
                           " between the applied setpoint and the wrench that acted")
        sources["applied"] += f", through the motor lag ({lag_s:g} s)"
    means = wrench.step_means()[sel]
    applied_f, applied_tau = means[:, 0], means[:, 1:]
    sat = (np.abs(w_all[sel, 0] - f_log) > 1e-9) | np.any(np.abs(w_all[sel, 1:] - tau_log)
                                                             > 1e-9, axis=1)

    # -- mocap: target and vehicle -----------------------------------------------------------
    mv_ns, mv_p, mv_R = _sorted(streams["mocap_vehicle"], "p", "R", dropped=dropped,
                                what="mocap of the vehicle")
    mt_ns, mt_p, mt_R = _sorted(streams["mocap_target"], "p", "R", dropped=dropped,
                                what="mocap of the target")
    for what, n_ in (("mocap of the vehicle", len(mv_ns)), ("mocap of the target", len(mt_ns))):
        if n_ < 2:
            raise MissingTopicError(f"{what}: {n_} usable samples; {_options_text(opts)}",
                                    path=path)
    tv = (mv_ns - base) * 1e-9
    tt = (mt_ns - base) * 1e-9
    for what, tm in (("mocap of the vehicle", tv), ("mocap of the target", tt)):
        if tm[0] > t_s[0] + W or tm[-1] < t_s[-1] - W:
            assumptions.append(f"{what} covers [{tm[0]:.3f}, {tm[-1]:.3f}] s of the window "
                               f"[0, {t_s[-1]:.3f}] s: continued with its end velocity "
                               "outside")
    veh_sm = savgol(tv, mv_p, W, po, f"{path or 'log'}: mocap of the vehicle")
    tgt_sm = savgol(tt, mt_p, W, po, f"{path or 'log'}: mocap of the target")
    assumptions.extend(x.short for x in (veh_sm, tgt_sm) if x.short)
    # -- IMU ---------------------------------------------------------------------------------
    imu = _get(streams, "imu")
    i_om: np.ndarray | None = None
    i_acc: np.ndarray | None = None
    imu_c = None
    if imu is not None:
        imu_c = imu_on_clock(imu, base, span, imu_stamps, dropped)
        ti, i_R, i_om, i_acc = imu_c.t, imu_c.R, imu_c.omega, imu_c.accel
        jit, n_drop = imu_c.jitter_s, imu_c.n_ambiguous
        if jit is not None:
            assumptions.append(f"IMU stamps: {1e3 * jit:.2f} ms of jitter about a regular "
                               f"{1.0 / float(np.median(np.diff(ti))):.4g} Hz clock, "
                               "removed (the samples put back on that clock"
                               + (f"; {n_drop} samples with an ambiguous tick dropped)"
                                  if n_drop else ")"))
            sources["imu_stamps"] = f"regularised ({1e3 * jit:.2f} ms jitter removed)"
        if not imu_c.usable:
            imu = i_om = i_acc = None
    if imu is not None:
        att_src = "IMU orientation"
    else:
        ti, i_R = tv, mv_R
        att_src = "mocap attitude of the vehicle (no IMU)"
        assumptions.append("no IMU: attitude from the vehicle's mocap, body rates from its "
                           "derivative, d_f from the mocap acceleration")
    use_accel = imu_c is not None and imu_c.has_accel
    # the low-pass cannot pass more than the slowest series it filters allows (Nyquist)
    rates = [1.0 / float(np.median(np.diff(x))) for x in ((ti,) if imu is not None else (tv,))
             if len(x) > 1]
    if rates and B > 0.45 * min(rates):
        B_req, B = B, 0.45 * min(rates)
        assumptions.append(f"bandwidth {B_req:g} Hz lowered to {B:.3g} Hz (0.45 x the "
                           f"{min(rates):.4g} Hz of the {'IMU' if imu is not None else 'mocap'})")

    # -- accelerometer bias, the vehicle's track, x0 ---------------------------------------------
    bias = np.zeros(3)
    clock_off = 0.0
    clock_fit = ClockFit(why=NO_ACCELEROMETER)
    if use_accel:
        assert imu_c is not None
        tk, Rk, raw0 = world_accel(imu_c, span, wrench, m, path)
        model = InertialModel.build(tk, raw0, Rk, wrench, m, g, span)
        if mocap_clock != "auto":
            clk = ClockFit(why="not asked for")
        else:
            # the fit on at most MAX_FIT_SPAN_S of the span, as the replay's (the same model
            # when the span is shorter)
            log_span = float(tc_all[-1] - tc_all[0])
            clk = (fit_clock(model, tv, mv_p, tk, raw0, Rk, wrench, m, log_span)
                   if fit_span(span) == span else
                   long_window_fit(cmd, _get(streams, APPLIED), actuators, veh, mixer, imu,
                                   imu_stamps, tv, mv_p, span, path))
        trk, bias = _inertial_track(model, tv, mv_p, clk, WI, accel_bias != "none",
                                    f"{path or 'log'}: mocap of the vehicle")
        raw = raw0 - np.einsum("nij,j->ni", Rk, bias)
        if accel_bias != "none":
            sources["accel_bias"] = ("least-squares fit of p0 + v0 t - (double integral of R) "
                                     "b_a to the mocap positions minus the double integral of "
                                     "(4b)")
        if mocap_clock == "auto":
            sources["mocap_clock"] = clk.text()
        clock_fit = clk
        if clk.applied:
            clock_off = clk.offset_s
            tv, tt = tv - clk.offset_s, tt - clk.offset_s
            veh_sm.t = veh_sm.t - clk.offset_s
            tgt_sm.t = tgt_sm.t - clk.offset_s
            assumptions.append(f"mocap clock: {1e3 * clk.offset_s:+.2f} ms against the IMU's "
                               f"(+- {1e3 * clk.sigma_s:.2f} ms), fitted with the bias and "
                               "removed from the mocap stamps of both bodies (set [topics] "
                               "clock_offsets_s to fix it at the source)")
        p_v, v_v = trk.at(t_s)
        if trk.short:
            assumptions.append(trk.short)
        trk_src = ("mocap of the vehicle + the double integral of (4b) with the raw d_f "
                   f"and the applied thrust, residual Savitzky-Golay {WI:g} s, order "
                   f"{TRACK_POLYORDER}")
        at_edge = t_s[0] < trk.tr[0] + 0.5 * WI
        noise.update(vehicle_p=trk.noise[0], vehicle_v=trk.noise[1],
                     x0_p=trk.edge_noise[0] if at_edge else trk.noise[0],
                     x0_v=trk.edge_noise[1] if at_edge else trk.noise[1])
    else:
        p_v, v_v = veh_sm.at(t_s, "p"), veh_sm.at(t_s, "v")
        trk_src = f"mocap of the vehicle, Savitzky-Golay {W:g} s"
        at_edge = t_s[0] < veh_sm.t[0] + 0.5 * W
        noise.update(vehicle_p=veh_sm.noise[0], vehicle_v=veh_sm.noise[1],
                     x0_p=veh_sm.edge_noise[0] if at_edge else veh_sm.noise[0],
                     x0_v=veh_sm.edge_noise[1] if at_edge else veh_sm.noise[1])
    target_p = tgt_sm.at(t_s, "p")
    target_v = tgt_sm.at(t_s, "v")
    target_a = tgt_sm.at(t_s, "a")
    target_R = slerp(tt, mt_R, t_s)
    sources["target"] = (f"mocap of the target, Savitzky-Golay window {W:g} s, order {po} "
                         "(p, v, a)")
    noise.update(target_p=tgt_sm.noise[0], target_v=tgt_sm.noise[1], target_a=tgt_sm.noise[2],
                 target_v_edge=tgt_sm.edge_noise[1], target_a_edge=tgt_sm.edge_noise[2],
                 mocap_position=veh_sm.sigma_p)
    s_true = p_v - target_p
    ev_true = v_v - target_v
    R0 = slerp(ti, i_R, np.array([t_s[0]]))[0]
    if i_om is not None:
        om0 = interp3(np.array([t_s[0]]), ti, i_om)[0]
        om_src = "gyro (bias not removed)"
    else:
        tm_, wm = _rates_from_attitude(tv, mv_R)
        wm_s = lowpass(tm_, wm, B)
        om0 = interp3(np.array([t_s[0]]), tm_, wm_s)[0]
        om_src = f"derivative of the mocap attitude, low-passed at {B:g} Hz"
    x0 = PlantState(p=p_v[0].copy(), v=v_v[0].copy(), R=R0, omega=om0)
    sources["x0"] = f"p, v: {trk_src}; R: {att_src}; omega: {om_src}"
    sources["vehicle"] = trk_src

    # -- d_f (4b) --------------------------------------------------------------------------
    lv = _logged_velocity(streams["mocap_vehicle"], base)
    d_f_smoothing: dict[str, Any] = {
        "velocity_source": "none: the accelerometer (IMU)", "window_s": None,
        "logged_velocity": None if lv is None else f"{lv[2]} (not needed: the accelerometer "
                                                   "gives d_f without a differentiation)"}
    if use_accel:
        sources["d_f"] = ("IMU specific force + applied thrust + IMU attitude: "
                          f"d_f = R (a_imu - b_a) + (f/m) R e3, low-passed at {B:g} Hz")
    else:
        why = "no IMU" if i_acc is None else "the accelerometer reads all zero"
        acc_t = track_acceleration(tv, mv_p, span, B, W, po, lv)
        tk = acc_t.t
        Rk = slerp(ti, i_R, tk)
        f_before = wrench.before(tk)[:, 0]
        # the thrust term through the same Savitzky-Golay smoothing as the acceleration
        thrust = acc_t.smooth((f_before / m)[:, None] * Rk[:, :, 2], po)
        raw = acc_t.a - g * e3 + thrust
        how = ("the logged velocity differentiated once" if acc_t.deriv == 1
               else "the positions differentiated twice")
        sources["d_f"] = (f"mocap acceleration ({why}; {how}, {acc_t.velocity_source}): "
                          f"d_f = a - g e3 + (f/m) R e3, Savitzky-Golay {acc_t.window_n} "
                          f"samples = {acc_t.window_s:.3g} s at {acc_t.rate_hz:.4g} Hz (the "
                          "least estimated error; keeps "
                          f"{100 * acc_t.gain_at_bandwidth:.0f} % at {B:g} Hz), low-passed at "
                          f"{B:g} Hz")
        assumptions.append(f"d_f from the mocap acceleration ({why}; {how})")
        if acc_t.note:
            assumptions.append(acc_t.note)
        if acc_t.gain_at_bandwidth < BAND_GAIN:
            assumptions.append(
                f"d_f keeps {100 * acc_t.gain_at_bandwidth:.0f} % of its content at {B:g} Hz: "
                + (f"the track's {acc_t.rate_hz:.4g} Hz is too sparse for that band (the "
                   f"shortest window, {acc_t.window_n} samples)"
                   if acc_t.window_s <= acc_t.band_window_s else
                   f"the Savitzky-Golay window {acc_t.window_s:.3g} s has the least estimated "
                   f"error (noise {acc_t.noise_mps2:.3g} m/s^2; the {acc_t.band_window_s:.3g} "
                   "s window that keeps the band is noisier than what it recovers)"))
        d_f_smoothing = {"velocity_source": acc_t.velocity_source,
                         "window_s": acc_t.window_s, "window_samples": acc_t.window_n,
                         "rate_hz": acc_t.rate_hz, "band_window_s": acc_t.band_window_s,
                         "gain_at_bandwidth": acc_t.gain_at_bandwidth,
                         "noise_mps2": acc_t.noise_mps2,
                         "logged_velocity": None if lv is None else lv[2]}
    d_f, n_df = lowpassed_with_noise(tk, raw, B, t_s)
    noise["d_f"] = n_df

    # -- d_tau (4d) ------------------------------------------------------------------------
    if i_om is not None:
        k = (ti >= span[0]) & (ti <= span[1])
        tw, om = ti[k], i_om[k]
        rate_src = "gyro"
    else:
        tw, om = _rates_from_attitude(tv, mv_R)
        k = (tw >= span[0]) & (tw <= span[1])
        tw, om = tw[k], om[k]
        rate_src = "derivative of the mocap attitude"
    if len(tw) < 8:
        raise QuadlogError(f"{len(tw)} body-rate samples in the window: too few for d_tau",
                           path=path)
    # the integrated form of (4d) on the rate samples' stamps (robust to stamp jitter: a
    # misplaced sample errs by tau x delta once instead of by tau x delta / dt in a difference)
    q = om @ J.T  # J Omega (J symmetric)
    integ = q + _gyroscopic_integral(tw, om, J, wrench) - wrench.integral(tw)[:, 1:]
    d_tau, n_dt = derivative_lowpassed(tw, integ, B, t_s)
    noise["d_tau"] = n_dt
    sources["d_tau"] = (f"{rate_src}, J and the applied torque: d_tau = d/dt of the low-passed "
                        "J Omega + integral(Omega x J Omega - tau) (4d), low-passed at "
                        f"{B:g} Hz")
    assumptions.append(f"d_f and d_tau are low-passed at {B:g} Hz (only the low-passed d_tau "
                       "is recoverable: a small difference of large numbers)")

    # -- the flight's estimation error -------------------------------------------------------
    est_R = est_om = None
    mv_ok = np.isfinite(mv_R.reshape(len(mv_R), -1)).all(axis=1)
    if imu is not None and int(mv_ok.sum()) >= 2:
        R_true = slerp(tv[mv_ok], mv_R[mv_ok], t_s)
        R_imu = slerp(ti, i_R, t_s)
        est_R = np.einsum("nji,njk->nik", R_true, R_imu)  # R_true^T R_imu
        outside = (t_s < tv[mv_ok][0]) | (t_s > tv[mv_ok][-1])
        est_R[outside] = np.nan
        sources["est_err_R"] = ("the IMU orientation (the onboard attitude estimate) against "
                                "the mocap attitude, R_err = R_mocap^T R_imu")
    rs = _get(streams, "relative_state")
    est_s = est_ev = None
    if rs is not None:
        r_ns, r_s, r_ev = _sorted(rs, "s", "e_v", dropped=dropped, what="logged estimate")
        j = np.searchsorted(r_ns, stamp_ns, side="right") - 1
        ok = j >= 0
        est_s = np.full((len(t_s), 3), np.nan)
        est_ev = np.full((len(t_s), 3), np.nan)
        est_s[ok] = r_s[j[ok]] - s_true[ok]
        est_ev[ok] = r_ev[j[ok]] - ev_true[ok]
        sources["est_err"] = ("logged /estimator/relative_state (newest with stamp <= each "
                              "command) minus the mocap truth of s and e_v")
        noise["est_err_s"] = float(math.hypot(noise["vehicle_p"], tgt_sm.noise[0]))
        noise["est_err_ev"] = float(math.hypot(noise["vehicle_v"], tgt_sm.noise[1]))
    else:
        assumptions.append("no logged estimate (/estimator/relative_state): the estimation "
                           f"error is unknown; {_options_text(opts)}")

    assumptions.extend(dropped)
    rec = Reconstruction(
        t_s=t_s, stamp_ns=stamp_ns, x0=x0, target_p=target_p, target_v=target_v,
        target_a=target_a, target_R=target_R, d_f=d_f, d_tau=d_tau, est_err_s=est_s,
        est_err_ev=est_ev, f_log=f_log, tau_log=tau_log, applied_f=applied_f,
        applied_tau=applied_tau, sources=sources, noise=noise, assumptions=assumptions,
        bandwidth_hz=B, sg_window_s=W, sg_polyorder=po,
        saturated=sat if mode != "commanded" else None, accel_bias=bias, estimators=opts,
        s_true=s_true, ev_true=ev_true, mocap_clock_offset_s=clock_off,
        mocap_clock_fit_s=clock_fit.offset_s if clock_fit.measured else None,
        mocap_clock_fit_sigma_s=clock_fit.sigma_s if clock_fit.measured else None,
        mocap_clock_why=clock_fit.why, est_err_R=est_R, est_err_omega=est_om,
        d_f_smoothing=d_f_smoothing)
    return rec


#: a fitted mocap clock offset is removed when it exceeds both [s] and this many sigmas
CLOCK_MIN_OFFSET_S = 0.002
CLOCK_MIN_SIGMAS = 5.0
#: the clock offset is fitted per segment of this length [s] (the median decides)
CLOCK_SEGMENT_S = 6.0


def _mean_gyroscopic(om: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(M-1, 3) the mean of Omega x J Omega over each interval between samples, for Omega
    linear in time on the interval (Omega = O + s D, s in [0, 1]):
    O x JO + (O x JD + D x JO)/2 + (D x JD)/3. Exact where the trapezoid rule is not: in the
    first milliseconds of a flight the rates change by tens of rad/s per sample."""
    O, D = om[:-1], om[1:] - om[:-1]
    JO, JD = O @ J.T, D @ J.T
    return (np.cross(O, JO) + 0.5 * (np.cross(O, JD) + np.cross(D, JO))
            + np.cross(D, JD) / 3.0)


def _gyroscopic_integral(tw: np.ndarray, om: np.ndarray, J: np.ndarray,
                         wrench: AppliedWrench) -> np.ndarray:
    """(M, 3) the integral of Omega x J Omega from tw[0] to each rate sample's stamp.

    Between two rate samples the rates follow the applied torque's steps: by (4d),
    Omega(t) = Omega_k + J^-1 (T(t) - T(t_k)) + (t - t_k)/dt c with T the integral of the
    applied torque and the constant c (the disturbance and gyroscopic share) fixed by
    Omega(t_k+1). On the grid of the rate stamps and the command stamps between them Omega is
    then linear in time on every sub-interval and :func:`_mean_gyroscopic` is exact there.
    (With plain linear interpolation between rate samples, the first milliseconds of a flight,
    hundreds of N m for 2 ms, leave a 0.3 N m error in the low-passed d_tau.)"""
    c = wrench.c
    G = np.union1d(tw, c[(c > tw[0]) & (c < tw[-1])])
    Ji = np.linalg.inv(J)
    T = wrench.integral(G)[:, 1:]
    k = np.searchsorted(tw, G, side="right") - 1
    k = np.clip(k, 0, len(tw) - 2)
    Tk = wrench.integral(tw)[:, 1:]
    dt = np.diff(tw)
    corr = (om[1:] - om[:-1]) - (Tk[1:] - Tk[:-1]) @ Ji.T  # Omega_k+1 - Omega_k - J^-1 dT
    u = ((G - tw[k]) / dt[k])[:, None]
    omG = om[k] + (T - Tk[k]) @ Ji.T + u * corr[k]
    cum = np.zeros((len(G), 3))
    cum[1:] = np.cumsum(_mean_gyroscopic(omG, J) * np.diff(G)[:, None], axis=0)
    idx = np.searchsorted(G, tw)
    return cum[idx]


def disturbance_fn(rec: Reconstruction) -> DistFn:
    """The plant's disturbance callable ``dist(t, px, py, pz, R9) -> (d_f x, y, z [m/s^2,
    world], d_tau x, y, z [N m, body])`` (:class:`quadlog.sim.plant.QuadPlant`), interpolating
    ``rec.d_f`` and ``rec.d_tau`` linearly in t [s, the clock of ``rec.t_s``] and holding the
    end values outside. It ignores the state (the disturbances are functions of time):
    set ``plant.dist_time_only = True``."""
    ts = rec.t_s.tolist()
    D = np.hstack([rec.d_f, rec.d_tau]).tolist()
    n = len(ts)
    first = tuple(D[0])
    last = tuple(D[-1])

    def dist(t: float, px: float, py: float, pz: float,
             R9: Any) -> tuple[float, float, float, float, float, float]:
        if t <= ts[0]:
            return first
        if t >= ts[-1]:
            return last
        j = bisect.bisect_right(ts, t, 1, n) - 1
        t0 = ts[j]
        u = (t - t0) / (ts[j + 1] - t0)
        a = D[j]
        b = D[j + 1]
        return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2]),
                a[3] + u * (b[3] - a[3]), a[4] + u * (b[4] - a[4]), a[5] + u * (b[5] - a[5]))

    return dist
