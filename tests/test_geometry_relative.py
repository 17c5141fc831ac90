"""Eq. (6) with the camera mounting offset, checked against p - p_t through rendered frames."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, VisionConfig
from quadlog.geometry.relative import (
    attitude_at,
    attitude_gap_s,
    camera_pose_world,
    relative_position,
)
from quadlog.geometry.so3 import exp_so3, log_so3
from quadlog.vision.detect import make_detector
from quadlog.vision.pose import estimate_pose
from quadlog.vision.render import flat_tag_pose, render_tag_frame

CAM = CameraModel.from_config(CameraConfig())


def test_paper_case_level_vehicle() -> None:
    """R = I, R_C^B = I, t_C^B = 0: s = -t_M^C (1 m above: s_z = -1)."""
    assert np.allclose(relative_position([0.0, 0.0, 1.0], np.eye(3)), [0.0, 0.0, -1.0])


def test_vectorised_matches_loop() -> None:
    rng = np.random.default_rng(0)
    t = rng.normal(size=(5, 3))
    R = exp_so3(rng.normal(size=(5, 3)))
    Rcb = exp_so3(np.array([0.0, 0.0, np.pi / 2]))
    tcb = np.array([0.1, 0.0, 0.05])
    s = relative_position(t, R, Rcb, tcb)
    for i in range(5):
        assert np.allclose(s[i], -R[i] @ (Rcb @ t[i] + tcb))


@pytest.mark.parametrize("yaw_mount", [0.0, np.pi / 2])
def test_eq6_against_world_frame_on_rendered_frames(yaw_mount: float) -> None:
    """Tilted vehicle, camera 12 cm forward / 5 cm down and optionally rotated 90 deg about its
    axis: render, detect, pose, eq. (6) -> s equals p - p_t to the pose accuracy, and ignoring
    the offset would be wrong by about |t_C^B|."""
    rng = np.random.default_rng(7)
    R_C_B = exp_so3(np.array([0.0, 0.0, yaw_mount]))
    t_C_B = np.array([0.12, 0.0, 0.05])
    det = make_detector(VisionConfig(), camera=CAM)
    n = 0
    while n < 6:
        p = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-2.2, -1.0)])
        R = exp_so3(np.r_[rng.normal(0, 0.15, 2), rng.uniform(-3, 3)])  # tilted, any yaw
        R_W_C, p_W_C = camera_pose_world(p, R, R_C_B, t_C_B)
        # put the tag somewhere under the camera, on the ground plane z = 0
        look = R_W_C @ np.array([*rng.uniform(-0.15, 0.15, 2), 1.0])
        p_t = p_W_C + look * (-p_W_C[2] / look[2])
        pose = flat_tag_pose(p_t, rng.uniform(0, 6.3))
        fr = render_tag_frame(CAM, R_W_C, p_W_C, pose, 5, 0.2, rng)
        if not fr.visible:
            continue
        n += 1
        d = det.detect(fr.gray)
        assert [x.tag_id for x in d] == [5]
        tp = estimate_pose(d[0], CAM, 0.2)
        s = relative_position(tp.t_M_C, R, R_C_B, t_C_B)
        s_true = p - p_t
        rng_m = np.linalg.norm(tp.t_M_C)
        assert np.linalg.norm(s - s_true) < 0.004 * rng_m + 1e-3
        s_no_offset = relative_position(tp.t_M_C, R, R_C_B, None)
        assert np.linalg.norm(s_no_offset - s_true) > 0.1


def test_attitude_interpolation_on_so3() -> None:
    ts = np.array([0, 10_000_000, 20_000_000], dtype=np.int64)  # 0, 10, 20 ms
    axis = np.array([0.3, -0.4, 0.866])
    axis /= np.linalg.norm(axis)
    Rs = exp_so3(np.outer([0.0, 0.4, 1.0], axis))
    R = attitude_at(ts, Rs, 5_000_000)
    assert np.allclose(R, exp_so3(0.2 * axis), atol=1e-12)  # geodesic midpoint
    R2 = attitude_at(ts, Rs, 17_500_000)
    assert np.allclose(R2, exp_so3((0.4 + 0.75 * 0.6) * axis), atol=1e-12)
    assert np.allclose(attitude_at(ts, Rs, 10_000_000), Rs[1])
    # ends held, not extrapolated
    assert np.allclose(attitude_at(ts, Rs, -5), Rs[0])
    assert np.allclose(attitude_at(ts, Rs, 10**9), Rs[2])
    many = attitude_at(ts, Rs, np.array([5_000_000, 17_500_000]))
    assert many.shape == (2, 3, 3) and np.allclose(many[0], R) and np.allclose(many[1], R2)
    for M in many:
        assert np.allclose(M @ M.T, np.eye(3), atol=1e-12)
    assert abs(attitude_gap_s(ts, 13_000_000) - 0.003) < 1e-12
    # a 180-degree-apart pair still interpolates along a geodesic (angle halves)
    Rpi = np.stack([np.eye(3), exp_so3(np.array([0.0, 0.0, 3.0]))])
    mid = attitude_at(np.array([0, 2]), Rpi, 1)
    assert abs(np.linalg.norm(log_so3(mid)) - 1.5) < 1e-9


def test_attitude_bad_input() -> None:
    with pytest.raises(ValueError):
        attitude_at(np.array([], dtype=np.int64), np.zeros((0, 3, 3)), 0)
    with pytest.raises(ValueError):
        attitude_at(np.array([0, 1]), np.zeros((3, 3, 3)), 0)
    one = attitude_at(np.array([5]), exp_so3(np.array([[0.1, 0, 0]])), 100)
    assert np.allclose(one, exp_so3(np.array([0.1, 0, 0])))
