"""AprilTag vision: detection, pose (eq. 5), tag rendering, detection in parallel.

Names are imported lazily so that importing one submodule does not load cv2 or pupil-apriltags
for the others. Eq. (6), the relative position from a tag pose, is frame geometry:
:mod:`quadlog.geometry.relative`.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Detection": "detect", "Detector": "detect", "PupilDetector": "detect",
    "OpenCVDetector": "detect", "make_detector": "detect", "refine_corners": "detect",
    "TagPose": "pose", "estimate_pose": "pose", "estimate_poses": "pose",
    "undistort_corners": "pose",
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
