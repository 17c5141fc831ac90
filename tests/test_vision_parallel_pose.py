"""Target pose solved in the detection workers (quadlog.vision.parallel PoseSpec /
FrameDetections, quadlog.replay.sources.DetectionPipeline poses=True).

The reference is the onboard estimator's own path run in this process: choose_target, then
estimate_pose(det, camera, size_of(id), ambiguity_ratio) on the detections; the workers must
give the very same floats (np.array_equal), and the compact worker -> parent payload must lose
nothing of the detections.
"""

from __future__ import annotations

import dataclasses
import math
import pickle
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, Config, VisionConfig
from quadlog.estimation.onboard import OnboardEstimator, choose_target, make_pose
from quadlog.replay.sources import DetectionPipeline
from quadlog.vision.detect import Detection, make_detector
from quadlog.vision.parallel import (
    DetectPool,
    FrameDetections,
    PoseSpec,
    _pack_frame,
    _unpack_frame,
)
from quadlog.vision.pose import TagPose, estimate_pose
from quadlog.vision.render import flat_tag_pose, render_tag_frame

CAM = CameraModel.from_config(CameraConfig())
VIS = VisionConfig(tag_sizes=((3, 0.2), (5, 0.3)))  # per-id sizes: the worker must use them


def _half(rng: np.random.Generator, tag_id: int | None, x_m: float, z_m: float, yaw: float,
          size_m: float) -> np.ndarray:
    """A frame with one tag (or none) seen straight down from z_m above it, x_m to the side."""
    p = flat_tag_pose([x_m, 0.0, 0.0] if tag_id is not None else [40.0, 0.0, 0.0], yaw)
    return render_tag_frame(CAM, np.eye(3), np.array([0.0, 0.0, -z_m]), p,
                            tag_id if tag_id is not None else 0, size_m, rng).gray


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    """640x480 frames: one tag, two tags (left half of one render + right half of another, at
    different ranges, so their decision margins differ), and no tag."""
    rng = np.random.default_rng(7)
    out = []
    for i in range(9):
        kind = i % 3
        if kind == 0:  # one tag, ids 3 / 5 / 7 (7 has the default size)
            tid = (3, 5, 7)[(i // 3) % 3]
            out.append(_half(rng, tid, rng.uniform(-0.05, 0.05), rng.uniform(0.9, 2.2),
                             rng.uniform(0, 6.3), VIS.size_of(tid)))
        elif kind == 1:  # two tags: id 3 near (left), id 5 far (right)
            a = _half(rng, 3, -0.3, rng.uniform(1.1, 1.3), rng.uniform(0, 6.3), 0.2)
            b = _half(rng, 5, 0.45, rng.uniform(2.3, 2.6), rng.uniform(0, 6.3), 0.3)
            out.append(np.ascontiguousarray(np.hstack([a[:, :320], b[:, 320:]])))
        else:
            out.append(_half(rng, None, 0.0, 1.5, 0.0, 0.2))
    return out


@pytest.fixture(scope="module")
def serial(frames: list[np.ndarray]) -> list[list[Detection]]:
    det = make_detector(VIS, camera=CAM)
    return [det.detect(f) for f in frames]


def _low_margin_id(serial: list[list[Detection]]) -> int:
    """The id of the two-tag frames' tag with the smaller decision margin."""
    return min(serial[1], key=lambda d: d.decision_margin).tag_id


@pytest.fixture(scope="module")
def pool_results(frames: list[np.ndarray], serial: list[list[Detection]]) -> dict[str, list]:
    """Every pool result the tests compare, from one two-worker pool per setting (start-up is
    the slow part)."""
    pngs = [cv2.imencode(".png", f)[1].tobytes() for f in frames]
    jpgs = [cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            for f in frames]
    out: dict[str, list] = {}
    with DetectPool(VIS, 2, max_in_flight=3, pose=PoseSpec(CAM, VIS), camera=CAM) as pool:
        out["any"] = list(pool.map(frames))
        out["png"] = list(pool.map(pngs))
        out["jpg"] = list(pool.map(jpgs))
    low = _low_margin_id(serial)
    with DetectPool(VIS, 2, pose=PoseSpec(CAM, VIS, target_id=low), camera=CAM) as pool:
        out["low"] = list(pool.map(frames))
    with DetectPool(VIS, 2, camera=CAM) as pool:
        out["plain"] = list(pool.map(frames))
    with DetectPool(VIS, 1, pose=PoseSpec(CAM, VIS), camera=CAM) as pool:
        out["local"] = list(pool.map(frames))
        out["local_jpg"] = list(pool.map(jpgs))
    return out


def _same_dets(a: list[Detection], b: list[Detection]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.family, x.tag_id, x.decision_margin, x.hamming) == (
            y.family, y.tag_id, y.decision_margin, y.hamming)
        assert np.array_equal(x.corners, y.corners) and np.array_equal(x.center, y.center)
        assert x.corners.dtype == y.corners.dtype == np.float64


def _same_pose(a: TagPose | None, b: TagPose | None) -> None:
    assert (a is None) == (b is None)
    if a is None:
        return
    assert np.array_equal(a.R_M_C, b.R_M_C) and np.array_equal(a.t_M_C, b.t_M_C)
    assert a.reproj_err_px == b.reproj_err_px
    assert a.alt_err_px == b.alt_err_px or (math.isinf(a.alt_err_px) and math.isinf(b.alt_err_px))
    assert (a.ambiguous, a.tag_size, a.tag_id) == (b.ambiguous, b.tag_size, b.tag_id)
    assert (a.R_M_C_alt is None) == (b.R_M_C_alt is None)
    if a.R_M_C_alt is not None:
        assert np.array_equal(a.R_M_C_alt, b.R_M_C_alt)
        assert np.array_equal(a.t_M_C_alt, b.t_M_C_alt)


def _reference(dets: list[Detection], target_id: int) -> tuple[Detection | None, TagPose | None]:
    """The estimator's path, here: choose_target then estimate_pose with [vision] settings."""
    det = choose_target(dets, target_id)
    if det is None:
        return None, None
    return det, estimate_pose(det, CAM, VIS.size_of(det.tag_id),
                              ambiguity_ratio=VIS.ambiguity_ratio)


def test_fixture_frames_are_what_the_tests_need(serial: list[list[Detection]]) -> None:
    assert [len(d) for d in serial] == [1, 2, 0] * 3
    for dets in serial[1::3]:  # two tags of different ids and margins
        assert sorted(d.tag_id for d in dets) == [3, 5]
        assert dets[0].decision_margin != dets[1].decision_margin


@pytest.mark.parametrize("key", ["any", "png", "local"])
def test_worker_pose_is_the_main_process_pose(key: str, pool_results: dict,
                                              serial: list[list[Detection]]) -> None:
    for fd, ref in zip(pool_results[key], serial, strict=True):
        assert isinstance(fd, FrameDetections)
        _same_dets(fd, ref)  # raw and PNG frames: the serial detector's answer, bit for bit
        det, tp = _reference(fd, -1)
        assert fd.target is det and fd.pose_solved == (det is not None)
        _same_pose(fd.pose, tp)
        if det is None:
            assert fd.target_index == -1 and fd.pose is None
        else:  # the largest decision margin wins; the pose is that tag's, at its own size
            assert det.decision_margin == max(d.decision_margin for d in fd)
            assert fd.pose.tag_id == det.tag_id and fd.pose.tag_size == VIS.size_of(det.tag_id)
            assert fd.pose.reproj_err_px < 1.0


def test_target_id_selection(pool_results: dict, serial: list[list[Detection]]) -> None:
    low = _low_margin_id(serial)
    n = 0
    for fd in pool_results["low"]:
        det, tp = _reference(fd, low)
        assert fd.target is det
        _same_pose(fd.pose, tp)
        if det is not None:
            n += 1
            assert det.tag_id == low and fd.pose.tag_size == VIS.size_of(low)
        else:
            assert all(d.tag_id != low for d in fd) and fd.pose is None
    assert n == 4  # the three two-tag frames and the one-tag frame of that id
    # on the two-tag frames the target is then not the largest margin
    assert all(fd.target.decision_margin < max(d.decision_margin for d in fd)
               for fd in pool_results["low"] if len(fd) == 2)


def test_jpeg_bytes_pool_equals_in_process_and_main(pool_results: dict) -> None:
    for fd, loc in zip(pool_results["jpg"], pool_results["local_jpg"], strict=True):
        _same_dets(fd, loc)
        _same_pose(fd.pose, loc.pose)
        assert fd.target_index == loc.target_index
        _same_pose(fd.pose, _reference(fd, -1)[1])
    assert sum(fd.pose is not None for fd in pool_results["jpg"]) == 6


def test_default_map_unchanged(pool_results: dict, serial: list[list[Detection]]) -> None:
    for dets, ref in zip(pool_results["plain"], serial, strict=True):
        assert type(dets) is list
        _same_dets(dets, ref)
        for d in dets:  # the rebuilt arrays are ordinary writable ones
            assert d.corners.shape == (4, 2) and d.center.shape == (2,)
            assert d.corners.flags.writeable


def test_payload_round_trip_loses_nothing() -> None:
    c = np.array([[1.25, 2.5], [3.0, 4.0], [5.0, 6.0], [7.0, 8.125]]) + 1e-13
    dets = [Detection("tag36h11", 586, c, c.mean(0), 37.25, 2),
            Detection("tag25h9", 0, c[::-1].copy(), c[0].copy(), None, None),  # OpenCV backend
            Detection("tag36h11", 1, -c, -c[1], 0.0, 0)]
    back = _unpack_frame(_pack_frame(dets, None))
    assert type(back) is list
    _same_dets(back, dets)
    assert back[1].decision_margin is None and back[1].hamming is None
    assert _unpack_frame(_pack_frame([], None)) == []
    # a pose with and without the second IPPE solution, and a frame without a solution
    tp = TagPose(9, np.arange(9.0).reshape(3, 3) / 7, np.array([0.1, -0.2, 1.5]), 0.03, 0.9,
                 False, 0.2, np.eye(3) * 0.5, np.array([1e-17, 2.0, 3.0]))
    for pose in (tp, dataclasses.replace(tp, alt_err_px=math.inf, R_M_C_alt=None,
                                         t_M_C_alt=None, ambiguous=True), None):
        fd = _unpack_frame(_pack_frame(dets, lambda d, p=pose: (2, p)))
        assert isinstance(fd, FrameDetections) and fd.target_index == 2
        _same_dets(fd, dets)
        _same_pose(fd.pose, pose)
        assert fd.pose_solved
    none = _unpack_frame(_pack_frame([], lambda d: (-1, None)))
    assert isinstance(none, FrameDetections) and none.target is None and not none.pose_solved


def test_pose_spec_solver_is_the_estimators_rule() -> None:
    c = np.array([[300.0, 260.0], [340.0, 260.0], [340.0, 220.0], [300.0, 220.0]])
    dets = [Detection("tag36h11", 3, c, c.mean(0), 10.0, 0),
            Detection("tag36h11", 5, c + 50, c.mean(0) + 50, 30.0, 0),
            Detection("tag36h11", 3, c - 50, c.mean(0) - 50, 30.0, 0)]  # tie: first one wins
    idx, tp = PoseSpec(CAM, VIS).solver()(dets)
    assert idx == 1
    _same_pose(tp, make_pose(estimate_pose, CAM, VIS)(dets[1]))
    assert PoseSpec(CAM, VIS, target_id=3).solver()(dets)[0] == 2
    assert PoseSpec(CAM, dataclasses.replace(VIS, target_id=3)).target == 3
    assert PoseSpec(CAM, VIS, target_id=4).solver()(dets) == (-1, None)
    back = pickle.loads(pickle.dumps(FrameDetections(dets, 1, tp)))
    assert isinstance(back, FrameDetections) and back.target_index == 1
    _same_dets(back, dets)
    _same_pose(back.pose, tp)


def _frames(grays: list[np.ndarray]) -> list[SimpleNamespace]:
    return [SimpleNamespace(stamp_ns=1_000_000 * (i + 1), gray=g) for i, g in enumerate(grays)]


@pytest.mark.parametrize("workers", [2, 1])
def test_pipeline_pose_callable_feeds_the_estimator(frames: list[np.ndarray],
                                                    workers: int) -> None:
    """DetectionPipeline(poses=True) + pose_callable() in OnboardEstimator gives the fixes that
    make_pose(estimate_pose) gives, and never solves a pose in this process."""
    cfg = dataclasses.replace(Config(), vision=VIS)
    pipe = DetectionPipeline(iter(_frames(frames)), VIS, CAM, workers=workers, window=4,
                             poses=True)
    if workers > 1:
        pipe.prefetch(lambda: iter(_frames(frames)))
    est = OnboardEstimator.from_config(cfg, lambda ns: None, pose=pipe.pose_callable())
    ref = OnboardEstimator.from_config(cfg, lambda ns: None,
                                       pose=make_pose(estimate_pose, CAM, VIS))
    n = 0
    last = None
    for ns, dets in pipe:
        assert isinstance(dets, FrameDetections)
        last = dets if dets.target is not None else last
        a, b = est.add_frame(ns, dets), ref.add_frame(ns, dets)
        assert a.n_tags == b.n_tags == len(dets)
        assert (a.t_M_C is None) == (b.t_M_C is None)
        if a.t_M_C is not None:
            n += 1
            assert np.array_equal(a.t_M_C, b.t_M_C) and np.array_equal(a.R_M_C, b.R_M_C)
    assert n == 6 and pipe.worker_poses == 6 and pipe.local_poses == 0
    # a detection the workers did not choose (here: a copy) is solved here, same answer
    fn = pipe.pose_callable()
    assert fn(last.target) is last.pose and pipe.worker_poses == 7
    copy = dataclasses.replace(last.target)
    _same_pose(fn(copy), last.pose)
    assert pipe.local_poses == 1


def test_pose_callable_falls_back(serial: list[list[Detection]]) -> None:
    pipe = DetectionPipeline(iter(()), VIS, CAM, workers=1)  # poses off: nothing recorded
    fn = pipe.pose_callable()
    det = serial[0][0]
    _same_pose(fn(det), _reference([det], -1)[1])
    calls = []
    fn2 = pipe.pose_callable(lambda d: calls.append(d) or "fallback")
    assert fn2(det) == "fallback" and calls == [det]
    assert pipe.local_poses == 2 and pipe.worker_poses == 0
