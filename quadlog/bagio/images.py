"""Camera frames to grey uint8: sensor_msgs/Image and sensor_msgs/CompressedImage.

Raw encodings: mono8 / 8UC1 as is; mono16 / 16UC1 scaled by 1/257 (full 16-bit range to 8 bit;
the byte order follows ``is_bigendian``); rgb8, bgr8, rgba8, bgra8 (and 8UC3 as bgr8) through
OpenCV's ITU-R BT.601 grey conversion. Rows honour ``step`` (padding is dropped). Compressed:
jpeg or png through cv2.imdecode straight to grey.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np

_CHANNELS = {"rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4, "bgra8": 4, "8UC4": 4}


def raw_to_gray(data: np.ndarray | bytes, encoding: str, height: int, width: int, step: int,
                is_bigendian: bool = False) -> np.ndarray:
    """Decode one raw image buffer into grey uint8 (height, width)."""
    import cv2

    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else \
        data.view(np.uint8).ravel()
    enc = encoding.strip()
    if height <= 0 or width <= 0:
        raise ValueError(f"image has no pixels ({width}x{height})")
    if step * height > buf.size:
        raise ValueError(f"image data too short: {buf.size} bytes for {height} rows of {step}")
    rows = buf[: step * height].reshape(height, step)
    if enc in ("mono8", "8UC1"):
        return np.ascontiguousarray(rows[:, :width])
    if enc in ("mono16", "16UC1"):
        px = rows[:, : 2 * width].copy().view(">u2" if is_bigendian else "<u2")
        return (px.astype(np.uint32) * 255 // 65535).astype(np.uint8)
    if enc in _CHANNELS:
        ch = _CHANNELS[enc]
        img = np.ascontiguousarray(rows[:, : ch * width]).reshape(height, width, ch)
        code = {"rgb8": cv2.COLOR_RGB2GRAY, "bgr8": cv2.COLOR_BGR2GRAY,
                "8UC3": cv2.COLOR_BGR2GRAY, "rgba8": cv2.COLOR_RGBA2GRAY,
                "bgra8": cv2.COLOR_BGRA2GRAY, "8UC4": cv2.COLOR_BGRA2GRAY}[enc]
        return cv2.cvtColor(img, code)
    raise ValueError(f"unsupported image encoding {enc!r}")


#: where libjpeg's warnings of one decode are caught (one file per process, reused)
_ERR_FILE: Any = None


def decode_bytes(data: bytes | np.ndarray) -> np.ndarray:
    """Grey pixels of JPEG/PNG bytes. Raises ValueError for empty bytes, bytes that do not
    decode, and images libjpeg warned about while decoding ("Corrupt JPEG data ...", which it
    prints on stderr and otherwise decodes into wrong pixels)."""
    import cv2

    global _ERR_FILE
    if not len(data):
        raise ValueError("empty image (0 bytes)")
    if _ERR_FILE is None:
        _ERR_FILE = tempfile.TemporaryFile()
    err = _ERR_FILE
    err.seek(0)
    err.truncate()
    saved = os.dup(2)
    os.dup2(err.fileno(), 2)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    except cv2.error as e:
        img, why = None, str(e).strip().splitlines()[-1][:120]
    else:
        why = ""
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    err.seek(0)
    said = err.read(4096).decode("utf-8", "replace").strip()
    if img is None:
        raise ValueError("cannot decode image bytes (not JPEG/PNG?)"
                         + (f": {why or said.splitlines()[0][:120]}" if why or said else ""))
    if said:
        raise ValueError(f"corrupt image data: {said.splitlines()[0][:120]}")
    return img


def compressed_to_gray(data: np.ndarray | bytes, fmt: str = "") -> np.ndarray:
    """Decode jpeg/png bytes into grey uint8 (ValueError as :func:`decode_bytes`)."""
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else \
        data.view(np.uint8).ravel()
    try:
        return decode_bytes(buf)
    except ValueError as err:
        raise ValueError(f"compressed image ({fmt or 'unknown format'}) does not decode: {err}") \
            from None


def decode_image(msg: Any, compressed: bool) -> np.ndarray:
    """A decoded (rosbags) Image or CompressedImage message -> grey uint8."""
    if compressed:
        return compressed_to_gray(msg.data, str(getattr(msg, "format", "")))
    return raw_to_gray(msg.data, str(msg.encoding), int(msg.height), int(msg.width),
                       int(msg.step), bool(msg.is_bigendian))


def encode_gray(gray: np.ndarray, encoding: str, jpeg_quality: int = 90) -> bytes:
    """Grey uint8 -> JPEG/PNG bytes with the parameters of
    :meth:`quadlog.bagio.writer.LogWriter.image` (JPEG at ``jpeg_quality``, PNG at compression
    3), so that a caller (the simulated camera driver) can see exactly the pixels the log
    stores: ``compressed_to_gray(encode_gray(g, enc, q))``."""
    import cv2

    img = np.asarray(gray)
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    elif encoding == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        raise ValueError(f"unknown image encoding {encoding!r}; choose jpeg or png")
    if not ok:
        raise ValueError(f"cv2 could not encode a {img.shape} frame as {encoding}")
    return buf.tobytes()
