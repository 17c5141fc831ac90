"""The constant-velocity Kalman filter of Remark 1, on ``filterpy.kalman.KalmanFilter``.

State ``X = [s^T, e_v^T]^T`` (world frame, paper convention, [m] and [m/s]). As printed:

    X_{k,k-1} = Phi X_{k-1,k-1}
    P_{k,k-1} = Phi P_{k-1,k-1} Phi^T + Gamma Q Gamma^T
    K_k       = P_{k,k-1} H^T (H P_{k,k-1} H^T + O_k)^{-1}
    X_{k,k}   = X_{k,k-1} + K_k (Z_k - H X_{k,k-1})
    P_{k,k}   = (I - K_k H) P_{k,k-1}

with ``Phi = [[I, T_s I], [0, I]]``, ``Gamma = [[0, 0], [0, I]]``, ``H = [I 0]``.

Choices the paper leaves open (documented here, tested in tests/test_kalman.py):

* ``T_s`` is the period of each predict call (the controller step's dt), so the filter predicts at
  the controller rate and is updated only when an image gives a position (update at image times).
  Frames without a detection (dropouts) simply get no update: the filter predicts only.
* ``Q`` is the covariance of the velocity increment over ``T_s`` caused by a white acceleration
  of spectral density ``accel_noise^2``: ``Q = accel_noise^2 T_s I``. Through the printed Gamma it
  enters the velocity block only (the position block is driven by Phi).
* ``O = position_noise^2 I``.
* Initialisation: the first position fix sets ``s`` with covariance ``O`` and ``e_v = 0`` with std
  ``init_velocity_std`` (or the first optical-flow velocity, when that arrives first, with its
  noise; then ``s`` stays unknown until a fix). Predictions before any fix are no-ops.
* Stale: the estimate is stale when the newest position fix is older than ``stale_after_s``
  (or there has been none). Velocity updates do not refresh it: without a position fix, ``s``
  drifts with the integrated velocity.
* Optical-flow fusion (Assumption 1, ``/vision/relative_velocity``): an update with
  ``H_v = [0 I]`` and ``velocity_noise^2 I``.
* Measurements are applied at the filter's current time (no retrodiction); the caller predicts to
  a measurement's time before updating (:meth:`RelativeKalman.predict_to`).

Extension of Remark 1 (``[kalman] imu_aided``, default off = the paper's filter): IMU-aided
prediction. The vehicle's acceleration ``u = R a_imu + g e3`` (world, m/s^2, from the IMU's
specific force) is a known input, so ``e_v' = u - a_t`` with the target's acceleration ``a_t``
still unknown (white, as in Remark 1). The prediction becomes

    X_{k,k-1} = Phi X_{k-1,k-1} + B u,    B = [[T_s^2/2 I], [T_s I]]

(s += e_v T_s + u T_s^2/2, e_v += u T_s); the covariance propagation is unchanged.

Filter health (the report's Estimation panels): each position update keeps its innovation
``y = Z_k - H X_{k,k-1}`` and its normalised innovation squared ``NIS = y^T S^-1 y`` with
``S = H P_{k,k-1} H^T + O_k`` (chi-square with 3 degrees of freedom when the filter's noises
are right), and :meth:`RelativeKalman.cov_traces` gives tr P of the position and velocity
blocks at the current time in O(1) from the pending sums below.

Implementation: the updates are filterpy's ``KalmanFilter.update``. The prediction runs at every
control step (200-500 Hz) while updates come at the camera rate (20 Hz), so it is written out
for Phi's structure instead of calling ``KalmanFilter.predict`` (two 6x6 products per step):

* the state is propagated per step in closed form on plain floats (the two lines above);
* the covariance is propagated lazily: with ``P0`` the covariance at the last update and the
  periods ``T_1 .. T_n`` predicted since, the n printed recursions compose exactly to

      P_n = Phi(D) P0 Phi(D)^T + q^2 [[A2 I, A1 I], [A1 I, A0 I]],
      D = sum T_i,  A0 = sum T_i,  A1 = sum T_i tau_i,  A2 = sum T_i tau_i^2,

  tau_i being the time from the end of period i to now (Phi(a) Phi(b) = Phi(a + b), and
  Phi(tau) Gamma Q_i Gamma^T Phi(tau)^T = q^2 T_i [[tau^2 I, tau I], [tau I, I]]). The three
  sums are updated in O(1) per step (A2 += 2 T A1 + T^2 A0; A1 += T A0; A0 += T) and P_n is
  formed only when an update or a caller needs it. The result equals the step-by-step
  recursion up to round-off (tests/test_kalman.py checks it against a direct numpy transcript
  of the five printed lines and against filterpy's own predict).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadlog.config import KalmanConfig

H_POS = np.hstack([np.eye(3), np.zeros((3, 3))])
H_VEL = np.hstack([np.zeros((3, 3)), np.eye(3)])
GAMMA = np.block([[np.zeros((3, 3)), np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3)]])


def phi(dt: float) -> np.ndarray:
    """State transition Phi of Remark 1 for a period ``dt`` [s]."""
    F = np.eye(6)
    F[0:3, 3:6] = dt * np.eye(3)
    return F


def process_noise(dt: float, accel_noise: float) -> np.ndarray:
    """Gamma Q Gamma^T with Q = accel_noise^2 dt I (6x6) [m^2/s^2 in the velocity block]."""
    Q = np.zeros((6, 6))
    Q[3:6, 3:6] = (accel_noise**2) * dt * np.eye(3)
    return GAMMA @ Q @ GAMMA.T


class RelativeKalman:
    """Remark 1's filter of ``[s, e_v]``. Times ``t`` in seconds on the caller's clock."""

    def __init__(self, cfg: KalmanConfig | None = None) -> None:
        self.cfg = cfg or KalmanConfig()
        # imported here, not at module level: filterpy imports scipy.stats (~0.5-1 s), and the
        # modules that only need the onboard pipeline's pure functions (the detection workers'
        # target choice, quadlog.estimation.onboard) must not pay that at start-up
        from filterpy.kalman import KalmanFilter

        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = H_POS.copy()
        self.kf.R = (self.cfg.position_noise**2) * np.eye(3)
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything (the next position fix initialises the filter)."""
        self.kf.x = np.zeros((6, 1))
        self.kf.P = np.eye(6) * 1e6
        # the current state [s, e_v] as floats (kf.x is synced from it before an update), and
        # the covariance propagation pending since kf.P was last formed: (D, A0, A1, A2), see
        # the module docstring
        self._x = [0.0] * 6
        self._pend = (0.0, 0.0, 0.0, 0.0)
        self.has_position = False
        self.has_velocity = False
        self.t: float | None = None  # time of the current estimate [s]
        self.last_fix_t: float | None = None  # time of the newest position update [s]
        self.n_updates = 0
        self.n_predicts = 0
        #: position updates applied (the first fix, which initialises, has no innovation)
        self.n_position_updates = 0
        #: innovation y (3,) [m] and NIS of the newest position update (None before one)
        self.innovation: tuple[float, float, float] | None = None
        self.nis: float | None = None
        self._tr: tuple[float, float, float] | None = None  # tr P11, tr P12, tr P22 of kf.P

    @property
    def initialized(self) -> bool:
        """True once a position fix has been applied."""
        return self.has_position

    @property
    def x(self) -> tuple[np.ndarray, np.ndarray]:
        """``(s, e_v)``, each (3,) [m], [m/s]; NaN where nothing is known yet."""
        v = self._x
        s = np.array(v[:3]) if self.has_position else np.full(3, np.nan)
        e_v = (np.array(v[3:]) if (self.has_position or self.has_velocity)
               else np.full(3, np.nan))
        return s, e_v

    def x_list(self) -> list[float]:
        """``[s_x, s_y, s_z, e_v_x, e_v_y, e_v_z]`` as floats, without array copies (the
        replay's per-step read); only meaningful once :attr:`initialized`."""
        return list(self._x)

    @property
    def P(self) -> np.ndarray:
        """(6, 6) covariance of the current estimate (predicted to the filter's time)."""
        self._sync()
        return np.array(self.kf.P, dtype=float)

    def _sync(self) -> None:
        """Form the pending covariance propagation into kf.P and copy the state into kf.x
        (before filterpy's update, or when P is read)."""
        D, A0, A1, A2 = self._pend
        if D != 0.0:
            P = self.kf.P
            P11, P12, P21, P22 = P[:3, :3], P[:3, 3:], P[3:, :3], P[3:, 3:]
            q2 = self.cfg.accel_noise**2
            I3 = np.eye(3)
            Pn = np.empty((6, 6))
            Pn[:3, :3] = P11 + D * (P12 + P21) + (D * D) * P22 + (q2 * A2) * I3
            Pn[:3, 3:] = P12 + D * P22 + (q2 * A1) * I3
            Pn[3:, :3] = P21 + D * P22 + (q2 * A1) * I3
            Pn[3:, 3:] = P22 + (q2 * A0) * I3
            self.kf.P = Pn
            self._pend = (0.0, 0.0, 0.0, 0.0)
            self._tr = None
        self.kf.x = np.array(self._x, dtype=float).reshape(6, 1)

    def _load(self) -> None:
        """The state back from kf.x after filterpy changed it."""
        self._x = self.kf.x.reshape(6).tolist()

    def cov_traces(self) -> tuple[float, float]:
        """(tr P_ss [m^2], tr P_vv [m^2/s^2]): the traces of the position and velocity blocks
        of the covariance predicted to the filter's time, without forming P: with the
        pending sums (D, A0, A1, A2) of the module docstring, tr P_ss = tr P11 + 2 D tr P12 +
        D^2 tr P22 + 3 q^2 A2 and tr P_vv = tr P22 + 3 q^2 A0."""
        if self._tr is None:
            P = self.kf.P
            self._tr = (float(P[0, 0] + P[1, 1] + P[2, 2]), float(P[0, 3] + P[1, 4] + P[2, 5]),
                        float(P[3, 3] + P[4, 4] + P[5, 5]))
        t11, t12, t22 = self._tr
        D, A0, _, A2 = self._pend
        q2 = self.cfg.accel_noise ** 2
        return t11 + 2.0 * D * t12 + D * D * t22 + 3.0 * q2 * A2, t22 + 3.0 * q2 * A0

    def age(self, t: float) -> float:
        """Seconds since the newest position fix (inf if none)."""
        return math.inf if self.last_fix_t is None else float(t) - self.last_fix_t

    def stale(self, t: float) -> bool:
        """True when the newest position fix is older than ``stale_after_s`` (or absent)."""
        return self.age(t) > self.cfg.stale_after_s

    # -- prediction ------------------------------------------------------------------------
    def predict(self, dt: float, accel: Any = None) -> None:
        """Propagate by ``dt`` [s] with Phi(dt) and Gamma Q Gamma^T (Remark 1, first two lines;
        the covariance part is deferred, module docstring).

        ``accel`` (3,) [m/s^2, world]: the vehicle's known acceleration over the interval
        (IMU-aided extension, module docstring): ``s += accel dt^2/2``, ``e_v += accel dt``
        after Phi. ``None`` = Remark 1 as printed."""
        dt = float(dt)
        if not (dt >= 0.0 and dt != math.inf):  # also rejects NaN
            raise ValueError(f"predict: dt must be finite and >= 0, got {dt}")
        if accel is not None:
            if type(accel) is tuple:  # the onboard estimator's (3 floats), as they are
                ux, uy, uz = accel
            else:
                ux, uy, uz = (float(a) for a in np.asarray(accel, dtype=float).reshape(3))
            if not math.isfinite(ux + uy + uz):
                raise ValueError(f"predict: accel must be finite, got {[ux, uy, uz]}")
        if self.t is not None:
            self.t += dt
        if not (self.has_position or self.has_velocity) or dt == 0.0:
            return
        x = self._x
        sx, sy, sz, vx, vy, vz = x
        x[0] = sx + dt * vx
        x[1] = sy + dt * vy
        x[2] = sz + dt * vz
        if accel is not None:
            h = 0.5 * dt * dt
            x[0] += h * ux
            x[1] += h * uy
            x[2] += h * uz
            x[3] = vx + dt * ux
            x[4] = vy + dt * uy
            x[5] = vz + dt * uz
        D, A0, A1, A2 = self._pend
        self._pend = (D + dt, A0 + dt, A1 + dt * A0, A2 + 2.0 * dt * A1 + (dt * dt) * A0)
        self.n_predicts += 1

    def predict_to(self, t: float, accel: np.ndarray | None = None) -> None:
        """Predict from the filter's time to ``t`` [s] (no-op when ``t`` is not later);
        ``accel`` as in :meth:`predict`."""
        if self.t is None:
            self.t = float(t)
            return
        if t > self.t:
            self.predict(t - self.t, accel)

    # -- updates ---------------------------------------------------------------------------
    def update_position(self, s: np.ndarray, t: float | None = None,
                        noise_std: float | None = None) -> None:
        """Fuse a relative position ``s`` (3,) [m] measured at ``t`` [s] (Z_k of Remark 1)."""
        z = np.asarray(s, dtype=float).reshape(3)
        if not np.all(np.isfinite(z)):
            return
        o = self.cfg.position_noise if noise_std is None else float(noise_std)
        O = (o**2) * np.eye(3)
        if t is not None:
            if self.t is None:
                self.t = float(t)
            tf = float(t)
            self.last_fix_t = tf if self.last_fix_t is None else max(self.last_fix_t, tf)
        elif self.t is not None:
            self.last_fix_t = self.t
        self._sync()
        if not self.has_position:
            x = self.kf.x.reshape(6).copy()
            P = np.array(self.kf.P, dtype=float)
            x[:3] = z
            P[:3, :] = 0.0
            P[:, :3] = 0.0
            P[:3, :3] = O
            if not self.has_velocity:
                x[3:] = 0.0
                P[3:, 3:] = (self.cfg.init_velocity_std**2) * np.eye(3)
            self.kf.x = x.reshape(6, 1)
            self.kf.P = P
            self.has_position = True
        else:
            self.kf.update(z.reshape(3, 1), R=O, H=H_POS)
            y = np.asarray(self.kf.y, dtype=float).reshape(3)
            S = np.asarray(self.kf.S, dtype=float)
            self.innovation = (float(y[0]), float(y[1]), float(y[2]))
            self.nis = float(y @ np.linalg.solve(S, y))
            self.n_position_updates += 1
        self._load()
        self._tr = None
        self.n_updates += 1

    def update_velocity(self, e_v: np.ndarray, t: float | None = None,
                        noise_std: float | None = None) -> None:
        """Fuse an optical-flow relative velocity ``e_v`` (3,) [m/s] (H = [0 I])."""
        z = np.asarray(e_v, dtype=float).reshape(3)
        if not np.all(np.isfinite(z)):
            return
        o = self.cfg.velocity_noise if noise_std is None else float(noise_std)
        Rv = (o**2) * np.eye(3)
        if t is not None and self.t is None:
            self.t = float(t)
        self._sync()
        if not (self.has_position or self.has_velocity):
            x = np.zeros(6)
            x[3:] = z
            P = np.eye(6) * 1e6
            P[3:, 3:] = Rv
            self.kf.x = x.reshape(6, 1)
            self.kf.P = P
        else:
            self.kf.update(z.reshape(3, 1), R=Rv, H=H_VEL)
        self._load()
        self._tr = None
        self.has_velocity = True
        self.n_updates += 1
