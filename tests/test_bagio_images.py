"""Image decoding: every supported raw encoding, row padding, compressed jpeg/png, and the
writer's compressed frames read back through iter_images."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log
from quadlog.bagio.images import compressed_to_gray, raw_to_gray

rng = np.random.default_rng(0)
GRAY = rng.integers(0, 256, (7, 5), dtype=np.uint8)


def test_mono8_with_row_padding() -> None:
    step = 8  # 3 bytes of padding per row
    buf = np.zeros((7, step), np.uint8)
    buf[:, :5] = GRAY
    assert np.array_equal(raw_to_gray(buf.tobytes(), "mono8", 7, 5, step), GRAY)


@pytest.mark.parametrize("big", [False, True])
def test_mono16_full_range(big: bool) -> None:
    px = np.array([[0, 257, 65535, 32896]], dtype=">u2" if big else "<u2")
    out = raw_to_gray(px.tobytes(), "mono16", 1, 4, 8, is_bigendian=big)
    assert out.tolist() == [[0, 1, 255, 128]]


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_colour_to_gray_bt601(enc: str) -> None:
    rgb = rng.integers(0, 256, (6, 4, 3), dtype=np.uint8)
    img = rgb if enc.startswith("rgb") else rgb[..., ::-1]
    if enc.endswith("a8"):
        img = np.concatenate([img, np.full((6, 4, 1), 255, np.uint8)], axis=2)
    out = raw_to_gray(img.tobytes(), enc, 6, 4, 4 * img.shape[2])
    ref = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert np.abs(out.astype(float) - ref).max() <= 1.0


def test_bad_raw_images() -> None:
    with pytest.raises(ValueError, match="unsupported image encoding"):
        raw_to_gray(b"\0" * 70, "bayer_rggb8", 7, 10, 10)
    with pytest.raises(ValueError, match="too short"):
        raw_to_gray(b"\0" * 10, "mono8", 7, 5, 5)


def test_compressed_png_exact_and_garbage() -> None:
    ok, png = cv2.imencode(".png", GRAY)
    assert ok and np.array_equal(compressed_to_gray(png.tobytes(), "png"), GRAY)
    with pytest.raises(ValueError, match="does not decode"):
        compressed_to_gray(b"not an image", "jpeg")


@pytest.mark.parametrize("enc", ["png", "jpeg"])
def test_compressed_frames_through_the_log(tmp_path: Path, enc: str) -> None:
    frames = [np.full((48, 64), 40 * k, np.uint8) for k in range(5)]
    p = tmp_path / "cam.mcap"
    with LogWriter(p, fmt="mcap", image_encoding=enc) as w:
        for k, f in enumerate(frames):
            w.image(10**9 + k * 50_000_000, f)
    with open_log(p) as log:
        assert "image_compressed" in log.roles and "image" not in log.roles
        got = list(log.iter_images())
    assert [g.stamp_ns for g in got] == [10**9 + k * 50_000_000 for k in range(5)]
    for g, f in zip(got, frames, strict=True):
        assert g.gray.dtype == np.uint8 and g.gray.shape == f.shape
        assert np.abs(g.gray.astype(int) - f).max() <= (0 if enc == "png" else 3)
