"""The relative position s = p - p_t from a tag pose: eq. (6) with the camera mounting offset.

Eq. (6) as printed, ``s = -R R_C^B t_M^C``, assumes the optical centre is at the vehicle's centre
of mass. With the camera at ``t_C^B`` (body FRD) the tag centre is at
``p_t = p + R (R_C^B t_M^C + t_C^B)`` in the world, so

    s = p - p_t = -R (R_C^B t_M^C + t_C^B),

which is (6) when ``t_C^B = 0``. ``R`` (body -> world) is the IMU attitude at the image's stamp,
interpolated on SO(3) between the two IMU samples around it (:func:`attitude_at`). Frame
geometry of the pure core: the onboard estimator (quadlog.estimation.onboard) applies eq. (6)
with it, and vision, sim and the tests build on it; it imports nothing above geometry.
"""

from __future__ import annotations

import numpy as np

from quadlog.geometry.so3 import slerp_so3


def relative_position(t_M_C: np.ndarray, R_world_body: np.ndarray,
                      R_C_B: np.ndarray | None = None, t_C_B: np.ndarray | None = None
                      ) -> np.ndarray:
    """s = -R (R_C^B t_M^C + t_C^B) [m], eq. (6) generalised with the mounting offset.

    Args:
        t_M_C: (3,) or (N, 3) tag centre in the camera optical frame [m].
        R_world_body: (3, 3) or (N, 3, 3) vehicle attitude, body FRD -> world (z down).
        R_C_B: (3, 3) optical -> body rotation (default identity: looking down, image x forward).
        t_C_B: (3,) optical centre in the body frame [m] (default 0).
    Returns:
        s (3,) or (N, 3), world frame, paper convention (hovering above the target: s_z < 0).
    """
    t = np.asarray(t_M_C, dtype=float)
    R = np.asarray(R_world_body, dtype=float)
    Rcb = np.eye(3) if R_C_B is None else np.asarray(R_C_B, dtype=float)
    tcb = np.zeros(3) if t_C_B is None else np.asarray(t_C_B, dtype=float).reshape(3)
    p_B = t @ Rcb.T + tcb  # tag centre in the body frame
    return -np.einsum("...ij,...j->...i", R, p_B)


def camera_pose_world(p_W_B: np.ndarray, R_W_B: np.ndarray, R_C_B: np.ndarray | None = None,
                      t_C_B: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose in the world from the vehicle pose and the mounting:
    ``R_W_C = R R_C^B``, ``p_W_C = p + R t_C^B`` (for rendering)."""
    R = np.asarray(R_W_B, dtype=float)
    Rcb = np.eye(3) if R_C_B is None else np.asarray(R_C_B, dtype=float)
    tcb = np.zeros(3) if t_C_B is None else np.asarray(t_C_B, dtype=float).reshape(3)
    return R @ Rcb, np.asarray(p_W_B, dtype=float).reshape(3) + R @ tcb


def attitude_at(imu_stamp_ns: np.ndarray, imu_R: np.ndarray, stamp_ns: int | np.ndarray
                ) -> np.ndarray:
    """IMU attitude interpolated on SO(3) (geodesic slerp) to ``stamp_ns``.

    Args:
        imu_stamp_ns: (N,) int64 increasing stamps [ns].
        imu_R: (N, 3, 3) body -> world attitudes at those stamps.
        stamp_ns: one stamp or an array (M,) of stamps [ns].
    Returns:
        (3, 3) or (M, 3, 3). Stamps before the first / after the last sample take the end
        sample (no extrapolation); the caller judges how old that is (:func:`attitude_gap_s`).
    Raises:
        ValueError: no IMU samples, or shapes that do not match.
    """
    ts = np.asarray(imu_stamp_ns, dtype=np.int64).reshape(-1)
    Rs = np.asarray(imu_R, dtype=float)
    if ts.size == 0:
        raise ValueError("no IMU samples to interpolate the attitude from")
    if Rs.shape != (ts.size, 3, 3):
        raise ValueError(f"imu_R must be ({ts.size}, 3, 3), got {Rs.shape}")
    q = np.asarray(stamp_ns, dtype=np.int64)
    scalar = q.ndim == 0
    q = q.reshape(-1)
    hi = np.clip(np.searchsorted(ts, q, side="right"), 1, max(1, ts.size - 1))
    lo = hi - 1
    if ts.size == 1:
        out = np.broadcast_to(Rs[0], (q.size, 3, 3)).copy()
    else:
        span = (ts[hi] - ts[lo]).astype(float)
        u = np.where(span > 0, (q - ts[lo]).astype(float) / np.where(span > 0, span, 1.0), 0.0)
        u = np.clip(u, 0.0, 1.0)
        out = slerp_so3(Rs[lo], Rs[hi], u)
    return out[0] if scalar else out


def attitude_gap_s(imu_stamp_ns: np.ndarray, stamp_ns: int | np.ndarray) -> np.ndarray | float:
    """Distance [s] from ``stamp_ns`` to the nearest IMU sample (how far the attitude used by
    :func:`attitude_at` may be from the truth; large values mean the IMU stream has a gap)."""
    ts = np.asarray(imu_stamp_ns, dtype=np.int64).reshape(-1)
    q = np.asarray(stamp_ns, dtype=np.int64)
    i = np.clip(np.searchsorted(ts, q.reshape(-1)), 0, ts.size - 1)
    j = np.clip(i - 1, 0, ts.size - 1)
    gap = np.minimum(np.abs(ts[i] - q.reshape(-1)), np.abs(ts[j] - q.reshape(-1))) * 1e-9
    return float(gap[0]) if q.ndim == 0 else gap
