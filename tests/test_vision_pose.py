"""Tag pose (eq. 5 by IPPE_SQUARE): exactness, accuracy on rendered frames, ambiguity, sizes."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, VisionConfig
from quadlog.geometry.so3 import exp_so3, log_so3
from quadlog.vision.detect import Detection, make_detector
from quadlog.vision.pose import estimate_pose, estimate_poses
from quadlog.vision.render import RenderParams, flat_tag_pose, render_tag_frame
from quadlog.vision.tags import tag_object_points

CAM = CameraModel.from_config(CameraConfig())
DIST = CameraModel(K=CAM.K, D=np.array([-0.25, 0.08, 0.001, -0.001, 0.0]))


def _project(cam: CameraModel, R: np.ndarray, t: np.ndarray, L: float) -> np.ndarray:
    return cam.project(tag_object_points(L) @ R.T + t)


@pytest.mark.parametrize("cam", [CAM, DIST], ids=["pinhole", "plumb_bob"])
def test_exact_corners_give_exact_pose(cam: CameraModel) -> None:
    R = exp_so3(np.array([0.3, -0.2, 1.0]))
    t = np.array([0.15, -0.1, 1.4])
    p = estimate_pose(_project(cam, R, t, 0.2), cam, 0.2)
    assert p is not None
    assert np.allclose(p.t_M_C, t, atol=1e-6)
    assert np.linalg.norm(log_so3(p.R_M_C.T @ R)) < 1e-6
    assert p.reproj_err_px < 1e-5 and p.alt_err_px > 1e-3 and not p.ambiguous
    # the alternative IPPE solution is a genuinely different rotation
    assert np.linalg.norm(log_so3(p.R_M_C_alt.T @ R)) > 1e-3


def test_scale_is_the_tag_size() -> None:
    R, t = np.eye(3), np.array([0.0, 0.0, 2.0])
    c = _project(CAM, R, t, 0.2)
    p = estimate_pose(c, CAM, 0.4)  # told the tag is twice as big: twice as far
    assert np.allclose(p.t_M_C, 2 * t, atol=1e-6)


def test_ambiguity_flag_follows_the_ratio() -> None:
    """Far, nearly fronto-parallel tag with noisy corners: both IPPE solutions fit about equally;
    ratio 1.0 never flags, a tiny ratio always flags when there are two solutions."""
    rng = np.random.default_rng(0)
    R, t = exp_so3(np.array([0.02, 0.01, 0.0])), np.array([0.0, 0.0, 4.0])
    c = _project(CAM, R, t, 0.2) + rng.normal(0, 0.3, (4, 2))
    lo = estimate_pose(c, CAM, 0.2, ambiguity_ratio=1e-6)
    hi = estimate_pose(c, CAM, 0.2, ambiguity_ratio=1.0)
    assert lo.ambiguous and not hi.ambiguous
    assert lo.reproj_err_px <= lo.alt_err_px


def test_degenerate_corners_return_none() -> None:
    assert estimate_pose(np.full((4, 2), np.nan), CAM, 0.2) is None


def test_per_id_sizes() -> None:
    vis = VisionConfig(tag_size=0.2, tag_sizes=((7, 0.1),))
    R, t = np.eye(3), np.array([0.0, 0.0, 1.0])
    c = _project(CAM, R, t, 0.1)
    dets = [Detection("tag36h11", 7, c, c.mean(0)), Detection("tag36h11", 3, c, c.mean(0))]
    p7, p3 = estimate_poses(dets, CAM, vis)
    assert np.allclose(p7.t_M_C, t, atol=1e-6) and p7.tag_size == 0.1
    assert np.allclose(p3.t_M_C, 2 * t, atol=1e-6) and p3.tag_size == 0.2


def _accuracy(cam: CameraModel, vision: VisionConfig, n: int, seed: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Relative translation errors and rotation errors [deg] over frames rendered at 0.7-3 m
    with a 0.2 m tag, f = 600 px, mild noise (default RenderParams), tilts ~ 7 deg."""
    det = make_detector(vision, camera=cam)
    rng = np.random.default_rng(seed)
    te, re = [], []
    while len(te) < n:
        z = rng.uniform(0.7, 3.0)
        R_W_C = exp_so3(rng.normal(0.0, 0.12, 3))
        pose = flat_tag_pose(np.r_[rng.uniform(-0.1, 0.1, 2) * z, 0.0], rng.uniform(0, 6.3))
        p_W_C = np.array([0.0, 0.0, -z])
        fr = render_tag_frame(cam, R_W_C, p_W_C, pose, int(rng.integers(0, 587)), 0.2, rng,
                              RenderParams())
        if not fr.visible:
            continue
        d = det.detect(fr.gray)
        assert len(d) == 1
        p = estimate_pose(d[0], cam, 0.2)
        t_true = R_W_C.T @ (pose[1] - p_W_C)
        R_true = R_W_C.T @ pose[0]
        te.append(np.linalg.norm(p.t_M_C - t_true) / np.linalg.norm(t_true))
        re.append(np.degrees(np.linalg.norm(log_so3(p.R_M_C.T @ R_true))))
    return np.array(te), np.array(re)


@pytest.mark.parametrize("cam", [CAM, DIST], ids=["pinhole", "plumb_bob"])
def test_accuracy_on_rendered_frames(cam: CameraModel) -> None:
    """The pose accuracy target: median translation error <= 0.2 % of range and rotation
    <= 0.5 deg at 0.7-3 m with a 0.2 m tag, f = 600 px and mild noise (default pipeline:
    pupil-apriltags + edge refinement + IPPE)."""
    te, re = _accuracy(cam, VisionConfig(), 40, 1)
    assert np.median(te) <= 0.002
    assert np.median(re) <= 0.5


def test_accuracy_with_apriltag_corners_unrefined() -> None:
    """AprilTag's own corners (corner_refine none): range is as good, rotation is worse (the
    reason edge refinement is the default). Measured: median ~0.7 deg."""
    te, re = _accuracy(CAM, VisionConfig(corner_refine="none"), 30, 2)
    assert np.median(te) <= 0.002
    assert np.median(re) <= 1.5
