"""Reconstruction of a logged flight for the closed-loop counterfactual replay (``quadlog whatif``).

From the streams of one log (already read by bagio, paper frames: world z down, body FRD) this
module reconstructs what a re-flight of the plant (4a)-(4d) needs, on the log's command stamps:

* the initial state x0 = (p, v, R, Omega) at the first command of the window (mocap + IMU);
* the target's trajectory p_t, v_t, a_t (and attitude) from its mocap pose by a Savitzky-Golay
  smoothing differentiator (window ``[whatif] sg_window_s``);
* the external disturbances of the plant as time series, low-passed at ``[whatif]
  bandwidth_hz``:
  - d_f of (4b) [m/s^2, world] from the IMU's specific force, the applied thrust and the
    attitude: d_f = R (a_imu - b_a) + (f/m) R e3 (b_a: accelerometer bias estimated against the
    mocap acceleration); without an accelerometer from the mocap acceleration,
    d_f = a - g e3 + (f/m) R e3. NOT the paper's eta_f = -dv_t/dt + d_f of (7): the target's
    acceleration is reconstructed separately and is not part of d_f;
  - d_tau of (4d) [N m, body] from the gyro: over each interval between two gyro samples,
    d_tau = J (Omega_k+1 - Omega_k)/dt + mean(Omega x J Omega) - mean(tau_applied), then
    low-passed (the difference of two large numbers when the torques are large: only the
    low-passed d_tau is recoverable);
* the wrench that acted (commanded is not applied): the simulator's logged applied wrench
  (/sim/actuator/wrench), or the config's quad-X mixer model, or the commands themselves, each
  with the assumption stated;
* the flight estimator's error: the logged /estimator/relative_state minus the mocap truth of
  s and e_v, so that a counterfactual controller can be given the same errors.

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
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadlog.config import Config
from quadlog.errors import MissingTopicError, QuadlogError

#: the estimator options of a re-flight and what each needs from the log
ESTIMATOR_NEEDS: dict[str, tuple[str, ...]] = {
    "replayed-error": ("mocap_vehicle", "mocap_target", "command", "relative_state"),
    "ideal": ("mocap_vehicle", "mocap_target", "command"),
    "vision": ("mocap_vehicle", "mocap_target", "command", "image"),
}
#: what the roles are called in messages
ROLE_TEXT = {"mocap_vehicle": "mocap of the vehicle", "mocap_target": "mocap of the target",
             "command": "logged commands", "relative_state": "the logged estimate "
             "(/estimator/relative_state)", "image": "camera images", "imu": "IMU"}
#: the simulator's applied-wrench topic (quadlog.sim.runner.APPLIED_TOPIC), as a stream key
APPLIED = "applied"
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

    #: (N, 3) the mocap truth of s = p - p_t [m] and e_v = v - v_t [m/s] (Savitzky-Golay)
    s_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ev_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n(self) -> int:
        """Number of command stamps N."""
        return int(self.t_s.shape[0])


def estimator_options(roles: Iterable[str]) -> dict[str, str | None]:
    """For each estimator option of a re-flight: None if the log allows it, else the reason
    ("needs X; the log has no Y"). ``roles``: the roles the log has (``log.roles``; "image"
    stands for raw or compressed images)."""
    have = set(roles)
    if "image_compressed" in have:
        have.add("image")
    out: dict[str, str | None] = {}
    for name, needs in ESTIMATOR_NEEDS.items():
        missing = [r for r in needs if r not in have]
        out[name] = None if not missing else (
            f"needs {' + '.join(ROLE_TEXT[r] for r in needs)}; the log has no "
            f"{', '.join(ROLE_TEXT[r] for r in missing)}")
    return out


def _options_text(opts: Mapping[str, str | None]) -> str:
    ok = [k for k, v in opts.items() if v is None]
    parts = "; ".join(f"{k} {v}" for k, v in opts.items() if v is not None)
    head = (f"estimator options that remain: {', '.join(ok)}" if ok
            else "no estimator option remains")
    return f"{head} ({parts})" if parts else head


# ---------------------------------------------------------------------------------------------
# filters


def _uniform(t: np.ndarray, x: np.ndarray, h: float | None = None
             ) -> tuple[np.ndarray, np.ndarray, float]:
    """Linear resampling of samples (t (M,) increasing, x (M, k)) on a uniform grid of step h
    (default: the median sample spacing). Returns (grid, values, h)."""
    if h is None:
        d = np.diff(t)
        d = d[d > 0]
        h = float(np.median(d)) if d.size else 1.0
    n = max(int(math.floor((t[-1] - t[0]) / h + 1e-9)) + 1, 1)
    tg = t[0] + h * np.arange(n)
    xg = np.column_stack([np.interp(tg, t, x[:, i]) for i in range(x.shape[1])])
    return tg, xg, h


def _butter(bandwidth_hz: float, h: float) -> tuple[Any, float]:
    from scipy.signal import butter

    fs = 1.0 / h
    b = min(float(bandwidth_hz), 0.45 * fs)
    return butter(2, b, fs=fs, output="sos"), b


def _filt(sos: Any, x: np.ndarray) -> np.ndarray:
    from scipy.signal import sosfiltfilt

    n = x.shape[0]
    pad = min(n - 1, 3 * 5)
    if n < 2:
        return x.copy()
    return np.asarray(sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=pad))


def _noise_gain(sos: Any, h: float, bandwidth_hz: float, differenced: bool = False) -> float:
    """sqrt(sum h_k^2) of the forward-backward filter: the std of its output for unit white
    input noise. ``differenced``: the input noise is a first difference of white noise
    (x_k = (n_k+1 - n_k)/dt, as the derivative of a noisy gyro), scaled to unit std: then the
    output std is ||L * [1, -1]|| / sqrt(2), far below the white-noise gain (a differenced
    noise has little power at low frequency)."""
    n = int(max(40.0 / (bandwidth_hz * h), 64))
    d = np.zeros((2 * n + 1, 1))
    d[n, 0] = 1.0
    if differenced:
        d[n + 1, 0] = -1.0
        d /= math.sqrt(2.0)
    y = _filt(sos, d)
    return float(np.sqrt(np.sum(y * y)))


def lowpass(t_s: np.ndarray, x: np.ndarray, bandwidth_hz: float,
            t_out: np.ndarray | None = None, h: float | None = None) -> np.ndarray:
    """The reconstruction's low-pass: samples (t_s (M,), x (M, k)) resampled linearly on a
    uniform grid (step h, default the median spacing), filtered by a 2nd-order Butterworth at
    ``bandwidth_hz`` forward and backward (zero phase, -6 dB at bandwidth_hz), and interpolated
    at ``t_out`` (default t_s). The definition of "low-passed" for d_f and d_tau, and for the
    truth they are tested against."""
    t_s = np.asarray(t_s, dtype=float)
    x2 = np.asarray(x, dtype=float).reshape(len(t_s), -1)
    tg, xg, hh = _uniform(t_s, x2, h)
    sos, _ = _butter(bandwidth_hz, hh)
    yg = _filt(sos, xg)
    tq = t_s if t_out is None else np.asarray(t_out, dtype=float)
    out = np.column_stack([np.interp(tq, tg, yg[:, i]) for i in range(yg.shape[1])])
    return out.reshape((len(tq),) + np.asarray(x).shape[1:])


@dataclass
class _Smooth:
    """Savitzky-Golay position, velocity, acceleration of a mocap track on a uniform grid."""

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    sigma_p: float  # estimated mocap position noise [m]
    noise: tuple[float, float, float]  # std of the smoothed p, v, a [m, m/s, m/s^2]
    edge_noise: tuple[float, float, float]  # the same at the first and last samples

    def at(self, tq: np.ndarray, which: str) -> np.ndarray:
        x = getattr(self, which)
        return np.column_stack([np.interp(tq, self.t, x[:, i]) for i in range(3)])


def _savgol(t: np.ndarray, p: np.ndarray, window_s: float, polyorder: int,
            what: str) -> _Smooth:
    from scipy.signal import savgol_coeffs, savgol_filter

    tg, pg, h = _uniform(t, p)
    n = int(round(window_s / h)) | 1
    n = max(n, (polyorder + 1) | 1 if (polyorder + 1) % 2 else polyorder + 2)
    if len(tg) < n:
        raise QuadlogError(f"{what}: {len(tg)} samples over {tg[-1] - tg[0]:.3g} s, fewer than "
                           f"one Savitzky-Golay window ([whatif] sg_window_s = {window_s:g} s "
                           f"= {n} samples at {1 / h:.4g} Hz)")
    sp = savgol_filter(pg, n, polyorder, deriv=0, delta=h, axis=0, mode="interp")
    sv = savgol_filter(pg, n, polyorder, deriv=1, delta=h, axis=0, mode="interp")
    sa = savgol_filter(pg, n, polyorder, deriv=2, delta=h, axis=0, mode="interp")
    c0 = savgol_coeffs(n, polyorder, deriv=0)
    c1 = savgol_coeffs(n, polyorder, deriv=1, delta=h)
    c2 = savgol_coeffs(n, polyorder, deriv=2, delta=h)
    # residual (I - S) n of a projection: var = sigma^2 (1 - c0[mid]); interior samples only
    k = n // 2
    r = (pg - sp)[k:len(pg) - k] if len(pg) > 2 * k + 2 else pg - sp
    sig = float(np.sqrt(np.mean(r * r)) / math.sqrt(max(1.0 - c0[k], 1e-6)))
    noise = (sig * float(np.linalg.norm(c0)), sig * float(np.linalg.norm(c1)),
             sig * float(np.linalg.norm(c2)))
    edge = tuple(sig * float(np.linalg.norm(savgol_coeffs(n, polyorder, deriv=d, delta=h,
                                                          pos=0)))
                 for d in (0, 1, 2))
    return _Smooth(tg, sp, sv, sa, sig, noise, (edge[0], edge[1], edge[2]))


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

    def at(self, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _interp3(tq, self.tr, self.r) + _interp3(tq, self.ti, self.P)
        v = _interp3(tq, self.tr, self.dr) + _interp3(tq, self.ti, self.V)
        return p, v


def _inertial_track(tv: np.ndarray, p: np.ndarray, tk: np.ndarray, d_f_raw: np.ndarray,
                    Rk: np.ndarray, wrench: AppliedWrench, m: float, g: float,
                    span: tuple[float, float], window_s: float, polyorder: int,
                    what: str) -> _Track:
    """Mocap positions aided by the IMU: p(t) = P(t) + r(t) with P the double integral of the
    vehicle's acceleration (4b), dv/dt = g e3 + d_f - (f/m) R e3, where d_f is the raw
    d_f = R (a_imu - b_a) + (f/m) R e3 at the IMU stamps tk (smooth: noise only) and the
    thrust term is integrated with the applied thrust's exact zero-order hold (its steps fall
    between IMU samples), over the commands' span (d_f held at its end values outside tk); r = p_mocap - P is smooth (integration drift, the bias residual), so
    a long Savitzky-Golay window suits it; v = V + dr/dt. Mocap samples outside the span are
    not used."""
    G = np.union1d(tk, wrench.c[(wrench.c >= span[0]) & (wrench.c <= span[1])])
    dG = np.diff(G)
    f_mean = np.diff(wrench.integral(G)[:, 0]) / dG
    Re3 = _interp3(G, tk, Rk[:, :, 2])
    Re3 /= np.linalg.norm(Re3, axis=1, keepdims=True)
    df = _interp3(G, tk, d_f_raw)
    a_mean = 0.5 * (df[1:] + df[:-1]) - (f_mean / m)[:, None] * 0.5 * (Re3[1:] + Re3[:-1])
    a_mean[:, 2] += g
    V = np.zeros((len(G), 3))
    V[1:] = np.cumsum(a_mean * dG[:, None], axis=0)
    P = np.zeros((len(G), 3))
    P[1:] = np.cumsum(0.5 * (V[1:] + V[:-1]) * dG[:, None], axis=0)
    k = (tv >= G[0]) & (tv <= G[-1])
    if int(k.sum()) < 2:
        raise QuadlogError(f"{what}: no mocap sample within the IMU's time span")
    tm = tv[k]
    r = p[k] - _interp3(tm, G, P)
    sm = _savgol(tm, r, window_s, TRACK_POLYORDER, what)
    return _Track(G, P, V, sm.t, sm.p, sm.v, (sm.noise[0], sm.noise[1]),
                  (sm.edge_noise[0], sm.edge_noise[1]))


# ---------------------------------------------------------------------------------------------
# the wrench that acted


class AppliedWrench:
    """The wrench (f, tau) acting on the plant as a function of time: each setpoint w_j (4,)
    held from its stamp c_j (zero-order hold, the simulator's rule: a command stamped t acts
    from t on), optionally through a first-order motor lag of time constant ``lag_s`` (the
    lag of each motor is linear and the same for all, so the wrench obeys w' = (w_sp - w)/lag).
    Before the first stamp: ``w_pre`` (hover m g, no torque, as the simulator holds).

    Times are float seconds on one clock (the reconstruction's: seconds from a base stamp).
    """

    def __init__(self, c: np.ndarray, w: np.ndarray, w_pre: Sequence[float],
                 lag_s: float = 0.0) -> None:
        self.c = np.asarray(c, dtype=float)
        self.w = np.asarray(w, dtype=float).reshape(-1, 4)
        self.w_pre = np.asarray(w_pre, dtype=float)
        self.lag = float(lag_s)
        n = len(self.c)
        dc = np.diff(self.c)
        # y_j: the acting wrench at c_j (continuous with lag; = w_j from c_j on without)
        y = np.empty((n, 4))
        if self.lag > 0:
            y[0] = self.w_pre
            dec = np.exp(-dc / self.lag)
            for j in range(n - 1):
                y[j + 1] = self.w[j] + (y[j] - self.w[j]) * dec[j]
        else:
            y[:] = self.w
        self.y = y
        # F_j: integral of the acting wrench from c_0 to c_j
        F = np.zeros((n, 4))
        if n > 1:
            F[1:] = np.cumsum(self._seg_integral(np.arange(n - 1), dc), axis=0)
        self.F = F

    def _seg_integral(self, j: np.ndarray, dt: np.ndarray) -> np.ndarray:
        dt = np.asarray(dt, dtype=float)[:, None]
        w = self.w[j]
        if self.lag > 0:
            return w * dt + (self.y[j] - w) * self.lag * (1.0 - np.exp(-dt / self.lag))
        return w * dt

    def before(self, t: np.ndarray) -> np.ndarray:
        """(M, 4) the wrench acting just before t (left limit: commands stamped < t)."""
        t = np.asarray(t, dtype=float)
        j = np.searchsorted(self.c, t, side="left") - 1
        out = np.empty((len(t), 4))
        pre = j < 0
        out[pre] = self.w_pre
        jj = j[~pre]
        if self.lag > 0:
            dt = (t[~pre] - self.c[jj])[:, None]
            out[~pre] = self.w[jj] + (self.y[jj] - self.w[jj]) * np.exp(-dt / self.lag)
        else:
            out[~pre] = self.w[jj]
        return out

    def integral(self, t: np.ndarray) -> np.ndarray:
        """(M, 4) the integral of the acting wrench from c_0 to t (negative before c_0)."""
        t = np.asarray(t, dtype=float)
        j = np.searchsorted(self.c, t, side="right") - 1
        out = np.empty((len(t), 4))
        pre = j < 0
        out[pre] = self.w_pre[None, :] * (t[pre] - self.c[0])[:, None]
        jj = j[~pre]
        out[~pre] = self.F[jj] + self._seg_integral(jj, t[~pre] - self.c[jj])
        return out

    def step_means(self) -> np.ndarray:
        """(N, 4) the mean acting wrench over each command period [c_j, c_j+1) (the last
        period: its setpoint's value at c_N, the period is unknown)."""
        n = len(self.c)
        out = self.y.copy() if self.lag > 0 else self.w.copy()
        if n > 1:
            dc = np.diff(self.c)
            out[:-1] = self._seg_integral(np.arange(n - 1), dc) / dc[:, None]
        return out


def _mixer_apply(cfg: Config, f: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                       np.ndarray]:
    """The config's quad-X mixer (quadlog.sim.plant.QuadXMixer) applied to every command:
    (f, tau, saturated)."""
    from quadlog.sim.plant import QuadXMixer

    mixer = QuadXMixer(cfg.vehicle)
    apply = mixer.limit
    fo = np.empty_like(f)
    to = np.empty_like(tau)
    sat = np.zeros(len(f), dtype=bool)
    for i in range(len(f)):
        fa, ta, s = apply(float(f[i]), (float(tau[i, 0]), float(tau[i, 1]), float(tau[i, 2])))
        fo[i] = fa
        to[i] = ta
        sat[i] = bool(s)
    return fo, to, sat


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


def _get(streams: Mapping[str, Any], role: str) -> Any:
    s = streams.get(role)
    if s is None or len(np.asarray(s.stamp_ns)) == 0:
        return None
    return s


def _sorted(stream: Any, *names: str) -> tuple[np.ndarray, ...]:
    ns = np.asarray(stream.stamp_ns, dtype=np.int64)
    arrs = [np.asarray(getattr(stream, n), dtype=float) for n in names]
    if ns.size > 1 and np.any(np.diff(ns) < 0):
        o = np.argsort(ns, kind="stable")
        ns = ns[o]
        arrs = [a[o] for a in arrs]
    # drop repeated stamps (keep the last sample of each)
    if ns.size > 1:
        keep = np.r_[np.diff(ns) > 0, True]
        if not keep.all():
            ns = ns[keep]
            arrs = [a[keep] for a in arrs]
    return (ns, *arrs)


def _slerp(t: np.ndarray, R: np.ndarray, tq: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    if len(t) == 1:
        return np.repeat(R[:1], len(tq), axis=0)
    sl = Slerp(t, Rotation.from_matrix(R))
    return np.asarray(sl(np.clip(tq, t[0], t[-1])).as_matrix())


def _interp3(tq: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(tq, t, x[:, i]) for i in range(x.shape[1])])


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
                roles: Iterable[str] | None = None, path: str | None = None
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
            acceleration), "none".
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
            f"no what-if reconstruction possible: the log has no "
            f"{' and no '.join(ROLE_TEXT[r] for r in missing)} (the initial state, the "
            "target's trajectory and the disturbances need mocap of both bodies and the "
            f"commands); {_options_text(opts)}", path=path)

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
    c_ns_all, f_all, tau_all = _sorted(streams["command"], "f", "tau")
    base_all = int(c_ns_all[0])
    lo_ns = base_all + (int(round(t0_s * 1e9)) if t0_s is not None else 0)
    hi_ns = (base_all + int(round(t1_s * 1e9))) if t1_s is not None else int(c_ns_all[-1])
    sel = (c_ns_all >= lo_ns) & (c_ns_all <= hi_ns)
    if int(sel.sum()) < 2:
        raise QuadlogError(f"the window [{t0_s}, {t1_s}] s holds {int(sel.sum())} command "
                           "stamps; a reconstruction needs at least 2", path=path)
    stamp_ns = c_ns_all[sel]
    base = int(stamp_ns[0])
    t_s = (stamp_ns - base) * 1e-9
    f_log, tau_log = f_all[sel], tau_all[sel]
    tc_all = (c_ns_all - base) * 1e-9  # every command on the window's clock
    # the data used: the window plus a margin for the filters (within the command span)
    margin = max(3.0 / B, 2.0 * W)
    span = (max(tc_all[0], t_s[0] - margin), min(tc_all[-1], t_s[-1] + margin))

    # -- the applied wrench ----------------------------------------------------------------
    lag_s = (float(getattr(veh, "motor_time_constant", 0.0))
             if getattr(veh, "motor_lag", False) else 0.0)
    applied = _get(streams, APPLIED)
    mode = actuators
    if mode == "auto":
        mode = ("logged" if applied is not None
                else "mixer" if getattr(veh, "motor_limits", False) else "commanded")
    if mode == "logged" and applied is None:
        raise MissingTopicError("actuators 'logged' needs the applied wrench "
                                "(/sim/actuator/wrench); the log has none", path=path)
    if mode == "logged":
        a_ns, a_f, a_tau = _sorted(applied, "f", "tau")
        j = np.clip(np.searchsorted(a_ns, c_ns_all, side="right") - 1, 0, None)
        w_all = np.column_stack([a_f[j], a_tau[j]])
        exact = a_ns[j] == c_ns_all
        sources["applied"] = "logged applied wrench (/sim/actuator/wrench)"
        assumptions.append("applied = the logged applied wrench of the simulator's mixer "
                           f"({int(np.sum(~exact))} command stamps without one took the "
                           "newest earlier sample)")
    elif mode == "mixer":
        fa, ta, _ = _mixer_apply(cfg, f_all, tau_all)
        w_all = np.column_stack([fa, ta])
        sources["applied"] = "the config's quad-X mixer model on the logged commands"
        assumptions.append("applied = the quad-X mixer of the config (vehicle.arm_length, "
                           "motor_thrust_max, yaw_moment_coeff) applied to each command")
    else:
        w_all = np.column_stack([f_all, tau_all])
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
    wrench = AppliedWrench(tc_all, w_all, (m * g, 0.0, 0.0, 0.0), lag_s)
    means = wrench.step_means()[sel]
    applied_f, applied_tau = means[:, 0], means[:, 1:]
    sat = (np.abs(w_all[sel, 0] - f_log) > 1e-9) | np.any(np.abs(w_all[sel, 1:] - tau_log)
                                                             > 1e-9, axis=1)

    # -- mocap: target and vehicle -----------------------------------------------------------
    mv_ns, mv_p, mv_R = _sorted(streams["mocap_vehicle"], "p", "R")
    mt_ns, mt_p, mt_R = _sorted(streams["mocap_target"], "p", "R")
    tv = (mv_ns - base) * 1e-9
    tt = (mt_ns - base) * 1e-9
    for what, tm in (("mocap of the vehicle", tv), ("mocap of the target", tt)):
        if tm[0] > t_s[0] + W or tm[-1] < t_s[-1] - W:
            assumptions.append(f"{what} covers [{tm[0]:.3f}, {tm[-1]:.3f}] s of the window "
                               f"[0, {t_s[-1]:.3f}] s: held at its ends outside")
    veh_sm = _savgol(tv, mv_p, W, po, f"{path or 'log'}: mocap of the vehicle")
    tgt_sm = _savgol(tt, mt_p, W, po, f"{path or 'log'}: mocap of the target")
    target_p = tgt_sm.at(t_s, "p")
    target_v = tgt_sm.at(t_s, "v")
    target_a = tgt_sm.at(t_s, "a")
    target_R = _slerp(tt, mt_R, t_s)
    sources["target"] = (f"mocap of the target, Savitzky-Golay window {W:g} s, order {po} "
                         "(p, v, a)")
    noise.update(target_p=tgt_sm.noise[0], target_v=tgt_sm.noise[1], target_a=tgt_sm.noise[2],
                 target_v_edge=tgt_sm.edge_noise[1], target_a_edge=tgt_sm.edge_noise[2],
                 mocap_position=veh_sm.sigma_p)

    # -- IMU ---------------------------------------------------------------------------------
    imu = _get(streams, "imu")
    if imu is not None:
        i_ns, i_R, i_om, i_acc = _sorted(imu, "R", "omega", "accel")
        ti = (i_ns - base) * 1e-9
        att_src = "IMU orientation"
    else:
        ti, i_R = tv, mv_R
        i_om = i_acc = None
        att_src = "mocap attitude of the vehicle (no IMU)"
        assumptions.append("no IMU: attitude from the vehicle's mocap, body rates from its "
                           "derivative, d_f from the mocap acceleration")
    use_accel = i_acc is not None and bool(np.any(i_acc != 0.0))

    # -- accelerometer bias, the vehicle's track, x0 ---------------------------------------------
    bias = np.zeros(3)
    if use_accel:
        assert i_acc is not None
        if accel_bias in ("auto", "mocap"):
            # b = mean(a_imu - R^T (a_mocap - g e3)) away from the mocap track's ends; the mean
            # of a differentiated signal telescopes, so the mocap noise averages out as 1/T
            inner = ((ti > veh_sm.t[0] + W) & (ti < veh_sm.t[-1] - W)
                     & (ti > span[0]) & (ti <= span[1]))
            if int(inner.sum()) >= 8:
                am = veh_sm.at(ti[inner], "a")
                am[:, 2] -= g
                bias = np.mean(i_acc[inner] - np.einsum("nji,nj->ni", i_R[inner], am), axis=0)
                sources["accel_bias"] = ("mean of a_imu - R^T (a_mocap - g e3) over "
                                         f"{int(inner.sum())} IMU samples")
        k_df = (ti > span[0]) & (ti <= span[1])
        if int(k_df.sum()) < 8:
            raise QuadlogError(f"{int(k_df.sum())} IMU samples in the window: too few for d_f",
                               path=path)
        tk, Rk, ak = ti[k_df], i_R[k_df], i_acc[k_df]
        f_before = wrench.before(tk)[:, 0]
        raw = np.einsum("nij,nj->ni", Rk, ak - bias + (f_before / m)[:, None] * e3)
        trk = _inertial_track(tv, mv_p, tk, raw, Rk, wrench, m, g, span, WI, po,
                              f"{path or 'log'}: mocap of the vehicle")
        p_v, v_v = trk.at(t_s)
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
    s_true = p_v - target_p
    ev_true = v_v - target_v
    R0 = _slerp(ti, i_R, np.array([t_s[0]]))[0]
    if i_om is not None:
        om0 = _interp3(np.array([t_s[0]]), ti, i_om)[0]
        om_src = "gyro (bias not removed)"
    else:
        tm_, wm = _rates_from_attitude(tv, mv_R)
        wm_s = lowpass(tm_, wm, B)
        om0 = _interp3(np.array([t_s[0]]), tm_, wm_s)[0]
        om_src = f"derivative of the mocap attitude, low-passed at {B:g} Hz"
    x0 = PlantState(p=p_v[0].copy(), v=v_v[0].copy(), R=R0, omega=om0)
    sources["x0"] = f"p, v: {trk_src}; R: {att_src}; omega: {om_src}"
    sources["vehicle"] = trk_src

    # -- d_f (4b) --------------------------------------------------------------------------
    if use_accel:
        sources["d_f"] = ("IMU specific force + applied thrust + IMU attitude: "
                          f"d_f = R (a_imu - b_a) + (f/m) R e3, low-passed at {B:g} Hz")
    else:
        why = "no IMU" if i_acc is None else "the accelerometer reads all zero"
        tk = veh_sm.t[(veh_sm.t > span[0]) & (veh_sm.t <= span[1])]
        Rk = _slerp(ti, i_R, tk)
        acc = veh_sm.at(tk, "a")
        f_before = wrench.before(tk)[:, 0]
        thrust = (f_before / m)[:, None] * Rk[:, :, 2]
        # the thrust term through the same Savitzky-Golay smoothing as the acceleration
        from scipy.signal import savgol_filter

        h_m = float(np.median(np.diff(veh_sm.t)))
        n_w = max(int(round(W / h_m)) | 1, po + 2 if po % 2 else po + 1)
        if len(tk) >= n_w:
            thrust = savgol_filter(thrust, n_w, po, axis=0, mode="interp")
        raw = acc - g * e3 + thrust
        sources["d_f"] = (f"mocap acceleration ({why}): d_f = a - g e3 + (f/m) R e3, "
                          f"Savitzky-Golay {W:g} s, low-passed at {B:g} Hz")
        assumptions.append(f"d_f from the mocap acceleration ({why})")
    d_f, n_df = _lowpassed_with_noise(tk, raw, B, t_s)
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
    q = om @ J.T  # J Omega (J symmetric)
    dt = np.diff(tw)
    tau_int = wrench.integral(tw)[:, 1:]
    raw_tau = ((q[1:] - q[:-1]) / dt[:, None] + _mean_gyroscopic(om, J)
               - (tau_int[1:] - tau_int[:-1]) / dt[:, None])
    t_mid = 0.5 * (tw[1:] + tw[:-1])
    d_tau, n_dt = _lowpassed_with_noise(t_mid, raw_tau, B, t_s, differenced=rate_src == "gyro")
    noise["d_tau"] = n_dt
    sources["d_tau"] = (f"{rate_src} derivative, J and the applied torque: per sample interval "
                        "d_tau = J dOmega/dt + mean(Omega x J Omega) - mean(tau), low-passed "
                        f"at {B:g} Hz")
    assumptions.append(f"d_f and d_tau are low-passed at {B:g} Hz (only the low-passed d_tau "
                       "is recoverable: a small difference of large numbers)")

    # -- the flight's estimation error -------------------------------------------------------
    rs = _get(streams, "relative_state")
    est_s = est_ev = None
    if rs is not None:
        r_ns, r_s, r_ev = _sorted(rs, "s", "e_v")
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

    rec = Reconstruction(
        t_s=t_s, stamp_ns=stamp_ns, x0=x0, target_p=target_p, target_v=target_v,
        target_a=target_a, target_R=target_R, d_f=d_f, d_tau=d_tau, est_err_s=est_s,
        est_err_ev=est_ev, f_log=f_log, tau_log=tau_log, applied_f=applied_f,
        applied_tau=applied_tau, sources=sources, noise=noise, assumptions=assumptions,
        bandwidth_hz=B, sg_window_s=W, sg_polyorder=po,
        saturated=sat if mode != "commanded" else None, accel_bias=bias, estimators=opts,
        s_true=s_true, ev_true=ev_true)
    return rec


def _mean_gyroscopic(om: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(M-1, 3) the mean of Omega x J Omega over each interval between samples, for Omega
    linear in time on the interval (Omega = O + s D, s in [0, 1]):
    O x JO + (O x JD + D x JO)/2 + (D x JD)/3. Exact where the trapezoid rule is not: in the
    first milliseconds of a flight the rates change by tens of rad/s per sample."""
    O, D = om[:-1], om[1:] - om[:-1]
    JO, JD = O @ J.T, D @ J.T
    return (np.cross(O, JO) + 0.5 * (np.cross(O, JD) + np.cross(D, JO))
            + np.cross(D, JD) / 3.0)


def _robust_std(r: np.ndarray) -> float:
    """Std of the noise in residuals r (M, k) per component, averaged: 1.4826 x the median
    absolute deviation (robust to the transients of a flight's first instants)."""
    mad = np.median(np.abs(r - np.median(r, axis=0)), axis=0)
    return float(np.sqrt(np.mean((1.4826 * mad) ** 2)))


def _lowpassed_with_noise(t: np.ndarray, raw: np.ndarray, B: float, t_out: np.ndarray,
                          differenced: bool = False) -> tuple[np.ndarray, float]:
    """(the low-passed series at t_out, its estimated noise std): the raw samples' residual
    against their low-passed version (robust std), scaled by the filter's white-noise gain
    (an upper estimate: the residual also holds the signal's content above B)."""
    tg, xg, h = _uniform(t, raw)
    sos, b_used = _butter(B, h)
    yg = _filt(sos, xg)
    sig = _robust_std(xg - yg)
    gain = _noise_gain(sos, h, b_used, differenced)
    out = np.column_stack([np.interp(t_out, tg, yg[:, i]) for i in range(3)])
    return out, sig * gain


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
            return first  # type: ignore[return-value]
        if t >= ts[-1]:
            return last  # type: ignore[return-value]
        j = bisect.bisect_right(ts, t, 1, n) - 1
        t0 = ts[j]
        u = (t - t0) / (ts[j + 1] - t0)
        a = D[j]
        b = D[j + 1]
        return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2]),
                a[3] + u * (b[3] - a[3]), a[4] + u * (b[4] - a[4]), a[5] + u * (b[5] - a[5]))

    return dist
