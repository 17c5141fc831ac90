"""Camera calibration: fx != fy, the three distortion models against OpenCV's projections,
calibration files (ROS camera_info, Kalibr camchain, OpenCV FileStorage), which source wins
(a default is not an override), and images of another size than the calibration."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from quadlog.bagio.calibration import read_camera_info
from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, load_config
from quadlog.errors import ConfigError
from quadlog.vision.lens import project_points, undistort_px

# the real calibrations this was asked for: 329.9 / 332.9 and 699.4 / 677.7 px
K_A = np.array([[329.9, 0.0, 321.2], [0.0, 332.9, 238.7], [0.0, 0.0, 1.0]])
K_B = np.array([[699.4, 0.0, 640.3], [0.0, 677.7, 355.1], [0.0, 0.0, 1.0]])
D_PB = np.array([-0.28, 0.09, 0.0012, -0.0007, -0.012])
D_RAT = np.array([0.4, -0.1, 0.001, -0.0005, 0.02, 0.75, -0.05, 0.06])
D_EQ = np.array([-0.012, 0.004, -0.003, 0.0008])


def _points(n: int = 60) -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.column_stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-0.6, 0.6, n),
                            rng.uniform(1.0, 3.0, n)])


@pytest.mark.parametrize(("model", "K", "D"), [("plumb_bob", K_A, D_PB),
                                               ("rational_polynomial", K_B, D_RAT),
                                               ("equidistant", K_A, D_EQ)])
def test_project_matches_opencv(model: str, K: np.ndarray, D: np.ndarray) -> None:
    cam = CameraModel(K=K, D=D, width=640, height=480, distortion_model=model)
    P = _points()
    if model == "equidistant":
        ref, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), np.zeros((3, 1)),
                                           np.zeros((3, 1)), K, D.reshape(4, 1))
    else:
        ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(project_points(P, np.zeros(3), np.zeros(3), cam),
                               ref.reshape(-1, 2), atol=1e-9)
    # the inverse: undistorted pixels are the pinhole projection with the same K
    pin = (K @ (P / P[:, 2:3]).T).T[:, :2]
    np.testing.assert_allclose(undistort_px(ref.reshape(-1, 2), cam), pin, atol=1e-6)


def test_config_fx_fy_and_shorthand() -> None:
    assert CameraConfig().K[0, 0] == pytest.approx(600.0)  # 1.8 mm / 3 um
    c = load_config(overrides={"camera": {"fx": 329.9, "fy": 332.9}})
    assert c.camera.K[0, 0] == 329.9 and c.camera.K[1, 1] == 332.9
    cam = CameraModel.from_config(load_config(overrides={"camera": {
        "distortion_model": "equidistant", "distortion": list(D_EQ)}}).camera)
    assert cam.is_fisheye and cam.D.shape == (4,)
    with pytest.raises(ConfigError, match="rational_polynomial takes 8"):
        load_config(overrides={"camera": {"distortion_model": "rational_polynomial"}})
    with pytest.raises(ConfigError, match="camera.distortion_model"):
        load_config(overrides={"camera": {"distortion_model": "kb8"}})


def test_origins_know_the_keys_a_user_set(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[camera]\nfx = 500.0\n[controller]\nkp = 3.0\n")
    c = load_config(p)
    assert c.user_set("camera") == {"fx": str(p)}
    # kp = 3.0 is the default value, written by the user: still theirs
    assert c.origin("controller", "kp") == str(p)
    assert c.origin("camera", "fy") is None and c == load_config(p)
    assert load_config().origins == ()


ROS_YAML = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [329.9, 0.0, 321.2, 0.0, 332.9, 238.7, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.28, 0.09, 0.0012, -0.0007, -0.012]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [300, 0, 320, 0, 0, 300, 240, 0, 0, 0, 1, 0]
"""

KALIBR = """cam0:
  T_cam_imu:
  - [0.0, -1.0, 0.0, 0.02]
  - [-1.0, 0.0, 0.0, -0.01]
  - [0.0, 0.0, -1.0, 0.05]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: []
  camera_model: pinhole
  distortion_coeffs: [-0.012, 0.004, -0.003, 0.0008]
  distortion_model: equidistant
  intrinsics: [699.4, 677.7, 640.3, 355.1]
  resolution: [1280, 720]
  rostopic: /camera/image_raw
"""


def _opencv_file(path: Path, K: np.ndarray, D: np.ndarray, w: int, h: int) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", w)
    fs.write("image_height", h)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D.reshape(1, -1))
    fs.release()


def test_ros_camera_info_yaml(tmp_path: Path) -> None:
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_YAML)
    cam, note = read_camera_info(p)
    np.testing.assert_allclose(cam.K, K_A)
    np.testing.assert_allclose(cam.D, D_PB)
    assert (cam.width, cam.height, cam.distortion_model) == (640, 480, "plumb_bob")
    assert "ROS camera_info" in note and cam.R_C_B is None
    P = _points()
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K_A, D_PB)
    np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), atol=1e-9)


def test_kalibr_camchain_sets_the_mounting(tmp_path: Path) -> None:
    p = tmp_path / "camchain.yaml"
    p.write_text(KALIBR)
    cam, note = read_camera_info(p)
    np.testing.assert_allclose(cam.K, K_B)
    assert cam.distortion_model == "equidistant" and (cam.width, cam.height) == (1280, 720)
    P = _points()
    ref, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), np.zeros((3, 1)), np.zeros((3, 1)),
                                       K_B, D_EQ.reshape(4, 1))
    np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), atol=1e-9)
    assert "T_cam_imu" in note and "mounting" in note
    # p_C = R p_I + t with the IMU in FLU: a body-FRD point maps to the same camera point
    R = np.array([[0.0, -1, 0], [-1, 0, 0], [0, 0, -1]])
    t = np.array([0.02, -0.01, 0.05])
    p_flu = np.array([0.3, -0.2, 0.7])
    p_c = R @ p_flu + t
    p_frd = np.diag([1.0, -1, -1]) @ p_flu
    assert cam.R_C_B is not None and cam.t_C_B is not None
    np.testing.assert_allclose(cam.R_C_B @ p_c + cam.t_C_B, p_frd, atol=1e-12)


def test_opencv_filestorage(tmp_path: Path) -> None:
    for suffix in (".yaml", ".xml"):
        p = tmp_path / f"calib{suffix}"
        _opencv_file(p, K_B, D_RAT, 1280, 720)
        cam, note = read_camera_info(p)
        assert cam.distortion_model == "rational_polynomial" and "OpenCV" in note
        np.testing.assert_allclose(cam.K, K_B)
        P = _points()
        ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K_B, D_RAT)
        np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize(("text", "match"), [
    ("foo: 1\n", "not a known calibration format"),
    ("[1, 2]\n", "not a calibration file"),
    ("camera_matrix: {data: [1, 2]}\nimage_width: 1\nimage_height: 1\n", "9 finite numbers"),
    (ROS_YAML.replace("plumb_bob", "kb8"), "distortion model 'kb8'"),
    (ROS_YAML.replace("image_width: 640", "image_width: 0"), "must be positive"),
    (KALIBR.replace("[1280, 720]", "1280"), "resolution must be"),
])
def test_bad_calibration_files_are_one_line(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as ei:
        read_camera_info(p)
    assert str(ei.value).startswith(str(p)) and "\n" not in str(ei.value)
    with pytest.raises(ConfigError, match="no such calibration file"):
        read_camera_info(tmp_path / "absent.yaml")


def test_scaled_to_keeps_the_rays() -> None:
    cam = CameraModel(K=K_B, D=np.zeros(5), width=1280, height=720)
    half = cam.scaled_to(640, 360)
    P = _points()
    # a pixel centre of the half-size image covers two full-size pixels: u' = (u + 0.5)/2 - 0.5
    np.testing.assert_allclose(half.project(P), (cam.project(P) + 0.5) / 2 - 0.5, atol=1e-9)


def _log_with_camera(path: Path, img_size: tuple[int, int] = (640, 480),
                     info: bool = True) -> Path:
    from quadlog.bagio import LogWriter

    cam = CameraModel(K=K_A, D=D_PB, width=640, height=480)
    with LogWriter(path, fmt="mcap") as w:
        for i in range(3):
            t = 10**9 + i * 50_000_000
            if info:
                w.camera_info(t, cam)
            w.image(t, np.full((img_size[1], img_size[0]), 128, np.uint8))
    return path


def test_which_camera_wins(tmp_path: Path) -> None:
    from quadlog.bagio import open_log

    log = _log_with_camera(tmp_path / "cam.mcap")
    with open_log(log) as lg:  # defaults are not an override: the log's CameraInfo
        cam = lg.camera_model(load_config())
        assert cam.source == "camera_info" and cam.fx == pytest.approx(329.9)
    toml = tmp_path / "c.toml"
    toml.write_text("[camera]\nfx = 330.5\nfy = 333.0\n")
    with open_log(log) as lg:  # the user's [camera] intrinsics win, with a note
        cam = lg.camera_model(load_config(toml))
        assert cam.source == "config" and cam.fx == 330.5 and cam.fy == 333.0
        assert any("camera intrinsics from [camera] (fx, fy)" in n and "over the log's" in n
                   for n in lg.notes)
    calib = tmp_path / "ost.yaml"
    calib.write_text(ROS_YAML.replace("329.9", "331.0"))
    with open_log(log) as lg:  # --camera-info wins over both
        cam = lg.camera_model(load_config(toml, overrides={"camera": {
            "info_file": str(calib)}}))
        assert cam.source == "file" and cam.fx == 331.0
        assert any("ROS camera_info" in n for n in lg.notes)
    # a relative info_file in a TOML is taken from the TOML's folder
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "ost.yaml").write_text(ROS_YAML)
    t2 = tmp_path / "sub" / "c.toml"
    t2.write_text('[camera]\ninfo_file = "ost.yaml"\n')
    assert load_config(t2).camera.info_file == str(tmp_path / "sub" / "ost.yaml")


def test_image_size_differs_from_calibration(tmp_path: Path) -> None:
    from quadlog.bagio import open_log
    from quadlog.errors import LogReadError

    half = _log_with_camera(tmp_path / "half.mcap", img_size=(320, 240))
    with open_log(half) as lg:  # same scale on both axes: K scaled, with a warning
        cam = lg.camera_model(load_config())
        assert (cam.width, cam.height) == (320, 240)
        assert cam.fx == pytest.approx(329.9 / 2) and cam.cx == pytest.approx(
            (321.2 + 0.5) / 2 - 0.5)
        assert any("K scaled by 0.5" in w for w in lg.warnings)
    odd = _log_with_camera(tmp_path / "odd.mcap", img_size=(640, 360))
    with open_log(odd) as lg, pytest.raises(LogReadError, match="are 640x360 but the camera"):
        lg.camera_model(load_config())


def test_fisheye_end_to_end_render_detect_pose() -> None:
    """A tag seen through an equidistant lens: rendered through cv2.fisheye, detected, its
    corners refined with the lens model and its pose solved through cv2.fisheye: the range
    comes back (the plumb_bob path would read the k1..k4 as k1 k2 p1 p2)."""
    from quadlog.config import VisionConfig
    from quadlog.vision.detect import make_detector
    from quadlog.vision.pose import estimate_pose
    from quadlog.vision.render import RenderParams, flat_tag_pose, render_tag_frame
    from quadlog.vision.tags import tag_object_points

    K = np.array([[420.0, 0.0, 319.5], [0.0, 418.0, 239.5], [0.0, 0.0, 1.0]])
    cam = CameraModel(K=K, D=np.array([0.08, -0.03, 0.01, -0.002]), width=640, height=480,
                      distortion_model="equidistant")
    pose = flat_tag_pose([0.35, 0.2, 0.0], 0.3)
    fr = render_tag_frame(cam, np.eye(3), np.array([0.0, 0.0, -1.2]), pose, 3, 0.25,
                          np.random.default_rng(0), RenderParams.clean())
    truth = cam.project(tag_object_points(0.25) @ pose[0].T + pose[1] - [0, 0, -1.2])
    np.testing.assert_allclose(fr.corners_px, truth)
    det = make_detector(VisionConfig(), camera=cam).detect(fr.gray)
    assert [d.tag_id for d in det] == [3]
    assert np.abs(np.asarray(det[0].corners) - truth).max() < 0.5
    p = estimate_pose(det[0], cam, 0.25)
    assert p is not None
    want = np.linalg.norm(pose[1] - [0, 0, -1.2])
    assert abs(p.range_m - want) < 0.01 * want
