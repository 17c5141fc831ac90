"""Tag detection of an image stream in parallel across cores (a process pool).

AprilTag detection is CPU-bound C code that holds the GIL for most of a frame, so threads do not
scale; processes do. Each worker builds its own detector once (single-threaded: the pool is the
parallelism) and frames reach it without needless copies:

* raw grey frames (numpy arrays) are written once into a ring of shared-memory slots and the
  worker reads them in place (one copy, into the slot; none on the way back);
* encoded frames (JPEG/PNG ``bytes``, as ``sensor_msgs/CompressedImage`` carries them) are sent
  as they are and decoded by the worker, so the parent never decodes them at all.

Results come back in input order, at most ``max_in_flight`` frames ahead of the consumer, so
memory stays bounded on long logs. ``workers=1`` runs in the calling process (no pool).

Results travel back compact: a frame's detections as one float64 buffer (``bytes``, 12 numbers
per tag: corners, centre, decision margin, hamming, id) instead of pickled ``Detection``
objects with two numpy arrays each, which cost the parent -- the process running the replay's
control loop -- far more to unpickle. The parent rebuilds the same ``Detection`` objects
(float64 corners and centre, bit for bit).

With ``pose=PoseSpec(camera, vision)`` each worker also solves the pose of the detection the
onboard estimator would use (:func:`quadlog.estimation.onboard.choose_target`, then
:func:`~quadlog.estimation.onboard.make_pose` with :func:`quadlog.vision.pose.estimate_pose`:
the same functions, so the numbers are those the parent would compute), and ``map`` yields
:class:`FrameDetections` (a ``list[Detection]`` that also carries the target and its pose).
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_all_start_methods, get_context
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np

from quadlog.config import VisionConfig
from quadlog.vision.detect import Detection, make_detector

Frame = np.ndarray | bytes | bytearray | memoryview


# -- the target's pose, solved next to the detection ---------------------------------------
@dataclass(frozen=True)
class PoseSpec:
    """What a worker needs to solve the target's pose as the onboard estimator does.

    Args:
        camera: the :class:`quadlog.camera.CameraModel` of the frames (K, D).
        vision: the ``[vision]`` settings: tag size per id (``size_of``), ``ambiguity_ratio``,
            and ``target_id`` (-1: any id) unless ``target_id`` is given here.
        target_id: the estimator's target id when it differs from ``vision.target_id``.

    Picklable (sent to each worker once, through the pool's initializer).
    """

    camera: Any
    vision: VisionConfig
    target_id: int | None = None

    @property
    def target(self) -> int:
        """The tag id the estimator looks for (-1: any)."""
        return int(self.vision.target_id if self.target_id is None else self.target_id)

    def solver(self) -> Any:
        """``solve(dets) -> (index, TagPose | None)``: index of the chosen detection in
        ``dets`` (-1: none), and its pose (None also when OpenCV finds no solution)."""
        # the estimator's own rule and pose callable: ONE implementation of each
        from quadlog.estimation.onboard import choose_target, make_pose
        from quadlog.vision.pose import estimate_pose

        pose = make_pose(estimate_pose, self.camera, self.vision)
        target = self.target

        def solve(dets: list[Detection]) -> tuple[int, Any]:
            det = choose_target(dets, target)
            if det is None:
                return -1, None
            idx = next(i for i, d in enumerate(dets) if d is det)
            return idx, pose(det)

        return solve


class FrameDetections(list):
    """A frame's detections (a ``list[Detection]``, in detector order) with the pose of the
    one the onboard estimator chooses, solved by the detection worker.

    Attributes:
        target_index: index of the chosen detection (-1: none chosen, e.g. no tag).
        pose: its :class:`quadlog.vision.pose.TagPose` (None when none chosen or no solution).
    """

    __slots__ = ("target_index", "pose")

    def __init__(self, dets: Iterable[Detection] = (), target_index: int = -1,
                 pose: Any = None) -> None:
        super().__init__(dets)
        self.target_index = int(target_index)
        self.pose = pose

    @property
    def target(self) -> Detection | None:
        """The chosen detection (None: none)."""
        return self[self.target_index] if self.target_index >= 0 else None

    @property
    def pose_solved(self) -> bool:
        """A target was chosen and its pose solved (``pose`` may still be None: no solution)."""
        return self.target_index >= 0

    def __reduce__(self) -> tuple:
        return (FrameDetections, (list(self), self.target_index, self.pose))


# -- the compact worker -> parent payload --------------------------------------------------
#: per detection: corners (8), centre (2), decision margin, hamming, id (NaN: None)
_DET_WIDTH = 13
#: per pose: R (9), t (3), reproj_err, alt_err, ambiguous, tag_size, tag_id, has_alt,
#: R_alt (9), t_alt (3)
_POSE_WIDTH = 30


def _pack_dets(dets: list[Detection]) -> tuple[Any, bytes]:
    """(family or tuple of families, float64 buffer) of a frame's detections."""
    a = np.empty((len(dets), _DET_WIDTH), dtype=np.float64)
    for i, d in enumerate(dets):
        a[i, 0:8] = np.asarray(d.corners, dtype=np.float64).reshape(8)
        a[i, 8:10] = np.asarray(d.center, dtype=np.float64).reshape(2)
        a[i, 10] = np.nan if d.decision_margin is None else d.decision_margin
        a[i, 11] = np.nan if d.hamming is None else d.hamming
        a[i, 12] = d.tag_id
    fams = {d.family for d in dets}
    family: Any = next(iter(fams)) if len(fams) == 1 else tuple(d.family for d in dets)
    return family, a.tobytes()


def _unpack_dets(family: Any, buf: bytes) -> list[Detection]:
    # one writable copy per frame; corners and centres are views into it
    a = np.frombuffer(buf, dtype=np.float64).reshape(-1, _DET_WIDTH).copy()
    out = []
    for i in range(a.shape[0]):
        row = a[i]
        m, h = float(row[10]), float(row[11])
        out.append(Detection(
            family=family if isinstance(family, str) else family[i], tag_id=int(row[12]),
            corners=row[0:8].reshape(4, 2), center=row[8:10],
            decision_margin=None if m != m else m, hamming=None if h != h else int(h)))
    return out


def _pack_pose(tp: Any) -> bytes | None:
    if tp is None:
        return None
    a = np.zeros(_POSE_WIDTH, dtype=np.float64)
    a[0:9] = np.asarray(tp.R_M_C, dtype=np.float64).reshape(9)
    a[9:12] = np.asarray(tp.t_M_C, dtype=np.float64).reshape(3)
    a[12:17] = (tp.reproj_err_px, tp.alt_err_px, float(tp.ambiguous), tp.tag_size, tp.tag_id)
    if tp.R_M_C_alt is not None:
        a[17] = 1.0
        a[18:27] = np.asarray(tp.R_M_C_alt, dtype=np.float64).reshape(9)
        a[27:30] = np.asarray(tp.t_M_C_alt, dtype=np.float64).reshape(3)
    return a.tobytes()


def _unpack_pose(buf: bytes | None) -> Any:
    if buf is None:
        return None
    from quadlog.vision.pose import TagPose

    a = np.frombuffer(buf, dtype=np.float64).copy()
    alt = a[17] != 0.0
    return TagPose(tag_id=int(a[16]), R_M_C=a[0:9].reshape(3, 3), t_M_C=a[9:12],
                   reproj_err_px=float(a[12]), alt_err_px=float(a[13]), ambiguous=bool(a[14]),
                   tag_size=float(a[15]), R_M_C_alt=a[18:27].reshape(3, 3) if alt else None,
                   t_M_C_alt=a[27:30] if alt else None)


def _pack_frame(dets: list[Detection], solve: Any) -> tuple:
    family, buf = _pack_dets(dets)
    if solve is None:
        return family, buf, -2, None
    idx, tp = solve(dets)
    return family, buf, idx, _pack_pose(tp)


def _unpack_frame(packed: tuple) -> list[Detection]:
    family, buf, idx, pose = packed
    dets = _unpack_dets(family, buf)
    if idx == -2:  # no pose requested: a plain list, as before
        return dets
    return FrameDetections(dets, idx, _unpack_pose(pose))


# -- worker side ---------------------------------------------------------------------------
_W: dict[str, Any] = {}


def _worker_init(vision: VisionConfig, overrides: dict[str, Any], shm_name: str | None,
                 pose: PoseSpec | None = None) -> None:
    import cv2

    cv2.setNumThreads(1)  # the pool is the parallelism; avoid oversubscribing the cores
    _W["det"] = make_detector(vision, threads=1, **overrides)
    _W["shm"] = SharedMemory(name=shm_name) if shm_name else None
    _W["solve"] = pose.solver() if pose is not None else None


class BadFrame(str):
    """What :meth:`DetectPool.map` yields, with ``skip_bad``, for a frame that cannot be used:
    the reason (empty, undecodable, or decoded with libjpeg's "Corrupt JPEG data" warnings)."""


def _decode(data: bytes) -> np.ndarray:
    """Grey pixels of JPEG/PNG bytes (:func:`quadlog.bagio.images.decode_bytes`)."""
    from quadlog.bagio.images import decode_bytes

    return decode_bytes(data)


def _worker_detect(kind: str, payload: Any) -> tuple[tuple, float]:
    """Detect one frame (and solve the target's pose when asked); returns the packed result
    (see :func:`_pack_frame`) and the worker CPU time it took [s]."""
    c0 = time.process_time()
    try:
        dets = _detect_payload(kind, payload)
    except ValueError as err:  # an unusable frame: the parent raises it, or skips it
        return ("bad", str(err)), time.process_time() - c0
    packed = _pack_frame(dets, _W.get("solve"))
    return packed, time.process_time() - c0


def _detect_payload(kind: str, payload: Any) -> list[Detection]:
    det = _W["det"]
    if kind == "shm":
        offset, shape = payload
        shm = _W["shm"]
        gray = np.ndarray(shape, dtype=np.uint8, buffer=shm.buf, offset=offset)
        try:
            return det.detect(gray)
        finally:
            del gray  # release the buffer export before the parent reuses the slot
    if kind == "bytes":
        return det.detect(_decode(payload))
    return det.detect(payload)


def _in_process(det: Any, frame: Frame) -> list[Detection]:
    if isinstance(frame, (bytes, bytearray, memoryview)):
        return det.detect(_decode(bytes(frame)))
    return det.detect(frame)


def default_workers(vision: VisionConfig | None = None) -> int:
    """``vision.workers``, or one per available core when 0."""
    if vision is not None and vision.workers > 0:
        return int(vision.workers)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class DetectPool:
    """A reusable pool of detector processes.

    Args:
        vision: detector settings (backend, quad_decimate, refine_edges, family).
        workers: processes; 0 uses ``vision.workers`` or one per core. 1 runs in-process.
        max_in_flight: frames submitted ahead of the consumer (default 2 per worker + 2).
        start_method: multiprocessing start method; default "forkserver" ("spawn" where that is
            missing). Scripts using the pool need the ``if __name__ == "__main__":`` guard.
        pose: a :class:`PoseSpec`: the workers also solve the pose of the detection the onboard
            estimator chooses, and :meth:`map` yields :class:`FrameDetections`. None (default):
            plain ``list[Detection]``.
        **overrides: ``backend``, ``quad_decimate``, ``refine_edges``, ``camera`` (as for
            make_detector).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, vision: VisionConfig | None = None, workers: int = 0, *,
                 max_in_flight: int | None = None, start_method: str | None = None,
                 pose: PoseSpec | None = None, **overrides: Any) -> None:
        self.vision = vision or VisionConfig()
        self.pose = pose
        self.workers = int(workers) if workers > 0 else default_workers(self.vision)
        self.overrides = {k: v for k, v in overrides.items() if v is not None}
        self.max_in_flight = int(max_in_flight or (2 * self.workers + 2))
        self._start_method = start_method
        self._pool: ProcessPoolExecutor | None = None
        self._shm: SharedMemory | None = None
        self._slot_bytes = 0
        self._local = None
        #: CPU seconds spent detecting (and solving poses) in the workers or in-process, and
        #: frames done
        self.detect_cpu_s = 0.0
        #: yield a :class:`BadFrame` (its reason) for a frame that cannot be used, instead of
        #: raising ValueError (the replay skips and counts such frames)
        self.skip_bad = False
        self.frames_done = 0
        # encoded frames submitted by prefetch() before map() reaches them: (frame, future)
        self._ahead: deque[tuple[Any, Future]] = deque()
        self._local_solve = None
        if self.workers == 1:
            self._local = make_detector(self.vision, **self.overrides)
            self._local_solve = pose.solver() if pose is not None else None

    # -- lifecycle -------------------------------------------------------------------------
    def _ensure_pool(self, slot_bytes: int) -> ProcessPoolExecutor:
        """The running pool; (re)started when there is none or its slots are under slot_bytes."""
        if self._pool is not None and (slot_bytes <= self._slot_bytes or slot_bytes == 0):
            return self._pool
        self.close()
        if slot_bytes > 0:
            self._slot_bytes = slot_bytes
            self._shm = SharedMemory(create=True, size=slot_bytes * self.max_in_flight)
        # not "fork": OpenCV's (and OpenMP's) worker threads do not survive a fork, and a forked
        # child that touches them deadlocks. forkserver starts clean children cheaply.
        method = self._start_method or (
            "forkserver" if "forkserver" in get_all_start_methods() else "spawn")
        self._pool = ProcessPoolExecutor(
            max_workers=self.workers, mp_context=get_context(method),
            initializer=_worker_init,
            initargs=(self.vision, self.overrides, self._shm.name if self._shm else None,
                      self.pose))
        return self._pool

    def start(self, frame_shape: tuple[int, int] = (480, 640)) -> DetectPool:
        """Start the workers now (otherwise on the first frame) for frames up to this shape."""
        if self._local is None:
            pool = self._ensure_pool(int(frame_shape[0]) * int(frame_shape[1]))
            # make every worker build its detector before timing-sensitive work starts
            futs = [pool.submit(_worker_detect, "array", np.zeros((8, 8), np.uint8))
                    for _ in range(self.workers)]
            for f in futs:
                f.result()
        return self

    def prefetch(self, frames: Iterable[Frame]) -> int:
        """Submit encoded frames (JPEG/PNG bytes) now, without waiting for any result: the
        workers start on them while the caller does other work. ``map()`` must then be given
        the same frame objects first, in the same order; it takes their pending results instead
        of submitting them again. Stops at the first frame that is not bytes-like. A no-op
        in-process (``workers=1``). Returns the number of frames submitted."""
        if self._local is not None:
            return 0
        n = 0
        for fr in frames:
            if not isinstance(fr, (bytes, bytearray, memoryview)):
                break
            pool = self._ensure_pool(0)
            self._ahead.append((fr, pool.submit(_worker_detect, "bytes", bytes(fr))))
            n += 1
        return n

    def close(self) -> None:
        """Stop the workers and free the shared memory."""
        self._ahead.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._shm is not None:
            self._shm.close()
            try:
                self._shm.unlink()
            except FileNotFoundError:  # pragma: no cover
                pass
            self._shm = None
            self._slot_bytes = 0

    def __enter__(self) -> DetectPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    # -- work ------------------------------------------------------------------------------
    def map(self, frames: Iterable[Frame]) -> Iterator[list[Detection]]:
        """Detections of each frame, in input order (:class:`FrameDetections` with ``pose``).
        Frames: grey uint8 (H, W) arrays or encoded JPEG/PNG bytes. A frame that cannot be
        decoded raises ValueError."""
        if self._local is not None:
            for fr in frames:
                c0 = time.process_time()
                try:
                    res = _in_process(self._local, fr)
                except ValueError as err:
                    if not self.skip_bad:
                        raise
                    self.frames_done += 1
                    yield BadFrame(str(err))  # type: ignore[misc]
                    continue
                if self._local_solve is not None:
                    idx, tp = self._local_solve(res)
                    res = FrameDetections(res, idx, tp)
                self.detect_cpu_s += time.process_time() - c0
                self.frames_done += 1
                yield res
            return
        pending: deque[tuple[Future, int | None]] = deque()
        free: list[int] = list(range(self.max_in_flight)) if self._shm is not None else []
        try:
            for fr in frames:
                if len(pending) >= self.max_in_flight:
                    fut, slot = pending.popleft()
                    res = self._take(fut)
                    if slot is not None:
                        free.append(slot)
                    yield res
                if isinstance(fr, (bytes, bytearray, memoryview)):
                    if self._ahead and self._ahead[0][0] is fr:  # submitted by prefetch()
                        pending.append((self._ahead.popleft()[1], None))
                        continue
                    pool = self._ensure_pool(0)
                    pending.append((pool.submit(_worker_detect, "bytes", bytes(fr)), None))
                    continue
                a = np.asarray(fr)
                if a.ndim != 2 or a.dtype != np.uint8:
                    # colour or non-uint8: let the detector convert it (pickled, rare)
                    pool = self._ensure_pool(0)
                    pending.append((pool.submit(_worker_detect, "array", a), None))
                    continue
                if self._shm is None or a.nbytes > self._slot_bytes:
                    if pending:  # a resize restarts the pool: drain first
                        while pending:
                            fut, _ = pending.popleft()
                            yield self._take(fut)
                    self._ensure_pool(max(a.nbytes, self._slot_bytes))
                    free = list(range(self.max_in_flight))
                pool, shm = self._ensure_pool(a.nbytes), self._shm  # no restart: a fits a slot
                assert shm is not None  # made by _ensure_pool(a.nbytes > 0) above
                slot = free.pop()
                off = slot * self._slot_bytes
                view = np.ndarray(a.shape, np.uint8, buffer=shm.buf, offset=off)
                view[...] = a  # the one copy
                del view
                pending.append((pool.submit(_worker_detect, "shm", (off, a.shape)), slot))
            while pending:
                fut, _slot = pending.popleft()
                yield self._take(fut)
        finally:
            for fut, _ in pending:
                fut.cancel()
            while self._ahead:
                self._ahead.popleft()[1].cancel()

    def _take(self, fut: Future) -> list[Detection]:
        packed, cpu_s = fut.result()
        self.detect_cpu_s += cpu_s
        self.frames_done += 1
        if len(packed) == 2 and packed[0] == "bad":
            if not self.skip_bad:
                raise ValueError(packed[1])
            return BadFrame(packed[1])  # type: ignore[return-value]
        return _unpack_frame(packed)


def detect_stream(frames: Iterable[Frame], vision: VisionConfig | None = None, workers: int = 0,
                  **overrides: Any) -> Iterator[list[Detection]]:
    """One-shot parallel detection of ``frames`` (see :class:`DetectPool`)."""
    with DetectPool(vision, workers, **overrides) as pool:
        yield from pool.map(frames)
