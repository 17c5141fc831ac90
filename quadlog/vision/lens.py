"""Lens distortion through OpenCV, by the camera's ``distortion_model``.

plumb_bob and rational_polynomial: cv2.projectPoints / cv2.undistortPoints; equidistant:
cv2.fisheye.projectPoints / cv2.fisheye.undistortPoints (quadlog.camera has the models).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

_CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


def _d(camera: Any) -> np.ndarray:
    D = np.asarray(camera.D, dtype=np.float64).ravel()
    if getattr(camera, "distortion_model", "plumb_bob") == "equidistant":
        return np.concatenate([D, np.zeros(4)])[:4].reshape(4, 1)
    return D


def is_fisheye(camera: Any) -> bool:
    return getattr(camera, "distortion_model", "plumb_bob") == "equidistant"


def undistort_px(p: np.ndarray, camera: Any) -> np.ndarray:
    """Distorted pixels (N, 2) -> ideal pinhole pixels (N, 2) with the same K."""
    pts = np.asarray(p, dtype=np.float64).reshape(-1, 1, 2)
    if not camera.has_distortion:
        return pts.reshape(-1, 2).copy()
    K = np.asarray(camera.K, dtype=np.float64)
    if is_fisheye(camera):
        out = cv2.fisheye.undistortPoints(pts, K, _d(camera), R=np.eye(3), P=K,
                                          criteria=_CRIT)
    else:
        out = cv2.undistortPoints(pts, K, _d(camera), R=None, P=K, criteria=_CRIT)
    return np.asarray(out).reshape(-1, 2)


def project_points(obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, camera: Any
                   ) -> np.ndarray:
    """Object points (N, 3) seen from pose (rvec, tvec) -> distorted pixels (N, 2)."""
    K = np.asarray(camera.K, dtype=np.float64)
    if is_fisheye(camera):
        proj, _ = cv2.fisheye.projectPoints(
            np.asarray(obj, dtype=np.float64).reshape(-1, 1, 3),
            np.asarray(rvec, np.float64).reshape(3, 1), np.asarray(tvec, np.float64)
            .reshape(3, 1), K, _d(camera))
    else:
        proj, _ = cv2.projectPoints(np.asarray(obj, dtype=np.float64), rvec, tvec, K,
                                    _d(camera))
    return np.asarray(proj).reshape(-1, 2)
