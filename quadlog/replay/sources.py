"""State sources for the replay: where s and e_v come from at each controller step.

Four sources (issue 6 item 1), all answering ``at(t_ns, dt_s)`` in increasing time:

- ``logged``: the onboard estimate /estimator/relative_state, zero-order hold (the newest
  sample with stamp <= t, LOG_FORMAT.md "Time"); this is what the onboard controller used.
- ``mocap``: OptiTrack truth, s = p_vehicle - p_target (target interpolated to the vehicle's
  stamps), e_v from a centred filtered derivative of s (post-flight, so non-causal), then ZOH.
- ``detections``: the logged tag poses /vision/tag_pose (camera optical frame) turned into s by
  eq. (6) with the IMU attitude slerped to the tag's stamp, filtered by the Kalman filter of
  Remark 1 (predicted to each step, updated at the tag stamps).
- ``vision``: detection + pose rerun on the log's images (in worker processes, overlapped with
  the control loop: a bounded window of frames is in flight, so memory does not grow with the
  log), then as ``detections``.

A source returns ``None`` until it has a first estimate; the replay skips those steps.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.geometry.so3 import slerp_so3

SOURCES = ("vision", "detections", "logged", "mocap")


@dataclass
class StateAt:
    """The state estimate handed to the controller at one step."""

    s: np.ndarray  # (3,) relative position [m], world (z down)
    e_v: np.ndarray  # (3,) relative velocity [m/s], world
    age_s: float  # time since the newest measurement behind the estimate [s]
    stale: bool  # the estimate is older than the staleness limit
    n_tags: int = -1  # detections in the newest frame (vision modes), -1 otherwise


def sorted_stream(stamp_ns: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Stable sort by stamp (logs may hold out-of-order stamps); returns (stamp, *arrays, n_ooo)
    where n_ooo counts samples whose stamp was below their predecessor's."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    n_ooo = int(np.sum(np.diff(stamp_ns) < 0)) if stamp_ns.size > 1 else 0
    order = np.argsort(stamp_ns, kind="stable")
    return (stamp_ns[order], *(np.asarray(a)[order] for a in arrays), n_ooo)


def zoh_index(stamp_ns: np.ndarray, t_ns: int | np.ndarray) -> np.ndarray | int:
    """Index of the newest sample with stamp <= t (-1 when none): LOG_FORMAT.md "Time"."""
    return np.searchsorted(stamp_ns, t_ns, side="right") - 1


def rotation_at(stamp_ns: np.ndarray, R: np.ndarray, t_ns: int) -> np.ndarray:
    """Attitude at ``t_ns`` by slerp between the bracketing samples (clamped at the ends)."""
    i = int(np.searchsorted(stamp_ns, t_ns, side="right"))
    if i <= 0:
        return R[0]
    if i >= stamp_ns.size:
        return R[-1]
    t0, t1 = int(stamp_ns[i - 1]), int(stamp_ns[i])
    if t1 == t0:
        return R[i]
    return slerp_so3(R[i - 1], R[i], (t_ns - t0) / (t1 - t0))


class ZohSource:
    """s, e_v sampled at their own stamps and held (logged and mocap sources)."""

    def __init__(self, name: str, stamp_ns: np.ndarray, s: np.ndarray, e_v: np.ndarray,
                 stale_after_s: float) -> None:
        self.name = name
        self.stamp_ns, self.s, self.e_v, self.out_of_order = sorted_stream(stamp_ns, s, e_v)
        self.stale_after_s = stale_after_s
        self.frame_stamps_ns: list[int] = []
        self.frame_n_tags: list[int] = []
        self.warnings: list[str] = []

    def at(self, t_ns: int, dt_s: float) -> StateAt | None:
        i = int(zoh_index(self.stamp_ns, t_ns))
        if i < 0:
            return None
        age = (t_ns - int(self.stamp_ns[i])) * 1e-9
        return StateAt(self.s[i], self.e_v[i], age, age > self.stale_after_s)

    def close(self) -> None:
        pass


def mocap_relative(vehicle_ns: np.ndarray, p_vehicle: np.ndarray, target_ns: np.ndarray,
                   p_target: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """(stamps, s, e_v) from mocap poses: s = p_v - p_t with p_t linearly interpolated to the
    vehicle's stamps, e_v = ds/dt by a centred local-linear fit over ``window_s``."""
    from quadlog.metrics.observer import filtered_derivative

    vehicle_ns, p_vehicle, _ = sorted_stream(vehicle_ns, p_vehicle)
    target_ns, p_target, _ = sorted_stream(target_ns, p_target)
    base = int(vehicle_ns[0])
    tv = (vehicle_ns - base) * 1e-9
    tt = (target_ns - base) * 1e-9
    pt = np.stack([np.interp(tv, tt, p_target[:, i]) for i in range(3)], axis=1)
    s = p_vehicle - pt
    e_v = filtered_derivative(tv, s, window_s)
    return vehicle_ns, s, e_v


# ---------------------------------------------------------------------------------------------
# Kalman-filtered sources (detections, vision)


@dataclass
class Measurement:
    """One camera-derived observation, in time order."""

    stamp_ns: int
    s: np.ndarray | None  # eq. (6) relative position [m], or None (frame without the target)
    n_tags: int = 0
    e_v: np.ndarray | None = None  # optical-flow relative velocity [m/s] (fused if enabled)


class KalmanSource:
    """Remark 1's constant-velocity Kalman filter driven by a time-ordered measurement stream.

    At each step the measurements with stamp <= t are applied in order (the filter predicted to
    each measurement's stamp, then updated), then the filter is predicted to t. Times handed to
    the filter are seconds since ``base_ns``.
    """

    def __init__(self, name: str, measurements: Iterator[Measurement], kalman_cfg: Any,
                 base_ns: int, fuse_velocity: bool = True,
                 closer: Callable[[], None] | None = None) -> None:
        from quadlog.estimation.kalman import RelativeKalman

        self.name = name
        self._it = iter(measurements)
        self._next: Measurement | None = None
        self._kf = RelativeKalman(kalman_cfg)
        self._base = base_ns
        self._kf_ns: int | None = None  # time the filter state refers to
        self._last_fix_ns: int | None = None
        self._last_n_tags = 0
        self._fuse_v = fuse_velocity
        self._closer = closer
        self._stale_after_s = float(getattr(kalman_cfg, "stale_after_s", 0.25))
        self.out_of_order = 0
        self.frame_stamps_ns: list[int] = []
        self.frame_n_tags: list[int] = []
        self.warnings: list[str] = []

    def _t(self, ns: int) -> float:
        return (ns - self._base) * 1e-9

    def _pull(self) -> Measurement | None:
        if self._next is None:
            self._next = next(self._it, None)
        return self._next

    def _predict_to(self, ns: int) -> None:
        if self._kf_ns is not None and ns > self._kf_ns:
            self._kf.predict((ns - self._kf_ns) * 1e-9)
        if self._kf_ns is None or ns > self._kf_ns:
            self._kf_ns = ns

    def _apply(self, m: Measurement) -> None:
        if m.n_tags >= 0:
            self.frame_stamps_ns.append(m.stamp_ns)
            self.frame_n_tags.append(m.n_tags)
            self._last_n_tags = m.n_tags
        if m.s is None and m.e_v is None:
            return
        if self._kf_ns is not None and m.stamp_ns < self._kf_ns:
            self.out_of_order += 1  # the filter cannot go back in time
            return
        if self._kf_ns is None and m.s is None:
            return  # no position fix yet: nothing to initialise from
        self._predict_to(m.stamp_ns)
        t = self._t(m.stamp_ns)
        if m.s is not None and np.all(np.isfinite(m.s)):
            self._kf.update_position(np.asarray(m.s, dtype=float), t)
            self._last_fix_ns = m.stamp_ns
        if self._fuse_v and m.e_v is not None and np.all(np.isfinite(m.e_v)):
            self._kf.update_velocity(np.asarray(m.e_v, dtype=float), t)

    def at(self, t_ns: int, dt_s: float) -> StateAt | None:
        while (m := self._pull()) is not None and m.stamp_ns <= t_ns:
            self._next = None
            self._apply(m)
        if self._last_fix_ns is None:
            return None
        self._predict_to(t_ns)
        s, e_v = self._kf.x
        age = (t_ns - self._last_fix_ns) * 1e-9
        stale = bool(self._kf.stale(self._t(t_ns))) if hasattr(self._kf, "stale") else (
            age > self._stale_after_s)
        return StateAt(np.array(s, dtype=float).reshape(3), np.array(e_v, dtype=float).reshape(3),
                       age, stale, self._last_n_tags)

    def close(self) -> None:
        if self._closer is not None:
            self._closer()
            self._closer = None


def merge_by_stamp(*streams: Iterator[Measurement]) -> Iterator[Measurement]:
    """Merge time-ordered measurement iterators (lazily) into one time-ordered stream."""
    import heapq

    return heapq.merge(*streams, key=lambda m: m.stamp_ns)


def velocity_measurements(stamp_ns: np.ndarray, v: np.ndarray) -> Iterator[Measurement]:
    """Optical-flow e_v samples as measurements (n_tags = -1: not a frame)."""
    stamp_ns, v, _ = sorted_stream(stamp_ns, v)
    for t, vi in zip(stamp_ns, v, strict=True):
        yield Measurement(int(t), None, -1, vi)


def tag_pose_measurements(stamp_ns: np.ndarray, t_M_C: np.ndarray, imu_ns: np.ndarray,
                          imu_R: np.ndarray, R_C_B: np.ndarray, t_C_B: np.ndarray
                          ) -> Iterator[Measurement]:
    """Logged tag poses -> eq. (6) s = -R (R_C^B t_M^C + t_C^B), R slerped to the tag stamp."""
    stamp_ns, t_M_C, _ = sorted_stream(stamp_ns, t_M_C)
    for t, tm in zip(stamp_ns, t_M_C, strict=True):
        R = rotation_at(imu_ns, imu_R, int(t))
        s = -R @ (R_C_B @ tm + t_C_B)
        yield Measurement(int(t), s, 1)


# ---------------------------------------------------------------------------------------------
# vision: detection in worker processes, overlapped with the control loop


def poses_of(dets: list[Any], camera: Any, vision_cfg: Any) -> list[tuple[int, float, np.ndarray]]:
    """(tag_id, decision_margin, t_M_C) of each detection whose pose IPPE can solve."""
    from quadlog.vision import estimate_pose

    out = []
    for d in dets:
        pose = estimate_pose(d, camera, vision_cfg.size_of(d.tag_id),
                             ambiguity_ratio=vision_cfg.ambiguity_ratio)
        if pose is None:
            continue
        margin = d.decision_margin if d.decision_margin is not None else 0.0
        out.append((int(d.tag_id), float(margin), np.asarray(pose.t_M_C, dtype=float)))
    return out


def choose_target(dets: list[tuple[int, float, np.ndarray]], target_id: int
                  ) -> np.ndarray | None:
    """The target tag's t_M^C: tag ``target_id`` (any when -1) with the best decision margin."""
    cand = [d for d in dets if target_id < 0 or d[0] == target_id]
    if not cand:
        return None
    return max(cand, key=lambda d: d[1])[2]


class DetectionPipeline:
    """Frames -> (stamp_ns, [(tag_id, margin, t_M_C)]) in frame order.

    Detection runs in :class:`quadlog.vision.parallel.DetectPool` worker processes, a bounded
    number of frames ahead of the consumer: while the control loop integrates up to a frame's
    stamp, the next frames are being detected. Frames are pulled lazily from the log, so only
    the in-flight ones are in memory. ``workers``: 0 = cfg.vision.workers or one per core,
    1 = in-process.
    """

    def __init__(self, frames: Iterator[Any], vision_cfg: Any, camera: Any,
                 workers: int = 0, window: int = 16) -> None:
        self.frames = frames
        self.window = window
        self.vision_cfg = vision_cfg
        self.camera = camera
        self.workers = workers
        self._pool: Any = None
        self.warnings: list[str] = []
        self.lost_frames = 0

    def __iter__(self) -> Iterator[tuple[int, list[tuple[int, float, np.ndarray]]]]:
        from concurrent.futures.process import BrokenProcessPool

        from quadlog.vision.parallel import DetectPool

        frames = iter(self.frames)
        stamps: collections.deque[int] = collections.deque()

        def grays() -> Iterator[np.ndarray]:
            for fr in frames:
                stamps.append(int(fr.stamp_ns))
                yield fr.gray

        # a deep window: the pool's helper threads share the GIL with the control loop, so
        # frames reach the workers in bursts; queued frames keep the workers busy meanwhile
        # (JPEG bytes are small; raw frames take one shared-memory slot each)
        self._pool = DetectPool(self.vision_cfg, self.workers, max_in_flight=self.window)
        try:
            try:
                for dets in self._pool.map(grays()):
                    yield stamps.popleft(), poses_of(dets, self.camera, self.vision_cfg)
            except BrokenProcessPool:
                # a worker died (killed, out of memory, or the platform cannot start workers):
                # the frames in flight are lost; detect the rest in this process
                self.warnings.append(
                    f"detection worker pool failed: {len(stamps)} frames in flight lost, the "
                    "remaining frames detected in-process")
                self.lost_frames += len(stamps)
                stamps.clear()
                self.close()
                self._pool = DetectPool(self.vision_cfg, 1)
                for dets in self._pool.map(grays()):
                    yield stamps.popleft(), poses_of(dets, self.camera, self.vision_cfg)
        finally:
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None


def vision_measurements(pipeline: DetectionPipeline, target_id: int, imu_ns: np.ndarray,
                        imu_R: np.ndarray, R_C_B: np.ndarray, t_C_B: np.ndarray
                        ) -> Iterator[Measurement]:
    """Per frame: the target's eq. (6) relative position (None without a detection)."""
    for stamp, dets in pipeline:
        tm = choose_target(dets, target_id)
        s = None
        if tm is not None:
            R = rotation_at(imu_ns, imu_R, stamp)
            s = -R @ (R_C_B @ tm + t_C_B)
        yield Measurement(stamp, s, len(dets))


