"""The camera model of a log (quadlog.bagio.reader.Log.camera_model): a calibration file, the
user's [camera] intrinsics, the log's first valid CameraInfo or the config's defaults, checked
against the size of the log's first image. ``log`` is a quadlog.bagio.reader.Log."""

from __future__ import annotations

import warnings as _warnings
from typing import Any

import numpy as np

from quadlog.bagio.rows import _attr
from quadlog.config import CameraConfig, Config
from quadlog.errors import LogReadError


def choose_camera(log: Any, fallback: CameraConfig | Config | None) -> Any:
    """The camera model before the image-size check (see quadlog.bagio.reader.Log.camera_model)."""
    from quadlog.camera import CameraModel

    user: dict[str, str] = {}
    if isinstance(fallback, Config):
        user = fallback.user_set("camera")
        cam_cfg = fallback.camera
    else:
        cam_cfg = fallback or CameraConfig()
    log_cam = log_camera_info(log)
    where = " (over the log's CameraInfo)" if log_cam is not None else ""
    if cam_cfg.info_file:
        from quadlog.bagio.calibration import read_camera_info

        cam, note = read_camera_info(cam_cfg.info_file)
        log._note(note + where)
        return cam
    keys = [k for k in CameraConfig.INTRINSIC_KEYS if k in user]
    if keys:
        src = sorted({user[k] for k in keys})
        log._note(f"camera intrinsics from [camera] ({', '.join(keys)}) in "
                   f"{', '.join(src)}{where}")
        return CameraModel.from_config(cam_cfg)
    if log_cam is not None:
        return log_cam
    why = "the log has no CameraInfo"
    if log.has("camera_info"):
        why = f"{log.roles['camera_info']} has no valid intrinsics (K zero)"
    msg = f"{why}: using the config's camera intrinsics"
    log._warn(msg)
    _warnings.warn(f"{log.path}: {msg}", stacklevel=3)
    return CameraModel.from_config(cam_cfg)


def log_camera_info(log: Any) -> Any:
    """The first valid CameraInfo as a CameraModel, or None."""
    from quadlog.camera import MODEL_ALIASES, CameraModel

    if not log.has("camera_info"):
        return None
    topic = log.roles["camera_info"]
    c0 = log._conns[topic][0]
    assert log._registry is not None
    decode = log._registry.decoder(c0.msgtype, c0.encoding)
    raw = log._iter({c.gid for c in log._conns[topic]})
    try:
        for _gid, _t, data in raw:
            full = _camera_info_full(decode, data)
            if full is not None and _valid_intrinsics(full[0], full[2]):
                K, D_all, width, height, name = full
                model = MODEL_ALIASES.get(name, "plumb_bob")
                n = {"equidistant": 4, "rational_polynomial": 8}.get(model, 5)
                D = np.concatenate([D_all, np.zeros(8)])[:n]
                return CameraModel(K=K / K[2, 2], D=D, width=width, height=height,
                                   distortion_model=model, source="camera_info")
    finally:
        raw.close()  # stop the source's pass (no further chunks are read)
    return None

def check_image_size(log: Any, cam: Any, assumed: bool = False) -> Any:
    """The camera against the size of the log's first decodable image (see camera_model).
    ``assumed``: the camera is the config's defaults (no calibration at all): then it is
    only rescaled to the images, with a warning, whatever the two sizes."""
    if not (log.has("image") or log.has("image_compressed")):
        return cam
    frame = None
    it = log.iter_images()
    try:
        frame = next(it, None)
    finally:
        getattr(it, "close", lambda: None)()
    if frame is None:
        return cam
    h, w = frame.gray.shape[:2]
    if (w, h) == (cam.width, cam.height):
        return cam
    sx, sy = w / cam.width, h / cam.height
    what = {"file": "the calibration file", "camera_info": "the log's CameraInfo",
            "config": "[camera]"}.get(cam.source, cam.source)
    if assumed:
        log._warn(f"images on {frame.topic} are {w}x{h}, the default camera "
                   f"{cam.width}x{cam.height}: its K scaled to the images (an assumption:"
                   " give the calibration, --camera-info FILE or [camera])")
        return cam.scaled_to(w, h)
    if abs(sx - sy) > 1e-9:
        raise LogReadError(
            f"images on {frame.topic} are {w}x{h} but the camera from {what} is "
            f"{cam.width}x{cam.height} (not the same scale on both axes: a calibration of "
            "another camera or crop); give the matching calibration (--camera-info FILE or "
            "[camera] width/height/fx/fy/cx/cy)", path=log.path)
    log._warn(f"images on {frame.topic} are {w}x{h}, the camera from {what} is "
               f"{cam.width}x{cam.height}: K scaled by {sx:.4g} (binned or resized images;"
               " check the calibration)")
    return cam.scaled_to(w, h)


def _camera_info_full(decode: Any, data: bytes | memoryview
                      ) -> tuple[np.ndarray, np.ndarray, int, int, str] | None:
    """(K 3x3, every D coefficient, width, height, distortion_model lower-case) of one
    serialized CameraInfo, or None when it is malformed (one decode)."""
    try:
        m = decode(data)
        K = np.array(_attr(m, "K", "k"), dtype=float).reshape(3, 3)
        D = np.array(_attr(m, "D", "d"), dtype=float).ravel()
        return K, D, int(m.width), int(m.height), str(m.distortion_model).strip().lower()
    except Exception:  # noqa: BLE001 - a malformed message is skipped
        return None


def _valid_intrinsics(K: np.ndarray, width: int) -> bool:
    return bool(K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] != 0 and width > 0)
