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
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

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


#: (dt, accel_noise) -> (Phi, Gamma Q Gamma^T), read-only: the replay predicts over the same
#: few periods thousands of times, and building the two 6x6 matrices dominated the predict
_PRED_CACHE: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}


def _predict_mats(dt: float, accel_noise: float) -> tuple[np.ndarray, np.ndarray]:
    key = (dt, accel_noise)
    m = _PRED_CACHE.get(key)
    if m is None:
        F, Q = phi(dt), process_noise(dt, accel_noise)
        F.flags.writeable = False
        Q.flags.writeable = False
        if len(_PRED_CACHE) >= 256:
            _PRED_CACHE.clear()
        m = _PRED_CACHE[key] = (F, Q)
    return m


class RelativeKalman:
    """Remark 1's filter of ``[s, e_v]``. Times ``t`` in seconds on the caller's clock."""

    def __init__(self, cfg: KalmanConfig | None = None) -> None:
        self.cfg = cfg or KalmanConfig()
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = H_POS.copy()
        self.kf.R = (self.cfg.position_noise**2) * np.eye(3)
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything (the next position fix initialises the filter)."""
        self.kf.x = np.zeros((6, 1))
        self.kf.P = np.eye(6) * 1e6
        self.has_position = False
        self.has_velocity = False
        self.t: float | None = None  # time of the current estimate [s]
        self.last_fix_t: float | None = None  # time of the newest position update [s]
        self.n_updates = 0
        self.n_predicts = 0

    @property
    def initialized(self) -> bool:
        """True once a position fix has been applied."""
        return self.has_position

    @property
    def x(self) -> tuple[np.ndarray, np.ndarray]:
        """``(s, e_v)``, each (3,) [m], [m/s]; NaN where nothing is known yet."""
        v = self.kf.x.reshape(6).copy()
        s, e_v = v[:3], v[3:]
        if not self.has_position:
            s = np.full(3, np.nan)
        if not (self.has_position or self.has_velocity):
            e_v = np.full(3, np.nan)
        return s, e_v

    @property
    def P(self) -> np.ndarray:
        """(6, 6) posterior covariance."""
        return np.array(self.kf.P, dtype=float)

    def age(self, t: float) -> float:
        """Seconds since the newest position fix (inf if none)."""
        return math.inf if self.last_fix_t is None else float(t) - self.last_fix_t

    def stale(self, t: float) -> bool:
        """True when the newest position fix is older than ``stale_after_s`` (or absent)."""
        return self.age(t) > self.cfg.stale_after_s

    # -- prediction ------------------------------------------------------------------------
    def predict(self, dt: float, accel: np.ndarray | None = None) -> None:
        """Propagate by ``dt`` [s] with Phi(dt) and Gamma Q Gamma^T (Remark 1, first two lines).

        ``accel`` (3,) [m/s^2, world]: the vehicle's known acceleration over the interval
        (IMU-aided extension, module docstring): ``s += accel dt^2/2``, ``e_v += accel dt``
        after Phi. ``None`` = Remark 1 as printed."""
        dt = float(dt)
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f"predict: dt must be finite and >= 0, got {dt}")
        u = None
        if accel is not None:
            u = np.asarray(accel, dtype=float).reshape(3)
            if not np.all(np.isfinite(u)):
                raise ValueError(f"predict: accel must be finite, got {u}")
        if self.t is not None:
            self.t += dt
        if not (self.has_position or self.has_velocity) or dt == 0.0:
            return
        F, Q = _predict_mats(dt, self.cfg.accel_noise)
        self.kf.predict(F=F, Q=Q)
        if u is not None:
            x = self.kf.x
            x[0:3, 0] += (0.5 * dt * dt) * u
            x[3:6, 0] += dt * u
            self.kf.x_prior = x.copy()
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
        if not (self.has_position or self.has_velocity):
            x = np.zeros(6)
            x[3:] = z
            P = np.eye(6) * 1e6
            P[3:, 3:] = Rv
            self.kf.x = x.reshape(6, 1)
            self.kf.P = P
        else:
            self.kf.update(z.reshape(3, 1), R=Rv, H=H_VEL)
        self.has_velocity = True
        self.n_updates += 1
