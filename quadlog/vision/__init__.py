"""AprilTag vision: detection, pose (eq. 5), the relative position (eq. 6), tag rendering.

Names are imported lazily so that ``quadlog.vision.relative`` (pure numpy) can be used without
loading cv2 or pupil-apriltags.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Detection": "detect", "Detector": "detect", "PupilDetector": "detect",
    "OpenCVDetector": "detect", "make_detector": "detect", "refine_corners": "detect",
    "TagPose": "pose", "estimate_pose": "pose", "estimate_poses": "pose",
    "undistort_corners": "pose",
    "relative_position": "relative", "attitude_at": "relative", "attitude_gap_s": "relative",
    "camera_pose_world": "relative",
    "RenderParams": "render", "RenderedFrame": "render", "render_tag_frame": "render",
    "flat_tag_pose": "render",
    "tag_bitmap": "tags", "tag_image": "tags", "tag_object_points": "tags",
    "DetectPool": "parallel", "detect_stream": "parallel",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'quadlog.vision' has no attribute {name!r}")
    return getattr(importlib.import_module(f"quadlog.vision.{mod}"), name)
