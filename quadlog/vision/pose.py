"""Tag pose from the four corners: eq. (5) inverted with OpenCV's IPPE_SQUARE.

The corners are undistorted first (``cv2.undistortPoints``, or ``cv2.fisheye.undistortPoints``
for the equidistant model, back into pixels with the same K: quadlog.vision.lens), then
``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` returns both planar-pose solutions (a square
seen nearly fronto-parallel has two poses that fit about equally well; the wrong one is the tag
"flipped" about an axis in its plane). Each solution's RMS reprojection error is measured in the
raw image through the full camera model; the better one is returned, and the pose is flagged
``ambiguous`` when ``err_best / err_second > ambiguity_ratio``.

``R_M_C`` maps tag-frame vectors to the camera optical frame and ``t_M_C`` is the tag centre in
the optical frame [m]: ``P_C = R_M_C P_M + t_M_C`` (eq. 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from quadlog.camera import CameraModel
from quadlog.config import VisionConfig
from quadlog.vision.detect import Detection
from quadlog.vision.lens import project_points, undistort_px
from quadlog.vision.tags import tag_object_points

DEFAULT_AMBIGUITY_RATIO = 0.6


@dataclass(frozen=True)
class TagPose:
    """Pose of one tag in the camera optical frame."""

    tag_id: int
    R_M_C: np.ndarray  #: (3, 3) tag -> optical frame
    t_M_C: np.ndarray  #: (3,) tag centre in the optical frame [m]
    reproj_err_px: float  #: RMS corner reprojection error of the chosen solution [px]
    alt_err_px: float  #: same for the other IPPE solution [px] (inf when there is none)
    ambiguous: bool  #: reproj_err_px / alt_err_px > the ambiguity ratio
    tag_size: float  #: side of the black square used [m]
    R_M_C_alt: np.ndarray | None = None  #: the other solution (None when there is none)
    t_M_C_alt: np.ndarray | None = None

    @property
    def range_m(self) -> float:
        """Distance from the optical centre to the tag centre [m]."""
        return float(np.linalg.norm(self.t_M_C))

    def to_dict(self) -> dict:
        """JSON-ready dict: rotation as a 3x3 list, translation [m], errors [px]."""
        return {
            "R_M_C": np.asarray(self.R_M_C).tolist(),
            "t_M_C": [float(x) for x in self.t_M_C],
            "reproj_err_px": float(self.reproj_err_px),
            "alt_err_px": None if not math.isfinite(self.alt_err_px) else float(self.alt_err_px),
            "ambiguous": bool(self.ambiguous),
            "tag_size": float(self.tag_size),
        }


def undistort_corners(corners_px: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Distorted pixel corners (N, 2) -> ideal pinhole pixel coordinates (N, 2) with the same K."""
    return undistort_px(corners_px, camera)


def _rms_reproj(obj: np.ndarray, img: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
                camera: CameraModel) -> float:
    d = project_points(obj, rvec, tvec, camera) - img
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def estimate_pose(det: Detection | np.ndarray, camera: CameraModel, tag_size: float, *,
                  ambiguity_ratio: float = DEFAULT_AMBIGUITY_RATIO) -> TagPose | None:
    """Pose of a detected tag of side ``tag_size`` [m] (eq. 5 solved by IPPE_SQUARE).

    ``det`` is a :class:`Detection` or a (4, 2) corner array (OpenCV px, tags.py order).
    Returns None when OpenCV finds no solution (degenerate corners).
    """
    if isinstance(det, Detection):
        corners, tag_id = np.asarray(det.corners, dtype=np.float64), int(det.tag_id)
    else:
        corners, tag_id = np.asarray(det, dtype=np.float64).reshape(4, 2), -1
    if not np.all(np.isfinite(corners)):
        return None
    obj = tag_object_points(tag_size)
    und = undistort_corners(corners, camera)
    K = np.asarray(camera.K, dtype=np.float64)
    try:
        n, rvecs, tvecs, _errs = cv2.solvePnPGeneric(
            obj, und.reshape(-1, 1, 2), K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    except cv2.error:
        return None
    if n == 0:
        return None
    sols = []
    for rv, tv in zip(rvecs[:n], tvecs[:n], strict=True):
        rv = np.asarray(rv, dtype=np.float64).reshape(3, 1)
        tv = np.asarray(tv, dtype=np.float64).reshape(3, 1)
        sols.append((_rms_reproj(obj, corners, rv, tv, camera), rv, tv))
    sols.sort(key=lambda s: s[0])
    err, rv, tv = sols[0]
    R, _ = cv2.Rodrigues(rv)
    if len(sols) > 1:
        alt_err, rv2, tv2 = sols[1]
        R2, _ = cv2.Rodrigues(rv2)
        t2 = tv2.reshape(3)
        # both near-zero errors (noise-free, fronto-parallel): ratio of equals -> ambiguous
        ambiguous = bool(err > ambiguity_ratio * alt_err) if alt_err > 0 else True
    else:
        alt_err, R2, t2, ambiguous = math.inf, None, None, False
    return TagPose(tag_id=tag_id, R_M_C=R, t_M_C=tv.reshape(3), reproj_err_px=err,
                   alt_err_px=float(alt_err), ambiguous=ambiguous, tag_size=float(tag_size),
                   R_M_C_alt=R2, t_M_C_alt=t2)


def estimate_poses(dets: list[Detection], camera: CameraModel, vision: VisionConfig
                   ) -> list[TagPose | None]:
    """Poses of all detections, each with ``vision.size_of(id)`` and ``vision.ambiguity_ratio``."""
    return [estimate_pose(d, camera, vision.size_of(d.tag_id),
                          ambiguity_ratio=vision.ambiguity_ratio) for d in dets]
