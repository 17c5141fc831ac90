"""What the mocap clock fit (:mod:`quadlog.estimation.mocap_clock`) reads, prepared from a log's
streams one way for both of its users: the what-if reconstruction (quadlog.whatif.reconstruct,
which goes on to reconstruct the rest of the flight) and the replay (quadlog.replay.clock, which
stops at the fit and applies its rule to the mocap truth).

The stages, in the order both call them: the commands of the window (:func:`window_commands`),
the span of data the filters use (:func:`filter_span`), the wrench that acted
(:func:`applied_wrench`), the vehicle's mocap (:func:`sorted_stream`), the IMU on its own clock
(:func:`imu_on_clock`), its world acceleration (:func:`world_accel`) and the fit on the IMU's
prediction (:func:`fit_clock`). :func:`fit_mocap_clock` strings them together as the
reconstruction does with its default options, so that the replay's fit is the what-if's to the
bit (tests/test_replay_mocap_clock.py). Formulas: docs/equations.md, "What-if reconstruction"
and "Mocap clock".

Pure numpy: no I/O library. The config's quad-X mixer model lives with the simulator's plant
(a layer above): it comes in as a callable.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.errors import MissingTopicError, QuadlogError
from quadlog.estimation.imu_stamps import regular_stamps
from quadlog.estimation.inertial import AppliedWrench, InertialModel
from quadlog.estimation.mocap_clock import ClockFit, fit_offset

#: the simulator's applied-wrench topic (quadlog.sim.runner.APPLIED_TOPIC), as a stream key
APPLIED = "applied"
#: IMU stamps whose jitter about their regular clock is below this [s] are kept as logged
MIN_JITTER_S = 1e-5
#: IMU samples a window needs for the IMU to be used
MIN_IMU_SAMPLES = 8
#: the reason of a fit not made for want of an accelerometer (none, or one that reads all zero)
NO_ACCELEROMETER = "no accelerometer: the mocap clock is not fitted"
#: the longest span [s] the mocap clock fit uses: the offset is one constant, and 120 s of a
#: landing give it a sigma well under a millisecond (segments of a few seconds each), while the
#: IMU's prediction over a whole hour-long window (InertialModel on ~2 M grid points, several
#: (n, 9) arrays) peaked at 2.1 GB in a 60-min replay (benchmarks/bench_replay_long.py)
MAX_FIT_SPAN_S = 120.0
#: (f (N,), tau (N, 3)) -> (f, tau, saturated (N,) bool): the config's mixer on each command
MixerFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def present(streams: Mapping[str, Any], role: str) -> Any:
    """The stream of ``role``, None when absent or empty."""
    s = streams.get(role)
    if s is None or len(np.asarray(s.stamp_ns)) == 0:
        return None
    return s


def sorted_stream(stream: Any, *names: str, dropped: list[str] | None = None,
                  what: str = "") -> tuple[np.ndarray, ...]:
    """(stamp_ns, *arrays) sorted by stamp, repeated stamps dropped (the last sample of each
    kept) and samples with a non-finite value dropped (counted into ``dropped``)."""
    ns = np.asarray(stream.stamp_ns, dtype=np.int64)
    arrs = [np.asarray(getattr(stream, n), dtype=float) for n in names]
    if ns.size > 1 and np.any(np.diff(ns) < 0):
        o = np.argsort(ns, kind="stable")
        ns = ns[o]
        arrs = [a[o] for a in arrs]
    ok = np.ones(ns.size, dtype=bool)
    for a in arrs:
        ok &= np.isfinite(a.reshape(ns.size, -1)).all(axis=1)
    if ns.size > 1:
        ok &= np.r_[np.diff(ns) > 0, True]
    if not ok.all():
        n_bad = int(np.sum(~ok))
        if dropped is not None:
            dropped.append(f"{what or getattr(stream, 'role', '') or 'a stream'}: {n_bad} "
                           "samples with a repeated stamp or a non-finite value dropped")
        ns = ns[ok]
        arrs = [a[ok] for a in arrs]
    return (ns, *arrs)


@dataclass(frozen=True)
class Commands:
    """The logged commands, all of them and the window's (``sel``)."""

    ns: np.ndarray  # (M,) int64, every command stamp, sorted
    f: np.ndarray  # (M,) [N]
    tau: np.ndarray  # (M, 3) [N m, FRD]
    sel: np.ndarray  # (M,) bool: within the window
    stamp_ns: np.ndarray  # (N,) the window's stamps
    base: int  # the window's first stamp [ns]: the clock's zero
    t_s: np.ndarray  # (N,) the window's stamps, seconds from base
    tc_all: np.ndarray  # (M,) every command on the window's clock [s]


def window_commands(stream: Any, t0_s: float | None, t1_s: float | None,
                    dropped: list[str], path: str | None = None) -> Commands:
    """The commands and the window [t0_s, t1_s] (seconds from the first command stamp; None:
    from the first / to the last). Fewer than two commands in it: QuadlogError."""
    ns, f, tau = sorted_stream(stream, "f", "tau", dropped=dropped, what="commands")
    if len(ns) == 0:
        raise MissingTopicError(f"none of the {len(np.asarray(stream.stamp_ns))} logged "
                                "commands is usable (each has a non-finite thrust or torque)",
                                path=path)
    base_all = int(ns[0])
    lo_ns = base_all + (int(round(t0_s * 1e9)) if t0_s is not None else 0)
    hi_ns = (base_all + int(round(t1_s * 1e9))) if t1_s is not None else int(ns[-1])
    sel = (ns >= lo_ns) & (ns <= hi_ns)
    if int(sel.sum()) < 2:
        raise QuadlogError(f"the window [{t0_s}, {t1_s}] s holds {int(sel.sum())} command "
                           "stamps; a reconstruction needs at least 2", path=path)
    stamp_ns = ns[sel]
    base = int(stamp_ns[0])
    return Commands(ns=ns, f=f, tau=tau, sel=sel, stamp_ns=stamp_ns, base=base,
                    t_s=(stamp_ns - base) * 1e-9, tc_all=(ns - base) * 1e-9)


def filter_span(cmd: Commands, window_s: float, bandwidth_hz: float) -> tuple[float, float]:
    """The data used [s, the window's clock]: the window plus a margin for the filters
    (max(3 / bandwidth, 2 x the Savitzky-Golay window)), within the command span."""
    margin = max(3.0 / bandwidth_hz, 2.0 * window_s)
    return (max(cmd.tc_all[0], cmd.t_s[0] - margin), min(cmd.tc_all[-1], cmd.t_s[-1] + margin))


def fit_span(span: tuple[float, float]) -> tuple[float, float]:
    """The part of the filters' ``span`` the clock fit uses: all of it up to MAX_FIT_SPAN_S,
    else the MAX_FIT_SPAN_S in its middle (the analysis window is the airborne one: its middle
    is flight, its ends may be take-off and touch-down)."""
    if span[1] - span[0] <= MAX_FIT_SPAN_S:
        return span
    mid = 0.5 * (span[0] + span[1])
    return (mid - 0.5 * MAX_FIT_SPAN_S, mid + 0.5 * MAX_FIT_SPAN_S)


#: what a long window's fit reads around its span [s]: room for the regular clock's blocks
#: and the filters at its edges
FIT_MARGIN_S = 1.0


def stream_around(stream: Any, base: int, lo: float, hi: float, *names: str) -> Any:
    """A stream's samples stamped within [lo, hi] [s from ``base``] (copies of that part
    only: the fit of a long window never holds a whole stream)."""
    from types import SimpleNamespace

    ns = np.asarray(stream.stamp_ns, dtype=np.int64)
    t = (ns - base) * 1e-9
    k = np.flatnonzero((t >= lo) & (t <= hi))
    return SimpleNamespace(stamp_ns=ns[k], role=getattr(stream, "role", ""),
                           **{n: np.asarray(getattr(stream, n))[k] for n in names})


def long_window_fit(cmd: Commands, applied: Any, actuators: str, vehicle: Any,
                    mixer: MixerFn | None, imu_stream: Any, imu_stamps: str, tv: np.ndarray,
                    p: np.ndarray, span: tuple[float, float], path: str | None = None
                    ) -> ClockFit:
    """The fit of a window longer than MAX_FIT_SPAN_S (``fit_span(span) != span``), the same
    for the replay and the what-if, on what lies around the fit's span only (its margin
    FIT_MARGIN_S): the commands and the wrench that acted (:func:`applied_wrench` on them),
    the vehicle's mocap (``tv``, ``p``: sorted, on the window's clock), and the IMU, its
    regular clock fitted on that part. An hour-long window's whole streams peaked at 2.1 GB
    in the replay."""
    m, g = float(vehicle.m), float(vehicle.g)
    fs = fit_span(span)
    lo, hi = fs[0] - FIT_MARGIN_S, fs[1] + FIT_MARGIN_S
    k = (cmd.tc_all >= lo) & (cmd.tc_all <= hi)
    if int(k.sum()) < 2:
        return ClockFit(why=f"{int(k.sum())} commands in the fit's middle "
                            f"{MAX_FIT_SPAN_S:g} s of the window")
    near = Commands(ns=cmd.ns[k], f=cmd.f[k], tau=cmd.tau[k], sel=cmd.sel[k],
                    stamp_ns=cmd.stamp_ns, base=cmd.base, t_s=cmd.t_s, tc_all=cmd.tc_all[k])
    # the applied samples from a little before the first command: each command takes the
    # newest applied sample stamped at or before it (applied_wrench)
    ap = (None if applied is None else
          stream_around(applied, cmd.base, lo - FIT_MARGIN_S, hi, "f", "tau"))
    wrench = applied_wrench(vehicle, near, ap, actuators, mixer, [], path).wrench
    j = (tv >= lo) & (tv <= hi)
    imu = imu_on_clock(stream_around(imu_stream, cmd.base, lo, hi, "R", "omega", "accel"),
                       cmd.base, fs, imu_stamps, [])
    if not imu.usable:
        return ClockFit(why=f"{imu.n_inside} IMU samples in the fit's middle "
                            f"{MAX_FIT_SPAN_S:g} s of the window")
    if not imu.has_accel:
        return ClockFit(why=NO_ACCELEROMETER)
    model, tk, Rk, raw0 = fit_model(imu, span, wrench, m, g, path)
    return fit_clock(model, tv[j], p[j], tk, raw0, Rk, wrench, m,
                     float(cmd.tc_all[-1] - cmd.tc_all[0]))


def fit_model(imu: ImuOnClock, span: tuple[float, float], wrench: AppliedWrench, m: float,
              g: float, path: str | None = None
              ) -> tuple[InertialModel, np.ndarray, np.ndarray, np.ndarray]:
    """(model, tk, Rk, raw d_f): the IMU's prediction :func:`fit_clock` fits the mocap clock
    on, over :func:`fit_span` of ``span``."""
    fs = fit_span(span)
    tk, Rk, raw0 = world_accel(imu, fs, wrench, m, path)
    return InertialModel.build(tk, raw0, Rk, wrench, m, g, fs), tk, Rk, raw0


@dataclass(frozen=True)
class Applied:
    """The wrench that acted on the plant."""

    mode: str  # "logged", "mixer" or "commanded"
    w: np.ndarray  # (M, 4) the setpoint (f, tau) from each command stamp on
    n_inexact: int  # "logged": command stamps without an applied sample of their own
    lag_s: float  # the motor lag between the setpoint and the acting wrench
    wrench: AppliedWrench


def applied_wrench(vehicle: Any, cmd: Commands, applied: Any, actuators: str,
                   mixer: MixerFn | None, dropped: list[str],
                   path: str | None = None) -> Applied:
    """The wrench that acted: "auto" is the simulator's logged applied wrench (``applied``,
    a command-like stream) when there is one, else the config's mixer (``mixer``) when
    ``vehicle.motor_limits`` is on, else the commands themselves; through the first-order motor
    lag when ``vehicle.motor_lag`` is on."""
    m, g = float(vehicle.m), float(vehicle.g)
    lag_s = (float(getattr(vehicle, "motor_time_constant", 0.0))
             if getattr(vehicle, "motor_lag", False) else 0.0)
    mode = actuators
    if mode == "auto":
        mode = ("logged" if applied is not None
                else "mixer" if getattr(vehicle, "motor_limits", False) else "commanded")
    if mode == "logged" and applied is None:
        raise MissingTopicError("actuators 'logged' needs the applied wrench "
                                "(/sim/actuator/wrench); the log has none", path=path)
    n_inexact = 0
    if mode == "logged":
        a_ns, a_f, a_tau = sorted_stream(applied, "f", "tau", dropped=dropped,
                                         what="applied wrench")
        j = np.clip(np.searchsorted(a_ns, cmd.ns, side="right") - 1, 0, None)
        w = np.column_stack([a_f[j], a_tau[j]])
        n_inexact = int(np.sum(a_ns[j] != cmd.ns))
    elif mode == "mixer":
        if mixer is None:
            raise QuadlogError("actuators 'mixer' needs the config's mixer model", path=path)
        fa, ta, _ = mixer(cmd.f, cmd.tau)
        w = np.column_stack([fa, ta])
    else:
        w = np.column_stack([cmd.f, cmd.tau])
    return Applied(mode=mode, w=w, n_inexact=n_inexact, lag_s=lag_s,
                   wrench=AppliedWrench(cmd.tc_all, w, (m * g, 0.0, 0.0, 0.0), lag_s))


@dataclass(frozen=True)
class ImuOnClock:
    """The IMU on the window's clock [s], sorted, its stamps put back on the sensor's regular
    clock when they sit on one (:func:`quadlog.estimation.imu_stamps.regular_stamps`)."""

    t: np.ndarray
    R: np.ndarray  # (n, 3, 3) orientation, body FRD -> world
    omega: np.ndarray  # (n, 3) [rad/s]
    accel: np.ndarray  # (n, 3) specific force [m/s^2, body]
    jitter_s: float | None  # the jitter removed (None: the stamps as logged)
    n_ambiguous: int  # samples dropped for an ambiguous tick
    n_inside: int  # samples within the span

    @property
    def usable(self) -> bool:
        """Enough samples within the span (MIN_IMU_SAMPLES) for the IMU to be used."""
        return self.n_inside >= MIN_IMU_SAMPLES

    @property
    def has_accel(self) -> bool:
        """The accelerometer reads something (an all-zero one is no accelerometer)."""
        return self.usable and bool(np.any(self.accel != 0.0))


def imu_on_clock(imu: Any, base: int, span: tuple[float, float], imu_stamps: str,
                 dropped: list[str]) -> ImuOnClock:
    """The IMU stream on the window's clock (``base`` [ns] its zero); ``imu_stamps``: "auto"
    (regularised when jittered about a regular clock) or "as-logged". Too few samples within
    ``span`` are reported into ``dropped`` (``usable`` False)."""
    i_ns, i_R, i_om, i_acc = sorted_stream(imu, "R", "omega", "accel", dropped=dropped,
                                           what="IMU")
    ti = (i_ns - base) * 1e-9
    jitter, n_amb = None, 0
    if imu_stamps == "auto":
        t_reg, kept, jit = regular_stamps(ti)
        if jit is not None and jit > MIN_JITTER_S:
            n_amb = int(np.sum(~kept))
            ti, i_R, i_om, i_acc = t_reg, i_R[kept], i_om[kept], i_acc[kept]
            jitter = jit
    inside = int(np.sum((ti >= span[0]) & (ti <= span[1])))
    if inside < MIN_IMU_SAMPLES:
        dropped.append(f"IMU: {inside} usable samples in the window, not used")
    return ImuOnClock(t=ti, R=i_R, omega=i_om, accel=i_acc, jitter_s=jitter, n_ambiguous=n_amb,
                      n_inside=inside)


def world_accel(imu: ImuOnClock, span: tuple[float, float], wrench: AppliedWrench, m: float,
                path: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tk, Rk, raw d_f): the IMU samples in (span[0], span[1]], their attitude and the raw
    d_f of (4b) without the bias, R a_imu + (f/m) R e3 (f: the thrust acting just before)."""
    k = (imu.t > span[0]) & (imu.t <= span[1])
    if int(k.sum()) < MIN_IMU_SAMPLES:
        raise QuadlogError(f"{int(k.sum())} IMU samples in the window: too few for d_f",
                           path=path)
    tk, Rk, ak = imu.t[k], imu.R[k], imu.accel[k]
    f_before = wrench.before(tk)[:, 0]
    e3 = np.array([0.0, 0.0, 1.0])
    return tk, Rk, np.einsum("nij,nj->ni", Rk, ak + (f_before / m)[:, None] * e3)


def fit_clock(model: InertialModel, tv: np.ndarray, p: np.ndarray, tk: np.ndarray,
              d_f_raw: np.ndarray, Rk: np.ndarray, wrench: AppliedWrench, m: float,
              log_span_s: float | None) -> ClockFit:
    """The mocap clock fit on the IMU's prediction ``model`` (:func:`fit_offset` and its
    rule), the IMU's world acceleration (raw d_f minus the applied thrust's) setting its
    whitening."""
    a_world = d_f_raw - (wrench.before(tk)[:, 0] / m)[:, None] * Rk[:, :, 2]
    return fit_offset(model, tv, p, a_world=a_world, t_imu=tk, log_span_s=log_span_s)


def fit_mocap_clock(streams: Mapping[str, Any], cfg: Any, *, t0_s: float | None = None,
                    t1_s: float | None = None, mixer: MixerFn | None = None,
                    path: str | None = None) -> ClockFit:
    """The mocap clock fit and its rule's decision exactly as the what-if reconstruction makes
    them with its default options on the same streams and window (the same commands, span,
    applied wrench, mocap samples, IMU stamps and fit), without reconstructing the rest.

    ``streams``: ``{role: stream}`` with "command", "mocap_vehicle", "imu" and optionally
    APPLIED; ``cfg``: the flight's config (vehicle, ``[whatif]`` windows); ``mixer``: the
    config's mixer model on the commands (needed when ``vehicle.motor_limits`` is on and the
    log has no applied wrench). Not fitted (``ClockFit.measured`` False, ``why`` says why)
    without commands, mocap of the vehicle or an accelerometer; raises QuadlogError on a
    window of fewer than two commands."""
    for role, what in (("command", "no commands: the IMU's prediction needs the thrust"),
                       ("mocap_vehicle", "no mocap of the vehicle"), ("imu", "no IMU")):
        if present(streams, role) is None:
            return ClockFit(why=what)
    wi = getattr(cfg, "whatif", None)
    W = float(getattr(wi, "sg_window_s", 0.5))
    B = float(getattr(wi, "bandwidth_hz", 5.0))
    veh = cfg.vehicle
    m, g = float(veh.m), float(veh.g)
    dropped: list[str] = []
    cmd = window_commands(streams["command"], t0_s, t1_s, dropped, path)
    span = filter_span(cmd, W, B)
    mv_ns, mv_p, _ = sorted_stream(streams["mocap_vehicle"], "p", "R", dropped=dropped,
                                   what="mocap of the vehicle")
    if len(mv_ns) < 2:
        return ClockFit(why=f"mocap of the vehicle: {len(mv_ns)} usable samples")
    tv = (mv_ns - cmd.base) * 1e-9
    if fit_span(span) != span:
        return long_window_fit(cmd, present(streams, APPLIED), "auto", veh, mixer,
                               streams["imu"], "auto", tv, mv_p, span, path)
    wr = applied_wrench(veh, cmd, present(streams, APPLIED), "auto", mixer, dropped, path)
    imu = imu_on_clock(streams["imu"], cmd.base, span, "auto", dropped)
    if not imu.has_accel:
        return ClockFit(why=NO_ACCELEROMETER)
    model, tk, Rk, raw0 = fit_model(imu, span, wr.wrench, m, g, path)
    return fit_clock(model, tv, mv_p, tk, raw0, Rk, wr.wrench, m,
                     float(cmd.tc_all[-1] - cmd.tc_all[0]))
