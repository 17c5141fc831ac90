"""State sources for the replay: where s and e_v come from at each controller step.

Four sources, all answering ``at(t_ns, dt_s)`` in increasing time:

- ``logged``: the onboard estimate /estimator/relative_state, zero-order hold (the newest
  sample with stamp <= t, LOG_FORMAT.md "Time"); this is what the onboard controller used.
- ``mocap``: OptiTrack truth, s = p_vehicle - p_target (target interpolated to the vehicle's
  stamps), e_v from a centred filtered derivative of s (post-flight, so non-causal), then ZOH.
- ``detections``: the logged tag poses /vision/tag_pose (camera optical frame) through the
  onboard estimator pipeline (quadlog.estimation.onboard: eq. (6) with the IMU attitude of the
  newest sample at the tag's stamp, Kalman of Remark 1, IMU-aided per ``[kalman] imu_aided``,
  optical flow), the same code and event order as the simulator's onboard estimator.
- ``vision``: detection rerun on the log's images (in worker processes, overlapped with the
  control loop: a bounded window of frames is in flight, so memory does not grow with the
  log), then target choice, pose and the rest of the same onboard pipeline.

A source returns ``None`` until it has a first estimate; the replay skips those steps.
"""

from __future__ import annotations

import collections
import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

SOURCES = ("vision", "detections", "logged", "mocap")
#: the Kalman filter's health, as trace columns of the sources that run it (OnboardSource)
HEALTH_COLUMNS = ("kf_innov_x", "kf_innov_y", "kf_innov_z", "kf_nis", "kf_P_pos", "kf_P_vel")


@dataclass
class StateAt:
    """The state estimate handed to the controller at one step."""

    s: np.ndarray | list[float]  # (3,) relative position [m], world (z down)
    e_v: np.ndarray | list[float]  # (3,) relative velocity [m/s], world
    age_s: float  # time since the newest measurement behind the estimate [s]
    stale: bool  # the estimate is older than the staleness limit
    n_tags: int = -1  # detections in the newest frame (vision modes), -1 otherwise


def sorted_stream(stamp_ns: np.ndarray, *arrays: np.ndarray) -> tuple[Any, ...]:
    """Stable sort by stamp (logs may hold out-of-order stamps); returns (stamp, *arrays, n_ooo)
    where n_ooo counts samples whose stamp was below their predecessor's."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    n_ooo = int(np.sum(np.diff(stamp_ns) < 0)) if stamp_ns.size > 1 else 0
    if n_ooo == 0:  # already in order (the reader sorts streams): no copies
        return (stamp_ns, *(np.asarray(a) for a in arrays), 0)
    order = np.argsort(stamp_ns, kind="stable")
    return (stamp_ns[order], *(np.asarray(a)[order] for a in arrays), n_ooo)


def median_interval_s(stamp_ns: np.ndarray) -> float:
    """Median positive interval of a stamp series [s]; 0 for fewer than two distinct stamps."""
    d = np.diff(np.asarray(stamp_ns, dtype=np.int64))
    d = d[d > 0]
    # np.median of an int64 array is a float64 array scalar; its .item() is a plain float
    # (float() of it trips numpy >= 2.4's stubs, which type the median of ints as timedelta64)
    return np.median(d.astype(np.float64)).item() * 1e-9 if d.size else 0.0


def zoh_index(stamp_ns: np.ndarray, t_ns: int | np.ndarray) -> np.ndarray | int:
    """Index of the newest sample with stamp <= t (-1 when none): LOG_FORMAT.md "Time"."""
    return np.searchsorted(stamp_ns, t_ns, side="right") - 1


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
                   p_target: np.ndarray, window_s: float,
                   dropped: collections.Counter | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, s, e_v) from mocap poses: s = p_v - p_t with p_t linearly interpolated to the
    vehicle's stamps, e_v = ds/dt by a centred local-linear fit over ``window_s``, widened to
    2.5 median sample intervals for poses logged at a low rate (a window holding fewer than two
    samples gives no derivative: a 10 Hz pose had none with the 50 ms window). A target
    given as one sample (a fixed pad) is held.

    A sample with a non-finite position (NaN/Inf: a lost marker) is dropped on its own, never
    interpolated or differentiated through (the running sums of the fit would carry an Inf to
    every later window: six Inf samples wiped out the rest of a flight). The derivative restarts
    after each dropped vehicle sample: the fit's windows never span one. ``dropped`` counts them
    (``mocap_vehicle_nonfinite``, ``mocap_target_nonfinite``)."""
    from quadlog.metrics.observer import filtered_derivative

    vehicle_ns, p_vehicle, _ = sorted_stream(vehicle_ns, p_vehicle)
    target_ns, p_target, _ = sorted_stream(target_ns, p_target)
    p_vehicle = np.asarray(p_vehicle, dtype=float)
    p_target = np.asarray(p_target, dtype=float)
    okv = np.isfinite(p_vehicle).all(axis=1)
    okt = np.isfinite(p_target).all(axis=1)
    if dropped is not None:
        dropped["mocap_vehicle_nonfinite"] += int((~okv).sum())
        dropped["mocap_target_nonfinite"] += int((~okt).sum())
    # segment number of each kept vehicle sample: it grows after every dropped one
    seg = np.cumsum(~okv)[okv]
    vehicle_ns, p_vehicle = vehicle_ns[okv], p_vehicle[okv]
    target_ns, p_target = target_ns[okt], p_target[okt]
    if vehicle_ns.size == 0 or target_ns.size == 0:
        z = np.zeros((0, 3))
        return np.zeros(0, dtype=np.int64), z, z.copy()
    window_s = max(window_s, 2.5 * median_interval_s(vehicle_ns))
    base = int(vehicle_ns[0])
    tv = (vehicle_ns - base) * 1e-9
    tt = (target_ns - base) * 1e-9
    pt = np.stack([np.interp(tv, tt, p_target[:, i]) for i in range(3)], axis=1)
    s = p_vehicle - pt
    if seg.size and seg[0] == seg[-1]:
        e_v = filtered_derivative(tv, s, window_s)
    else:
        e_v = np.empty_like(s)
        cuts = np.flatnonzero(np.diff(seg)) + 1
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, seg.size], strict=True):
            e_v[a:b] = filtered_derivative(tv[a:b], s[a:b], window_s)
    return vehicle_ns, s, e_v


# ---------------------------------------------------------------------------------------------
# the onboard estimator's sources (detections, vision)


class OnboardSource:
    """The onboard estimator pipeline (:class:`quadlog.estimation.onboard.OnboardEstimator`,
    the one the simulator flies) fed from the log.

    ``frames`` yields ``(stamp_ns, detections)`` (vision: detections on the logged images) or
    ``(stamp_ns, t_M_C)`` (detections: the logged /vision/tag_pose), in log order; ``flow`` is
    the logged /vision/relative_velocity ``(stamp_ns (N,), e_v (N, 3))``. At each step t the
    frames and flow samples with stamp <= t are handed to the estimator, which applies them in
    its documented event order and predicts to t (IMU rules of quadlog.estimation.onboard).
    """

    def __init__(self, name: str, estimator: Any, frames: Iterator[tuple[int, Any]],
                 flow: tuple[np.ndarray, np.ndarray] | None = None, *, tag_poses: bool = False,
                 closer: Callable[[], None] | None = None) -> None:
        self.name = name
        self.est = estimator
        self._frames = iter(frames)
        self._next: tuple[int, Any] | None = None
        self._tag_poses = tag_poses
        if flow is not None:
            f_ns, f_v, _ = sorted_stream(flow[0], flow[1])
            self._flow_ns = f_ns.tolist()
            self._flow_v = f_v
        else:
            self._flow_ns, self._flow_v = [], np.zeros((0, 3))
        self._fi = 0
        self._closer = closer
        self._stale_after_s = float(getattr(estimator.cfg, "stale_after_s", 0.25))
        self._last_n_tags = 0 if not tag_poses else -1
        #: the vision source's DetectionPipeline (its skipped frames are counted after the loop)
        self.pipeline: Any = None
        self.frame_stamps_ns: list[int] = []
        self.frame_n_tags: list[int] = []
        self.warnings: list[str] = []
        # the filter's health at each answered step, until the trace sink takes it
        # (:meth:`health_columns`): stamp, innovation (3), NIS, tr P_ss, tr P_vv
        self._h_ns: list[int] = []
        self._h_val: list[tuple[float, float, float, float, float, float]] = []
        self._n_pos = 0

    @property
    def out_of_order(self) -> int:
        return int(self.est.out_of_order)

    def _health(self, t_ns: int) -> None:
        kf = self.est.kalman
        nan = math.nan
        if kf.n_position_updates != self._n_pos and kf.innovation is not None:
            self._n_pos = kf.n_position_updates
            ix, iy, iz = kf.innovation
            nis = kf.nis if kf.nis is not None else nan
        else:
            ix = iy = iz = nis = nan
        pp, pv = kf.cov_traces()
        self._h_ns.append(t_ns)
        self._h_val.append((ix, iy, iz, nis, pp, pv))

    def health_columns(self, stamp_ns: np.ndarray) -> dict[str, np.ndarray]:
        """The filter-health trace columns (HEALTH_COLUMNS) of the rows with these stamps, and
        what was kept for them released: ``kf_innov_*`` [m] and ``kf_nis`` on the step where a
        position update was applied (the newest, if several; NaN on the others), ``kf_P_pos``
        [m^2] and ``kf_P_vel`` [m^2/s^2] the traces of the position and velocity covariance at
        every step (quadlog.estimation.kalman)."""
        ns = np.asarray(stamp_ns, dtype=np.int64)
        out = {k: np.full(len(ns), np.nan) for k in HEALTH_COLUMNS}
        if not self._h_ns or not len(ns):
            return out
        have = np.asarray(self._h_ns, dtype=np.int64)
        vals = np.asarray(self._h_val, dtype=float).reshape(-1, 6)
        i = np.searchsorted(have, ns)
        ok = (i < len(have)) & (have[np.minimum(i, len(have) - 1)] == ns)
        for j, k in enumerate(HEALTH_COLUMNS):
            out[k][ok] = vals[i[ok], j]
        keep = int(np.searchsorted(have, int(ns.max()), side="right"))
        del self._h_ns[:keep], self._h_val[:keep]
        return out

    def _feed(self, t_ns: int) -> None:
        while True:
            if self._next is None:
                self._next = next(self._frames, None)
                if self._next is None:
                    break
            ns, payload = self._next
            if ns > t_ns:
                break
            self._next = None
            if self._tag_poses:
                self.est.add_tag_pose(ns, payload)
            else:
                self.est.add_frame(ns, payload)
                self.frame_stamps_ns.append(int(ns))
                self.frame_n_tags.append(len(payload))
                self._last_n_tags = len(payload)
        fl = self._flow_ns
        while self._fi < len(fl) and fl[self._fi] <= t_ns:
            self.est.add_flow(fl[self._fi], self._flow_v[self._fi])
            self._fi += 1

    def at(self, t_ns: int, dt_s: float) -> StateAt | None:
        t_ns = int(t_ns)
        self._feed(t_ns)
        x = self.est.estimate_list(t_ns)
        if x is None:
            return None
        self._health(t_ns)
        age = self.est.age_s(t_ns)
        return StateAt(x[:3], x[3:], age, age > self._stale_after_s, self._last_n_tags)

    def close(self) -> None:
        if self._closer is not None:
            self._closer()
            self._closer = None


def tag_pose_frames(stamp_ns: np.ndarray, t_M_C: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
    """Logged tag poses (camera optical frame) as ``(stamp_ns, t_M_C)`` in stamp order."""
    stamp_ns, t_M_C, _ = sorted_stream(stamp_ns, t_M_C)
    for t, tm in zip(stamp_ns.tolist(), t_M_C, strict=True):
        yield int(t), tm


# ---------------------------------------------------------------------------------------------
# vision: detection in worker processes, overlapped with the control loop


class DetectionPipeline:
    """Frames -> (stamp_ns, list[Detection]) in frame order.

    Detection runs in :class:`quadlog.vision.parallel.DetectPool` worker processes, a bounded
    number of frames ahead of the consumer: while the control loop integrates up to a frame's
    stamp, the next frames are being detected. Frames are pulled lazily from the log, so only
    the in-flight ones are in memory. ``workers``: 0 = cfg.vision.workers or one per core,
    1 = in-process. The detector is ``make_detector(cfg.vision, camera=camera)``, the settings
    the simulator's onboard detector uses (the corner refinement sees the lens model).

    ``poses=True``: the workers also solve the pose of the detection the onboard estimator
    chooses (``DetectPool(pose=PoseSpec(camera, vision_cfg))``: the estimator's choose_target
    and make_pose(estimate_pose), so the numbers are bit-identical to solving it here), and
    :meth:`pose_callable` hands them to the estimator: the replay's main process, which runs
    the control loop, then spends almost nothing per frame. The yielded detections are then
    :class:`quadlog.vision.parallel.FrameDetections` (a list of Detection with ``target`` and
    ``pose``).
    """

    #: frames handed out whose worker poses :meth:`pose_callable` still finds (the estimator
    #: asks for a frame's pose as soon as it gets the frame)
    RECENT = 8

    def __init__(self, frames: Iterator[Any], vision_cfg: Any, camera: Any,
                 workers: int = 0, window: int = 16, *, poses: bool = False) -> None:
        self.frames = frames
        self.window = window
        self.vision_cfg = vision_cfg
        self.camera = camera
        self.workers = workers
        self.poses = bool(poses)
        self._pool: Any = None
        self._head: collections.deque[Any] = collections.deque()
        self._recent: collections.deque[Any] = collections.deque(maxlen=self.RECENT)
        self.warnings: list[str] = []
        self.lost_frames = 0
        #: frames skipped because they could not be used, by reason (empty, undecodable,
        #: corrupt JPEG data)
        self.bad_frames: collections.Counter[str] = collections.Counter()
        #: poses handed to the estimator from the workers / solved here (fallback)
        self.worker_poses = 0
        self.local_poses = 0

    def _new_pool(self, workers: int, **kw: Any) -> Any:
        from quadlog.vision.parallel import DetectPool, PoseSpec

        spec = PoseSpec(self.camera, self.vision_cfg) if self.poses else None
        pool = DetectPool(self.vision_cfg, workers, camera=self.camera, pose=spec, **kw)
        pool.skip_bad = True  # a bad frame is skipped and counted, the replay goes on
        return pool

    def pose_callable(self, fallback: Callable[[Any], Any] | None = None
                      ) -> Callable[[Any], Any]:
        """``pose(det) -> TagPose | None`` for :class:`OnboardEstimator` (its ``pose=``).

        Returns the worker's pose when ``det`` is (the very object) the target the worker chose
        in one of the last :attr:`RECENT` frames this pipeline yielded; otherwise (``poses``
        off, another target rule, a consumer that buffers frames) ``fallback(det)``, by default
        ``make_pose(estimate_pose, camera, vision_cfg)``: the same answer, solved here.
        """
        if fallback is None:
            from quadlog.estimation.onboard import make_pose
            from quadlog.vision.pose import estimate_pose

            fallback = make_pose(estimate_pose, self.camera, self.vision_cfg)
        recent = self._recent

        def pose(det: Any) -> Any:
            for fd in reversed(recent):
                i = fd.target_index
                if i >= 0 and fd[i] is det:
                    self.worker_poses += 1
                    return fd.pose
            self.local_poses += 1
            return fallback(det)

        return pose

    def prefetch(self, reopen: Callable[[], Iterator[Any]]) -> int:
        """Start the workers and submit the first ``window`` frames now, so that detection
        overlaps the rest of the replay's setup (reading the other streams, building the
        estimator and the controller). The frames are read from ``self.frames``, which is
        then closed (the log may be read for other streams meanwhile, which a suspended reader
        must not see); the rest come from ``reopen()`` (the same frames from the start, the
        prefetched ones skipped), which is not read before the replay iterates. Returns the
        number of frames prefetched."""

        it = iter(self.frames)
        head = list(itertools.islice(it, self.window))
        close = getattr(it, "close", None)
        if close is not None:
            close()
        self.frames = itertools.islice(reopen(), len(head), None)
        self._head = collections.deque(head)
        self._pool = self._new_pool(self.workers, max_in_flight=self.window)
        try:
            self._pool.prefetch([fr.gray for fr in head])
        except BaseException:
            self.close()
            raise
        return len(head)

    def __iter__(self) -> Iterator[tuple[int, list[Any]]]:
        from concurrent.futures.process import BrokenProcessPool

        from quadlog.vision.parallel import BadFrame

        frames = iter(self.frames)
        head = self._head
        stamps: collections.deque[int] = collections.deque()

        def grays() -> Iterator[np.ndarray]:
            while head:  # the prefetched frames first (released as they are handed over)
                fr = head.popleft()
                stamps.append(int(fr.stamp_ns))
                yield fr.gray
            for fr in frames:
                stamps.append(int(fr.stamp_ns))
                yield fr.gray

        # a deep window: the pool's helper threads share the GIL with the control loop, so
        # frames reach the workers in bursts; queued frames keep the workers busy meanwhile
        # (JPEG bytes are small; raw frames take one shared-memory slot each)
        if self._pool is None:
            self._pool = self._new_pool(self.workers, max_in_flight=self.window)
        recent = self._recent if self.poses else None
        try:
            try:
                for dets in self._pool.map(grays()):
                    ns = stamps.popleft()
                    if isinstance(dets, BadFrame):
                        self._bad(dets)
                        continue
                    if recent is not None:
                        recent.append(dets)
                    yield ns, dets
            except BrokenProcessPool:
                # a worker died (killed, out of memory, or the platform cannot start workers):
                # the frames in flight are lost; detect the rest in this process
                self.warnings.append(
                    f"detection worker pool failed: {len(stamps)} frames in flight lost, the "
                    "remaining frames detected in-process")
                self.lost_frames += len(stamps)
                stamps.clear()
                self.close()
                self._pool = self._new_pool(1)
                for dets in self._pool.map(grays()):
                    ns = stamps.popleft()
                    if isinstance(dets, BadFrame):
                        self._bad(dets)
                        continue
                    if recent is not None:
                        recent.append(dets)
                    yield ns, dets
        finally:
            self.close()

    def _bad(self, why: str) -> None:
        self.bad_frames[str(why)[:160]] += 1

    def bad_frame_notes(self) -> list[str]:
        """One line per kind of skipped frame (with the first reason of that kind)."""
        kinds: dict[str, list[Any]] = {}
        for why, n in self.bad_frames.items():
            k = why.split(":")[0]
            kinds.setdefault(k, [0, why])[0] += n
        return [f"{n} camera frames skipped and the replay went on without them ({why})"
                for _k, (n, why) in sorted(kinds.items())]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None


# ---------------------------------------------------------------------------------------------
# logs without an IMU: the attitude from the vehicle's pose


def attitude_from_pose(stamp_ns: np.ndarray, R: np.ndarray, max_gap_s: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """(stamps, R, omega, accel, notes) standing in for the IMU when the log has none: the
    vehicle pose's orientation R (body FRD -> world), and body rates from consecutive
    orientations, Omega_k = log(R_k^T R_{k+1}) / dt (the body-frame rate that carries R_k to
    R_{k+1} in dt, exact for a constant rate), held at the last sample; accel NaN (no specific
    force). Rates across a gap longer than ``max_gap_s`` (the replay's time-jump limit) are
    NaN, and so are those of NaN orientations; the replay skips those steps."""
    from quadlog.geometry.so3 import log_so3

    stamp_ns, R, _ = sorted_stream(stamp_ns, R)
    n = stamp_ns.shape[0]
    omega = np.full((n, 3), np.nan)
    notes: list[str] = []
    if n >= 2:
        dt = np.diff(stamp_ns).astype(float) * 1e-9
        rel = np.einsum("nji,njk->nik", R[:-1], R[1:])  # R_k^T R_{k+1}
        ok = (dt > 0) & (dt <= max_gap_s) & np.isfinite(rel).all(axis=(1, 2))
        w = np.full((n - 1, 3), np.nan)
        if ok.any():
            w[ok] = log_so3(rel[ok]) / dt[ok, None]
        omega[:-1] = w
        omega[-1] = w[-1]
        n_gap = int(np.sum(dt > max_gap_s))
        if n_gap:
            notes.append(f"{n_gap} gaps longer than {max_gap_s:g} s in the pose stream: no body "
                         "rates across them")
    return stamp_ns, R, omega, np.full((n, 3), np.nan), notes


def pose_gaps(stamp_ns: np.ndarray, rate_hz: float | None = None, factor: float = 3.0
              ) -> tuple[int, float]:
    """(number of gaps, longest gap [s]) of a stamp series: intervals longer than ``factor``
    times the median interval (or than ``factor / rate_hz`` when given)."""
    t = np.asarray(stamp_ns, dtype=np.int64)
    if t.size < 3:
        return 0, 0.0
    dt = np.diff(t).astype(float) * 1e-9
    ref = (1.0 / rate_hz) if rate_hz else float(np.median(dt[dt > 0])) if (dt > 0).any() else 0
    if ref <= 0:
        return 0, 0.0
    gaps = dt > factor * ref
    return int(gaps.sum()), float(dt[gaps].max()) if gaps.any() else 0.0
