"""CameraModel.project against OpenCV's projectPoints (an independent implementation)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from quadlog.camera import CameraModel
from quadlog.config import CameraConfig

D5 = [-0.28, 0.07, 0.001, -0.0005, 0.0]
D8 = [0.4, -0.1, 0.001, -0.0005, 0.01, 0.7, -0.05, 0.02]


@pytest.mark.parametrize("D", [[0.0] * 5, D5, D8, D8[:4]])
def test_project_matches_opencv(D: list[float]) -> None:
    cam = CameraModel.from_config(CameraConfig())
    cam = CameraModel(K=cam.K, D=np.array(D), width=640, height=480)
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.8, 0.8, 200), rng.uniform(-0.6, 0.6, 200),
                         rng.uniform(0.7, 3.0, 200)])
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam.K, np.array(D))
    np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), atol=1e-9)


def test_pinhole_limit() -> None:
    cam = CameraModel.from_config(CameraConfig())
    uv = cam.project(np.array([[0.0, 0.0, 2.0], [0.2, -0.1, 2.0]]))
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy])
    np.testing.assert_allclose(uv[1], [cam.cx + 600 * 0.1, cam.cy - 600 * 0.05])
