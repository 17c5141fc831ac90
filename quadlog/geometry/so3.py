"""SO(3) maps, the paper's C(e_R), quaternions and ENU/FLU <-> NED/FRD conversions.

Conventions (ERRATA "Frames and signs", LOG_FORMAT.md "Frames"):
- ``R`` maps body vectors to world vectors (the paper's R, body FRD -> world NED-like, z down).
- Quaternion order is always in the function name: ``xyzw`` (ROS, scipy) or ``wxyz``.
- ROS logs are ENU world / FLU body. ``x_ned = T_W x_enu`` with T_W = [[0,1,0],[1,0,0],[0,0,-1]],
  ``x_frd = T_B x_flu`` with T_B = diag(1,-1,-1), and ``R_ned_frd = T_W R_enu_flu T_B``.
  Both T are involutions, so the same formulas convert back.

Every function accepts a single vector/matrix or a stack of them (leading axis) unless noted.
"""

from __future__ import annotations

import math

import numpy as np

#: the frames of quadlog's own outputs in the paper's frames (summary.json ``frames``, the
#: traces' Parquet metadata ``quadlog.frames``); replay.mcap and whatif.mcap say theirs in
#: their ``quadlog`` metadata record (quadlog.bagio.overlay_meta)
PAPER_FRAMES: dict[str, str] = {
    "world": "the paper's world frame, NED-like: x, y level, z down (x_ned = y_enu, "
             "y_ned = x_enu, z_ned = -z_enu from a ROS ENU log)",
    "body": "FRD (x forward, y right, z down)",
    "attitude": "R (R_ij, R_d_ij) maps body vectors to world vectors; quaternions q_* are "
                "xyzw of the same R",
    "relative": "s = p_vehicle - p_target in the world frame (s_z < 0: above the target)",
    "units": "SI (m, s, m/s, rad, rad/s, N, N m); *_ns integer nanoseconds",
}

T_W = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_B = np.diag([1.0, -1.0, -1.0])

#: below this rotation angle [rad] the series forms are used (their truncation error is
#: O(theta^4) relative, far below float64 round-off of the closed forms there).
SMALL_ANGLE = 1e-4


def hat(v: np.ndarray) -> np.ndarray:
    """The isomorphism R^3 -> so(3): ``hat(x) @ y == cross(x, y)``. Accepts (3,) or (N, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def vee(M: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`. Takes the skew part first, so it is exact for skew input and the
    natural projection for nearly-skew input (ERRATA (26)-(27))."""
    M = np.asarray(M, dtype=float)
    return 0.5 * np.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]],
        axis=-1,
    )


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vector (3,) or (N, 3) -> rotation matrix."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    K = hat(phi)
    K2 = K @ K
    small = theta < SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(th) / th)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * K2


def log_so3(R: np.ndarray) -> np.ndarray:
    """Principal logarithm, eq. (1), as a rotation vector with norm in [0, pi].

    Near theta = 0 the series theta/(2 sin theta) = 1/2 + theta^2/12 is used. Near theta = pi,
    where (R - R^T) vanishes, the axis is recovered from the symmetric part
    (R + I)/2 = cos^2(theta/2)... via its largest diagonal column, and its sign from R - R^T.
    """
    R = np.asarray(R, dtype=float)
    single = R.ndim == 2
    Rs = R.reshape(-1, 3, 3)
    out = np.empty((Rs.shape[0], 3))
    for i, Ri in enumerate(Rs):
        out[i] = _log_one(Ri)
    return out[0] if single else out.reshape(R.shape[:-2] + (3,))


def _log_one(R: np.ndarray) -> np.ndarray:
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = max(-1.0, min(1.0, 0.5 * (tr - 1.0)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # 2 sin(theta) axis
    nw = float(np.linalg.norm(w))
    theta = math.atan2(0.5 * nw, c)  # accurate at every angle, unlike acos near 0 and pi
    if theta < SMALL_ANGLE:
        # theta / (2 sin theta) = 1/2 + theta^2/12 + O(theta^4)
        return (0.5 + theta * theta / 12.0) * w
    if theta < math.pi - 1e-2:
        return (theta / nw) * w
    # near pi: w = 2 sin(theta) a loses relative precision. B = (R + R^T)/2 - cos(theta) I
    # = (1 - cos theta) a a^T gives the axis up to sign; w fixes the sign.
    B = 0.5 * (R + R.T) - c * np.eye(3)
    k = int(np.argmax(np.diag(B)))
    a = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
    a /= np.linalg.norm(a)
    if float(a @ w) < 0.0:
        a = -a
    return theta * a


def C_inv_right_jacobian(e: np.ndarray) -> np.ndarray:
    """The paper's C(e_R) (after (32)): the inverse right Jacobian of SO(3),

    C(e) = I + e^/2 + (1 - (|e|/2) cot(|e|/2)) (e^)^2 / |e|^2,

    with the series C = I + e^/2 + (e^)^2/12 near |e| = 0 (ERRATA (31)). Accepts (3,) or (N, 3).
    """
    e = np.asarray(e, dtype=float)
    theta = np.linalg.norm(e, axis=-1)
    K = hat(e)
    small = theta < SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    coef = np.where(small, 1.0 / 12.0 + theta**2 / 720.0,
                    (1.0 - 0.5 * th / np.tan(0.5 * th)) / th**2)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + 0.5 * K + coef[..., None, None] * (K @ K)


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD), used to keep integrated attitudes orthonormal."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.ones(U.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


# ---------------------------------------------------------------------------------------------
# quaternions (Hamilton, active, q and -q the same rotation)


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternion [x, y, z, w] (ROS order) -> rotation matrix; normalises first."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(n)):
        raise ValueError("quaternion with zero or non-finite norm")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] -> rotation matrix."""
    q = np.asarray(q, dtype=float)
    return quat_xyzw_to_matrix(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> quaternion [x, y, z, w] with w >= 0 (Shepperd's method).

    Stacks (..., 3, 3) are converted element by element in numpy: each matrix takes the branch
    of its largest diagonal term (the trace first), the same float operations whatever the
    stack's size, so one matrix and the same matrix in a stack give the same bits (and the
    bits of the former loop over the matrices)."""
    R = np.asarray(R, dtype=float)
    M = R.reshape(-1, 3, 3)
    m00, m01, m02 = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
    m10, m11, m12 = M[:, 1, 0], M[:, 1, 1], M[:, 1, 2]
    m20, m21, m22 = M[:, 2, 0], M[:, 2, 1], M[:, 2, 2]
    tr = m00 + m11 + m22
    q = np.empty((M.shape[0], 4))
    b0 = tr > 0
    b1 = ~b0 & (m00 > m11) & (m00 > m22)
    b2 = ~b0 & ~b1 & (m11 > m22)
    b3 = ~(b0 | b1 | b2)
    tiny = 1e-300  # max(1e-300, nan) is 1e-300 as in Python's max: np.fmax
    if b0.any():
        i = b0
        s = 2.0 * np.sqrt(tr[i] + 1.0)
        q[i, 3], q[i, 0] = 0.25 * s, (m21[i] - m12[i]) / s
        q[i, 1], q[i, 2] = (m02[i] - m20[i]) / s, (m10[i] - m01[i]) / s
    if b1.any():
        i = b1
        s = 2.0 * np.sqrt(np.fmax(tiny, 1.0 + m00[i] - m11[i] - m22[i]))
        q[i, 3], q[i, 0] = (m21[i] - m12[i]) / s, 0.25 * s
        q[i, 1], q[i, 2] = (m01[i] + m10[i]) / s, (m02[i] + m20[i]) / s
    if b2.any():
        i = b2
        s = 2.0 * np.sqrt(np.fmax(tiny, 1.0 + m11[i] - m00[i] - m22[i]))
        q[i, 3], q[i, 0] = (m02[i] - m20[i]) / s, (m01[i] + m10[i]) / s
        q[i, 1], q[i, 2] = 0.25 * s, (m12[i] + m21[i]) / s
    if b3.any():
        i = b3
        s = 2.0 * np.sqrt(np.fmax(tiny, 1.0 + m22[i] - m00[i] - m11[i]))
        q[i, 3], q[i, 0] = (m10[i] - m01[i]) / s, (m02[i] + m20[i]) / s
        q[i, 1], q[i, 2] = (m12[i] + m21[i]) / s, 0.25 * s
    # the norm as np.linalg.norm(q) computes it for one quaternion (a BLAS dot; the stacked
    # matmul makes the same call per row)
    q /= np.sqrt(q[:, None, :] @ q[:, :, None]).reshape(-1, 1)
    neg = q[:, 3] < 0
    q[neg] = -q[neg]
    return q[0] if R.ndim == 2 else q.reshape(R.shape[:-2] + (4,))


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> quaternion [w, x, y, z] with w >= 0."""
    q = matrix_to_quat_xyzw(R)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def slerp_so3(R0: np.ndarray, R1: np.ndarray, u: float | np.ndarray) -> np.ndarray:
    """Geodesic interpolation R0 exp(u log(R0^T R1)), u in [0, 1]. Stacks broadcast."""
    R0 = np.asarray(R0, dtype=float)
    R1 = np.asarray(R1, dtype=float)
    d = log_so3(np.swapaxes(R0, -1, -2) @ R1)
    u = np.asarray(u, dtype=float)
    return R0 @ exp_so3(d * u[..., None])


# ---------------------------------------------------------------------------------------------
# frames: ENU world / FLU body (ROS REP 103) <-> the paper's NED-like world / FRD body


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """World vector(s) ENU -> NED: (x, y, z) -> (y, x, -z)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


ned_to_enu = enu_to_ned  # the map is an involution


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """Body vector(s) FLU -> FRD: (x, y, z) -> (x, -y, -z)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


frd_to_flu = flu_to_frd


def R_enu_flu_to_ned_frd(R: np.ndarray) -> np.ndarray:
    """Attitude(s) body FLU -> world ENU into body FRD -> world NED: T_W R T_B."""
    return T_W @ np.asarray(R, dtype=float) @ T_B


R_ned_frd_to_enu_flu = R_enu_flu_to_ned_frd
