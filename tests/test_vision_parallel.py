"""Parallel detection (quadlog.vision.parallel): same answers as a serial loop, in order."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, VisionConfig
from quadlog.vision.detect import make_detector
from quadlog.vision.parallel import DetectPool, default_workers, detect_stream
from quadlog.vision.render import flat_tag_pose, render_tag_frame

CAM = CameraModel.from_config(CameraConfig())


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    rng = np.random.default_rng(2)
    out = []
    for i in range(12):
        z = rng.uniform(0.8, 2.5)
        pose = flat_tag_pose(np.r_[rng.uniform(-0.1, 0.1, 2), 0.0], rng.uniform(0, 6.3))
        if i % 4 == 3:  # some frames without a tag
            pose = flat_tag_pose([40.0, 0.0, 0.0])
        out.append(render_tag_frame(CAM, np.eye(3), np.array([0, 0, -z]), pose, i, 0.2,
                                    rng).gray)
    return out


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        x.tag_id == y.tag_id and np.allclose(x.corners, y.corners, atol=1e-9)
        for x, y in zip(a, b, strict=True))


def test_pool_equals_serial_loop(frames: list[np.ndarray]) -> None:
    vis = VisionConfig()
    serial = [make_detector(vis).detect(f) for f in frames]
    assert [len(s) for s in serial] == [1, 1, 1, 0] * 3
    with DetectPool(vis, workers=2, max_in_flight=3) as pool:
        par = list(pool.map(frames))
        # encoded frames are decoded by the workers (PNG is lossless: identical answers)
        pngs = [cv2.imencode(".png", f)[1].tobytes() for f in frames]
        par_png = list(pool.map(pngs))
        # the pool is reusable, and a mix of kinds keeps the order
        mixed = list(pool.map([frames[0], pngs[1], frames[2]]))
        assert pool.frames_done == 2 * len(frames) + 3 and pool.detect_cpu_s > 0
    assert all(_same(a, b) for a, b in zip(serial, par, strict=True))
    assert all(_same(a, b) for a, b in zip(serial, par_png, strict=True))
    assert all(_same(a, b) for a, b in zip(serial[:3], mixed, strict=True))


def test_in_process_and_generator_inputs(frames: list[np.ndarray]) -> None:
    vis = VisionConfig(backend="opencv")
    serial = [make_detector(vis).detect(f) for f in frames[:4]]
    one = list(detect_stream(iter(frames[:4]), vis, workers=1))
    assert all(_same(a, b) for a, b in zip(serial, one, strict=True))


def test_bad_bytes_raise(frames: list[np.ndarray]) -> None:
    with DetectPool(VisionConfig(), workers=1) as pool, pytest.raises(ValueError):
        list(pool.map([b"garbage"]))


def test_default_workers() -> None:
    assert default_workers(VisionConfig(workers=3)) == 3
    assert default_workers(VisionConfig()) >= 1


def test_growing_frame_size_restarts_slots(frames: list[np.ndarray]) -> None:
    small = cv2.resize(frames[0], (320, 240), interpolation=cv2.INTER_AREA)
    vis = VisionConfig()
    det = make_detector(vis)
    with DetectPool(vis, workers=2) as pool:
        out = list(pool.map([small, frames[1], small]))
    assert _same(out[0], det.detect(small)) and _same(out[1], det.detect(frames[1]))
    assert _same(out[2], out[0])
