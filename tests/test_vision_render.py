"""The tag renderer: geometry against an independent projection, determinism, distortion."""

from __future__ import annotations

import cv2
import numpy as np

from quadlog.camera import CameraModel
from quadlog.config import CameraConfig
from quadlog.geometry.so3 import exp_so3
from quadlog.vision.render import RenderParams, flat_tag_pose, render_tag_frame
from quadlog.vision.tags import tag_object_points

CAM = CameraModel.from_config(CameraConfig())


def test_true_corners_are_the_pinhole_projection() -> None:
    rng = np.random.default_rng(0)
    R_W_C = exp_so3(np.array([0.1, -0.05, 0.3]))
    p_W_C = np.array([0.2, -0.1, -1.5])
    R_W_M, p_W_M = flat_tag_pose([0.1, 0.05, 0.0], 0.7)
    fr = render_tag_frame(CAM, R_W_C, p_W_C, (R_W_M, p_W_M), 3, 0.2, rng)
    # independent: world corners -> camera frame -> K
    Pw = tag_object_points(0.2) @ R_W_M.T + p_W_M
    Pc = (Pw - p_W_C) @ R_W_C  # R_C_W = R_W_C^T, row-vector form
    uv = (Pc @ CAM.K.T)[:, :2] / Pc[:, 2:3]
    assert np.allclose(fr.corners_px, uv, atol=1e-9)
    assert fr.visible and fr.gray.shape == (480, 640) and fr.gray.dtype == np.uint8


def test_pixel_aligned_edge_is_exact_without_blur() -> None:
    """f = 600, 1 m, tag 0.2 m at the centre: a 15 px cell with edges on pixel boundaries, so
    a clean render has pure black/white pixels on both sides of the left edge."""
    rng = np.random.default_rng(0)
    fr = render_tag_frame(CAM, np.eye(3), np.array([0.0, 0.0, -1.0]),
                          flat_tag_pose([0.0, 0.0, 0.0]), 0, 0.2, rng, RenderParams.clean())
    x_edge = fr.corners_px[0, 0]  # left edge of the black square, OpenCV px
    assert abs(x_edge - (319.5 - 60.0)) < 1e-9
    row = fr.gray[240].astype(int)
    p = RenderParams()
    xi = int(round(x_edge - 0.5))  # last pixel left of the boundary
    assert row[xi] == round(p.white_dn) and row[xi + 1] == round(p.black_dn)


def test_matches_supersampled_area_render() -> None:
    """An 8x supersampled render box-filtered down is the area-sampling reference; after the
    optical blur the fast render agrees with it to a few DN."""
    S = 8
    K8 = CAM.K.copy()
    K8[:2, :2] *= S
    K8[0, 2] = S * CAM.cx + (S - 1) / 2
    K8[1, 2] = S * CAM.cy + (S - 1) / 2
    cam8 = CameraModel(K=K8, width=640 * S, height=480 * S)
    p = RenderParams(exposure_gain=0, exposure_offset_dn=0, read_noise_dn=0, blur_sigma_px=0)
    pose = flat_tag_pose([0.03, -0.02, 0.0], 0.4)
    R = exp_so3(np.array([0.05, 0.02, 0.0]))
    pc = np.array([0.0, 0.0, -1.3])
    a = render_tag_frame(CAM, R, pc, pose, 7, 0.2, np.random.default_rng(1), p)
    b = render_tag_frame(cam8, R, pc, pose, 7, 0.2, np.random.default_rng(1), p)
    ref = cv2.resize(b.gray, (640, 480), interpolation=cv2.INTER_AREA)
    assert np.allclose((b.corners_px - (S - 1) / 2) / S, a.corners_px, atol=1e-9)
    x0, y0 = np.floor(a.corners_px.min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(a.corners_px.max(axis=0)).astype(int) + 4
    da = cv2.GaussianBlur(a.gray, (0, 0), 0.7)[y0:y1, x0:x1].astype(float)
    db = cv2.GaussianBlur(ref, (0, 0), 0.7)[y0:y1, x0:x1].astype(float)
    assert np.sqrt(np.mean((da - db) ** 2)) < 6.0


def test_seeded_determinism_and_noise() -> None:
    args = (CAM, np.eye(3), np.array([0.0, 0.0, -1.2]), flat_tag_pose([0, 0, 0], 0.2), 1, 0.2)
    a = render_tag_frame(*args, np.random.default_rng(42))
    b = render_tag_frame(*args, np.random.default_rng(42))
    c = render_tag_frame(*args, np.random.default_rng(43))
    assert np.array_equal(a.gray, b.gray)
    assert not np.array_equal(a.gray, c.gray)
    clean = render_tag_frame(*args, np.random.default_rng(42),
                             RenderParams(exposure_gain=0, exposure_offset_dn=0))
    noisy_std = RenderParams().read_noise_dn
    d = a.gray.astype(float) - clean.gray.astype(float)
    assert d.std() > 0.5 * noisy_std


def test_occlusion_changes_only_near_the_tag() -> None:
    args = (CAM, np.eye(3), np.array([0.0, 0.0, -1.0]), flat_tag_pose([0, 0, 0], 0.0), 2, 0.2)
    base = RenderParams.clean()
    occ = RenderParams(**{**base.__dict__, "occlusion_prob": 1.0})
    a = render_tag_frame(*args, np.random.default_rng(5), base)
    b = render_tag_frame(*args, np.random.default_rng(5), occ)
    diff = np.argwhere(a.gray != b.gray)
    assert len(diff) > 50
    lo = a.corners_px.min(axis=0) - 0.6 * 60
    hi = a.corners_px.max(axis=0) + 0.6 * 60
    assert np.all(diff[:, ::-1] >= lo) and np.all(diff[:, ::-1] <= hi)


def test_tag_out_of_view_and_behind() -> None:
    rng = np.random.default_rng(0)
    fr = render_tag_frame(CAM, np.eye(3), np.array([5.0, 0.0, -1.0]), flat_tag_pose([0, 0, 0]),
                          0, 0.2, rng)
    assert not fr.visible
    # camera below the tag plane looking down: the tag is behind it
    fr = render_tag_frame(CAM, np.eye(3), np.array([0.0, 0.0, 0.5]), flat_tag_pose([0, 0, 0]),
                          0, 0.2, rng)
    assert not fr.visible and np.all(np.isnan(fr.corners_px))


def test_distorted_corners_follow_the_camera_model() -> None:
    cam = CameraModel(K=CAM.K, D=np.array([-0.25, 0.08, 0.001, -0.001, 0.0]))
    rng = np.random.default_rng(3)
    pose = flat_tag_pose([0.25, 0.15, 0.0], 0.3)
    fr = render_tag_frame(cam, np.eye(3), np.array([0.0, 0.0, -1.0]), pose, 0, 0.2, rng,
                          RenderParams.clean())
    assert np.allclose(fr.corners_px, cam.project(tag_object_points(0.2) @ pose[0].T
                                                   + pose[1] - [0, 0, -1.0]))
    # the rendered corner is dark just inside, bright just outside along the diagonal
    c, ctr = fr.corners_px[2], fr.corners_px.mean(axis=0)
    u = (ctr - c) / np.linalg.norm(ctr - c)
    inside = np.round(c + 3 * u).astype(int)
    outside = np.round(c - 3 * u).astype(int)
    assert fr.gray[inside[1], inside[0]] < 80 < fr.gray[outside[1], outside[0]]


def test_above_the_horizon_is_sky_not_mirrored_floor() -> None:
    p = RenderParams.clean()
    R = exp_so3(np.array([1.2, 0.0, 0.0]))  # pitched 69 deg: the horizon is in view
    fr = render_tag_frame(CAM, R, np.array([0.0, 0.0, -1.5]), flat_tag_pose([0, 0, 0]), 0, 0.2,
                          np.random.default_rng(0), p)
    # rays through row v go down iff r3 . K^-1 [u, v, 1] > 0; find the first such row
    line = R[2] @ np.linalg.inv(CAM.K)
    v_h = -(line[0] * 319.5 + line[2]) / line[1]
    assert 2 < v_h < 470
    assert np.all(fr.gray[: int(v_h) - 2] == round(p.sky_dn))
    assert fr.gray[int(v_h) + 30:].std() > 5  # floor texture below
    # a level camera sees no sky at all
    lv = render_tag_frame(CAM, np.eye(3), np.array([0.0, 0.0, -1.5]), flat_tag_pose([0, 0, 0]),
                          0, 0.2, np.random.default_rng(0), p)
    assert not np.any(np.all(lv.gray == round(p.sky_dn), axis=1))
