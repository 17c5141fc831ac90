"""Camera calibration files: ``--camera-info FILE``.

Three formats, told apart by their content:

- ROS camera_info YAML, as written by camera_calibration / camera_info_manager:
  ``image_width``, ``image_height``, ``camera_matrix: {rows, cols, data}``,
  ``distortion_model``, ``distortion_coefficients: {data}``.
- Kalibr camchain YAML (``cam0: {camera_model: pinhole, intrinsics: [fu, fv, pu, pv],
  distortion_model: radtan | equidistant, distortion_coeffs, resolution: [w, h],
  T_cam_imu}``). ``radtan`` (k1 k2 r1 r2) is plumb_bob with k3 = 0. ``T_cam_imu`` maps IMU-frame
  points into the camera frame (p_C = R p_I + t): it sets the camera mounting, with the IMU frame
  taken as FLU (REP 103, what ROS IMU drivers publish) and turned into quadlog's FRD body
  frame: R_C_B = diag(1, -1, -1) R^T, t_C_B = diag(1, -1, -1) (-R^T t).
- OpenCV FileStorage (``%YAML:1.0`` or XML, cv2.FileStorage; as written by OpenCV's calibration
  sample): ``camera_matrix`` (or ``K`` / ``cameraMatrix``), ``distortion_coefficients`` (or
  ``D`` / ``dist_coeffs`` / ``distCoeffs``), ``image_width``, ``image_height``, optional
  ``distortion_model``.

Every problem is one :class:`~quadlog.errors.ConfigError` line naming the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from quadlog.camera import MODEL_ALIASES, CameraModel
from quadlog.errors import ConfigError

_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def read_camera_info(path: str | Path) -> tuple[CameraModel, str]:
    """(camera model, a note saying what the file gave) from a calibration file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise ConfigError("no such calibration file", path=p) from None
    except OSError as err:
        raise ConfigError(f"cannot read calibration file: {err.strerror or err}",
                          path=p) from None
    head = text.lstrip()[:200]
    if (head.startswith(("%YAML:1.0", "%YAML 1.0", "<?xml", "<opencv_storage"))
            or "opencv-matrix" in text):
        return _opencv(p)
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"not valid YAML ({first})", path=p) from None
    if not isinstance(data, dict):
        raise ConfigError("not a calibration file (expected a YAML mapping: ROS camera_info, "
                          "Kalibr camchain or OpenCV FileStorage)", path=p)
    if "camera_matrix" in data:
        return _ros(p, data)
    cams = sorted(k for k, v in data.items() if isinstance(v, dict) and "intrinsics" in v)
    if cams:
        return _kalibr(p, data, cams)
    raise ConfigError("not a known calibration format: no camera_matrix (ROS camera_info) and "
                      "no camN with intrinsics (Kalibr camchain)", path=p)


def _num_list(p: Path, key: str, v: Any, n: tuple[int, ...]) -> np.ndarray:
    if isinstance(v, dict):
        v = v.get("data")
    try:
        a = np.asarray(v, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ConfigError(f"{key} must be numbers, got {v!r}", path=p) from None
    if a.size not in n or not np.all(np.isfinite(a)):
        raise ConfigError(f"{key} must hold {' or '.join(map(str, n))} finite numbers, got "
                          f"{a.size}", path=p)
    return a


def _model(p: Path, name: Any) -> str:
    key = str(name or "").strip().lower()
    if key not in MODEL_ALIASES:
        raise ConfigError(f"distortion model {name!r} is not supported (plumb_bob/radtan, "
                          "rational_polynomial, equidistant/fisheye)", path=p)
    return MODEL_ALIASES[key]


def _check(p: Path, K: np.ndarray, D: np.ndarray, model: str, w: Any, h: Any) -> CameraModel:
    try:
        wi, hi = int(w), int(h)
    except (TypeError, ValueError):
        raise ConfigError(f"image size must be integers, got {w!r} x {h!r}", path=p) from None
    if wi <= 0 or hi <= 0:
        raise ConfigError(f"image size {wi} x {hi} must be positive", path=p)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] != 0):
        raise ConfigError("camera matrix has no valid focal lengths (fx, fy > 0)", path=p)
    K = K / K[2, 2]
    want = {"plumb_bob": (4, 5, 8, 12, 14), "rational_polynomial": (8, 12, 14),
            "equidistant": (4,)}[model]
    if D.size not in want:
        raise ConfigError(f"{model} needs {' or '.join(map(str, want))} distortion "
                          f"coefficients, got {D.size}", path=p)
    if model == "plumb_bob" and D.size > 5:
        model = "rational_polynomial" if np.any(D[5:8] != 0) else "plumb_bob"
    if model != "equidistant":
        D = np.concatenate([D, np.zeros(8)])[: 8 if model == "rational_polynomial" else 5]
        if D.size > 8 or np.any(np.asarray(D)[8:] != 0):  # pragma: no cover - cut above
            raise ConfigError("thin-prism / tilted coefficients are not supported", path=p)
    return CameraModel(K=K, D=D, width=wi, height=hi, distortion_model=model, source="file")


def _ros(p: Path, d: dict[str, Any]) -> tuple[CameraModel, str]:
    K = _num_list(p, "camera_matrix", d.get("camera_matrix"), (9,)).reshape(3, 3)
    D = _num_list(p, "distortion_coefficients", d.get("distortion_coefficients", []),
                  (0, 4, 5, 8, 12, 14))
    model = _model(p, d.get("distortion_model", "plumb_bob"))
    if D.size == 0:
        D = np.zeros(4 if model == "equidistant" else 5)
    cam = _check(p, K, D, model, d.get("image_width"), d.get("image_height"))
    name = d.get("camera_name")
    return cam, (f"camera from {p} (ROS camera_info{f' {name}' if name else ''}): "
                 f"fx {cam.fx:.6g}, fy {cam.fy:.6g}, {cam.width}x{cam.height}, "
                 f"{cam.distortion_model}")


def _kalibr(p: Path, d: dict[str, Any], cams: list[str]) -> tuple[CameraModel, str]:
    name = cams[0]
    c = d[name]
    if str(c.get("camera_model", "pinhole")).lower() != "pinhole":
        raise ConfigError(f"{name}: camera_model {c.get('camera_model')!r} is not supported "
                          "(pinhole only)", path=p)
    fu, fv, pu, pv = _num_list(p, f"{name}.intrinsics", c.get("intrinsics"), (4,))
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    model = _model(p, c.get("distortion_model", "radtan"))
    D = _num_list(p, f"{name}.distortion_coeffs", c.get("distortion_coeffs", [0, 0, 0, 0]),
                  (4, 5, 8))
    res = c.get("resolution")
    if not (isinstance(res, list) and len(res) == 2):
        raise ConfigError(f"{name}.resolution must be [width, height], got {res!r}", path=p)
    cam = _check(p, K, D, model, res[0], res[1])
    note = (f"camera from {p} (Kalibr camchain {name}"
            f"{', first of ' + ', '.join(cams) if len(cams) > 1 else ''}): fx {cam.fx:.6g}, "
            f"fy {cam.fy:.6g}, {cam.width}x{cam.height}, {cam.distortion_model}")
    if "T_cam_imu" in c:
        T = _num_list(p, f"{name}.T_cam_imu", c["T_cam_imu"], (16,)).reshape(4, 4)
        R, t = T[:3, :3], T[:3, 3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise ConfigError(f"{name}.T_cam_imu: the rotation is not orthonormal", path=p)
        R_C_B = _FLU_TO_FRD @ R.T
        t_C_B = _FLU_TO_FRD @ (-R.T @ t)
        cam = CameraModel(K=cam.K, D=cam.D, width=cam.width, height=cam.height,
                          distortion_model=cam.distortion_model, source="file",
                          R_C_B=R_C_B, t_C_B=t_C_B)
        note += ("; the camera mounting (R_C_B, t_C_B) is set from T_cam_imu, the IMU frame "
                 "taken as FLU (REP 103)")
    return cam, note


def _opencv(p: Path) -> tuple[CameraModel, str]:
    import cv2

    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error as err:
        first = str(err).strip().splitlines()[-1] if str(err).strip() else "cv2.error"
        raise ConfigError(f"not a readable OpenCV FileStorage ({first})", path=p) from None
    try:
        if not fs.isOpened():
            raise ConfigError("not a readable OpenCV FileStorage", path=p)

        def mat(*names: str) -> np.ndarray | None:
            for n in names:
                node = fs.getNode(n)
                if not node.empty():
                    m = node.mat()
                    if m is not None:
                        return np.asarray(m, dtype=float)
            return None

        def num(*names: str) -> Any:
            for n in names:
                node = fs.getNode(n)
                if not node.empty():
                    return node.real()
            return None

        K = mat("camera_matrix", "cameraMatrix", "K")
        if K is None or K.size != 9:
            raise ConfigError("no 3x3 camera_matrix (or K, cameraMatrix) in the FileStorage",
                              path=p)
        D = mat("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")
        D = np.zeros(5) if D is None else D.ravel()
        mnode = fs.getNode("distortion_model")
        model = _model(p, mnode.string() if not mnode.empty() else "plumb_bob")
        w, h = num("image_width", "imageWidth"), num("image_height", "imageHeight")
        if w is None or h is None:
            raise ConfigError("no image_width / image_height in the FileStorage", path=p)
        cam = _check(p, K.reshape(3, 3), D, model, w, h)
    finally:
        fs.release()
    return cam, (f"camera from {p} (OpenCV FileStorage): fx {cam.fx:.6g}, fy {cam.fy:.6g}, "
                 f"{cam.width}x{cam.height}, {cam.distortion_model}")
