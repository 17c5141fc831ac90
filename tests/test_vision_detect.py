"""Detectors: AprilTag's reference output on real photos, empty frames, backend agreement."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, VisionConfig
from quadlog.errors import ConfigError
from quadlog.geometry.so3 import exp_so3
from quadlog.vision.detect import (
    Detection,
    OpenCVDetector,
    PupilDetector,
    make_detector,
    refine_corners,
)
from quadlog.vision.render import RenderParams, flat_tag_pose, render_tag_frame

CAM = CameraModel.from_config(CameraConfig())


def _read_reference(txt: Path) -> list[tuple[int, np.ndarray]]:
    out = []
    for line in txt.read_text().splitlines():
        if not line.strip():
            continue
        nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
        out.append((int(nums[0]), np.array(nums[1:9]).reshape(4, 2)))
    return out


def test_real_photos_reproduce_apriltag_reference(apriltag_real: Path) -> None:
    """quad_decimate 1, no edge refinement (the reference's settings): >= 46 of 47 tags, corners
    to <= 0.05 px RMS after the +0.5 px origin is removed (same corner order)."""
    det = PupilDetector(quad_decimate=1.0, refine_edges=False, corner_refine="none")
    n_ref = n_found = 0
    sq = []
    for txt in sorted(apriltag_real.glob("*.txt")):
        ref = _read_reference(txt)
        img = cv2.imread(str(txt.with_suffix(".jpg")), cv2.IMREAD_GRAYSCALE)
        assert img is not None
        dets = det.detect(img)
        for tid, rc in ref:
            n_ref += 1
            rc = rc - 0.5  # AprilTag pixel centres at +0.5 -> OpenCV
            ctr = rc.mean(axis=0)
            cand = [d for d in dets if d.tag_id == tid
                    and np.linalg.norm(d.corners.mean(axis=0) - ctr) < 3.0]
            if cand:
                n_found += 1
                sq.extend(np.sum((cand[0].corners - rc) ** 2, axis=1))
    assert n_ref == 47
    assert n_found >= 46
    assert np.sqrt(np.mean(sq)) <= 0.05


def test_real_photos_backends_agree_on_ids(apriltag_real: Path) -> None:
    p = PupilDetector(corner_refine="none")
    o = OpenCVDetector()
    for jpg in sorted(apriltag_real.glob("*.jpg")) + [apriltag_real / "wpilib/tag1_640_480.jpg"]:
        img = cv2.imread(str(jpg), cv2.IMREAD_GRAYSCALE)
        ids_p = {d.tag_id for d in p.detect(img)}
        ids_o = {d.tag_id for d in o.detect(img)}
        assert ids_o and ids_o == ids_p, jpg.name
    img = cv2.imread(str(apriltag_real / "wpilib/tag1_640_480.jpg"), cv2.IMREAD_GRAYSCALE)
    assert [d.tag_id for d in p.detect(img)] == [1]


def _frames(n: int, seed: int, with_tag: bool = True) -> list[tuple[np.ndarray, np.ndarray, int]]:
    rng = np.random.default_rng(seed)
    out: list[tuple[np.ndarray, np.ndarray, int]] = []
    i = 0
    while len(out) < n:
        i += 1
        z = rng.uniform(0.8, 2.5)
        R = exp_so3(rng.normal(0, 0.1, 3))
        tid = int(rng.integers(0, 587))
        if with_tag:
            pose = flat_tag_pose(np.r_[rng.uniform(-0.1, 0.1, 2) * z, 0.0], rng.uniform(0, 6.3))
        else:  # the tag far outside the field of view: floor only
            pose = flat_tag_pose([50.0, 50.0, 0.0])
        fr = render_tag_frame(CAM, R, np.array([0.0, 0.0, -z]), pose, tid, 0.2, rng,
                              RenderParams(floor_seed=i % 3))
        if with_tag and not fr.visible:
            continue
        out.append((fr.gray, fr.corners_px, tid))
    return out


def test_no_detections_on_frames_without_tags() -> None:
    p, o = PupilDetector(), OpenCVDetector()
    for gray, _, _ in _frames(6, 11, with_tag=False):
        assert p.detect(gray) == []
        assert o.detect(gray) == []
    blank = np.full((480, 640), 128, np.uint8)
    assert p.detect(blank) == [] and o.detect(blank) == []


def test_backends_agree_on_rendered_frames() -> None:
    p = make_detector(VisionConfig(backend="pupil"))
    o = make_detector(VisionConfig(backend="opencv"))
    for gray, truth, tid in _frames(8, 3):
        dp, do = p.detect(gray), o.detect(gray)
        assert [d.tag_id for d in dp] == [tid]
        assert [d.tag_id for d in do] == [tid]
        # with edge refinement both land on the true corners
        assert np.abs(dp[0].corners - truth).max() < 0.25
        assert np.abs(do[0].corners - truth).max() < 0.25


def test_edge_refinement_beats_raw_corners() -> None:
    raw = PupilDetector(corner_refine="none")
    e_raw, e_ref = [], []
    for gray, truth, _ in _frames(10, 5):
        d = raw.detect(gray)[0]
        r = refine_corners(gray, d)
        e_raw.append(np.mean(np.sum((d.corners - truth) ** 2, axis=1)))
        e_ref.append(np.mean(np.sum((r.corners - truth) ** 2, axis=1)))
        assert r.tag_id == d.tag_id and r.hamming == d.hamming
    assert np.sqrt(np.mean(e_ref)) < 0.5 * np.sqrt(np.mean(e_raw))
    assert np.sqrt(np.mean(e_ref)) < 0.05


def test_detection_fields_and_json() -> None:
    gray, truth, tid = _frames(1, 8)[0]
    d = make_detector(VisionConfig()).detect(gray)[0]
    assert isinstance(d, Detection) and d.family == "tag36h11"
    assert d.corners.shape == (4, 2) and d.center.shape == (2,)
    # centre = intersection of the diagonals = projection of the tag centre
    assert np.linalg.norm(d.center - truth.mean(axis=0)) < 2.0
    js = d.to_dict()
    assert js["id"] == tid and len(js["corners"]) == 4 and isinstance(js["decision_margin"], float)
    # colour input is converted
    assert [x.tag_id for x in make_detector(VisionConfig()).detect(
        cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))] == [tid]


def test_make_detector_rejects_unknown_backend() -> None:
    with pytest.raises(ConfigError):
        make_detector(VisionConfig(), backend="nope")
