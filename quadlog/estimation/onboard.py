"""The onboard estimator pipeline, ONE implementation for the simulator and the replay.

Per camera frame: choose the target among the detections, estimate its pose, eq. (6) (with the
camera mounting offset, :func:`quadlog.geometry.relative.relative_position`) with the IMU attitude
at the frame's stamp, and a Kalman position update (Remark 1, :class:`RelativeKalman`); per
optical-flow sample a velocity update; at each control step a prediction to the step's stamp.
The simulator (quadlog.sim.runner) runs it in the loop; the replay (quadlog.replay.sources) runs
it on the logged frames / tag poses / flow / IMU. Fed the same events, both produce the same
float64 numbers, so a vision replay of a simulated log reproduces the onboard estimate (and the
commands) to round-off.

This module is pure numpy: detection and pose estimation (cv2) are injected callables.

Event order (the contract both sides follow). All stamps are integer ns, as logged:

* ``add_frame(stamp_ns, detections)`` / ``add_tag_pose(stamp_ns, t_M_C)`` and
  ``add_flow(stamp_ns, e_v)`` queue events; nothing touches the filter until a control step.
* ``estimate(t_ns)`` at a control step stamped ``t_ns``:

  (a) every queued event with stamp <= t_ns, in stamp order; at equal stamps frames before flow
      samples, then in the order they were added. Each event first predicts the filter to its
      stamp (when later than the filter's time), then updates: a frame with a target fix gives
      a position update with s of eq. (6); a flow sample a velocity update (only when
      ``[kalman] fuse_velocity``). An event older than the filter's time (a late stamp) is
      applied at the filter's time without prediction (no retrodiction) and counted in
      ``out_of_order``. Flow samples before the first position fix are dropped: the filter is
      initialised by a position fix (Remark 1), the flow only refines it;
  (b) predict to ``t_ns``;
  (c) return ``(s, e_v)``, or ``None`` before the first position fix (the filter is untouched
      until then, so calling or not calling ``estimate`` before the first fix changes nothing:
      the replay, which starts at the first logged command, sees the same filter).

IMU rules (computable on board, causally, and offline from the logged /imu/data):

* attitude for eq. (6) at a frame stamped t_f: R of the newest IMU sample with stamp <= t_f
  (zero-order hold, the same rule as the controller's R, LOG_FORMAT.md "Time"); a frame with
  no IMU sample at or before its stamp gives no fix;
* known acceleration input (``[kalman] imu_aided``, extension of Remark 1): a prediction to a
  time tau uses u = R a + g e3 of the newest IMU sample with stamp <= tau, where a is the IMU's
  specific force (``linear_acceleration``, body FRD) and e3 points down (world z down): at hover
  a = -g e3 in FRD, so u = 0.

Choice of the target in a frame: detections of ``[vision] target_id`` (any id when -1); the one
with the largest decision margin (first on ties); its pose by the injected ``pose`` callable
(None -> no fix for this frame).
"""

from __future__ import annotations

import bisect
import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.estimation.kalman import RelativeKalman
from quadlog.geometry.relative import relative_position

_FRAME, _FLOW = 0, 1  # tie order at equal stamps: frames first


class ImuHistory:
    """IMU samples by stamp for the zero-order-hold look-ups of the module docstring.

    Samples may be appended out of stamp order (stamp jitter); a look-up returns the sample with
    the largest stamp <= the query, the later-added one on equal stamps (the order a stable sort
    of the log gives). ``keep``: how many of the newest samples to retain (0 = all).
    """

    def __init__(self, keep: int = 0) -> None:
        self._ns: list[int] = []
        self._items: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._arr: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._u: tuple[float, np.ndarray] | None = None  # (g, u (N, 3) per sample), array mode
        self._alloc: Callable[..., np.ndarray] = np.empty
        self.keep = int(keep)

    @classmethod
    def from_arrays(cls, stamp_ns: np.ndarray, R: np.ndarray, accel: np.ndarray,
                    omega: np.ndarray | None = None, *,
                    alloc: Callable[..., np.ndarray] = np.empty) -> ImuHistory:
        """From logged arrays (N,), (N,3,3), (N,3) [m/s^2, FRD], optional (N,3) [rad/s].

        The samples stay in (stamp-sorted) arrays: a Python tuple of three array views per
        sample cost ~0.5 kB each, i.e. memory growing with the log. ``alloc(shape,
        dtype)`` makes the one array derived from them (the world accelerations of
        :meth:`accel_world`; the replay passes its file-backed allocator, quadlog._spill)."""
        h = cls()
        h._alloc = alloc
        ns = np.asarray(stamp_ns, dtype=np.int64)
        R = np.asarray(R, dtype=float)
        accel = np.asarray(accel, dtype=float)
        # no rates given: one shared zero row (a read-only view), not an (N, 3) array
        om = (np.broadcast_to(np.zeros(3), (ns.size, 3)) if omega is None
              else np.asarray(omega, dtype=float))
        if ns.size > 1 and not np.all(ns[1:] >= ns[:-1]):
            order = np.argsort(ns, kind="stable")
            ns, R, accel, om = ns[order], R[order], accel[order], om[order]
        h._arr = (ns, R, accel, om)  # already sorted (the replay's arrays): no copies
        return h

    def _unpack(self) -> None:
        """Array-backed -> lists (before an append; the replay never appends)."""
        if self._arr is not None:
            ns, Rs, acc, om = self._arr
            self._arr = None
            self._ns = ns.tolist()
            self._items = list(zip(Rs, acc, om, strict=True))

    def __len__(self) -> int:
        return len(self._ns) if self._arr is None else int(self._arr[0].size)

    def append(self, stamp_ns: int, R: np.ndarray, accel: np.ndarray,
               omega: np.ndarray | None = None) -> None:
        """Add one sample: attitude (3,3) body->world, specific force (3,) [m/s^2] FRD, body
        rates (3,) [rad/s]."""
        self._unpack()
        i = bisect.bisect_right(self._ns, int(stamp_ns))
        self._ns.insert(i, int(stamp_ns))
        self._items.insert(i, (R, accel, np.zeros(3) if omega is None else omega))
        if self.keep and len(self._ns) > 2 * self.keep:
            del self._ns[:-self.keep]
            del self._items[:-self.keep]

    def at(self, stamp_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(R, accel, omega) of the newest sample with stamp <= ``stamp_ns`` (None if none)."""
        if self._arr is not None:
            ns, Rs, acc, om = self._arr
            i = int(ns.searchsorted(int(stamp_ns), side="right")) - 1
            return None if i < 0 else (Rs[i], acc[i], om[i])
        i = bisect.bisect_right(self._ns, int(stamp_ns)) - 1
        return None if i < 0 else self._items[i]

    __call__ = at

    def _world_accel_all(self, g: float) -> np.ndarray:
        """:func:`world_accel` of every sample (array mode), computed a block at a time into
        one array from ``alloc`` (element for element the same floats: no temporaries of
        the log's length)."""
        assert self._arr is not None
        Rs, acc = self._arr[1], self._arr[2]
        u = self._alloc((Rs.shape[0], 3), dtype=float)
        for i in range(0, Rs.shape[0], 8192):
            u[i:i + 8192] = world_accel(Rs[i:i + 8192], acc[i:i + 8192], g)
        return u

    def accel_world(self, stamp_ns: int, g: float) -> tuple[float, float, float] | None:
        """u = R a + g e3 [m/s^2, world] of the newest sample with stamp <= ``stamp_ns``
        (None if none), as floats, by :func:`world_accel`. Array-backed histories (the replay)
        compute it once for every sample with the same arithmetic, element for element, so
        both modes give the same floats."""
        if self._arr is not None:
            ns = self._arr[0]
            i = int(ns.searchsorted(int(stamp_ns), side="right")) - 1
            if i < 0:
                return None
            if self._u is None or self._u[0] != g:
                self._u = (g, self._world_accel_all(g))
            ux, uy, uz = self._u[1][i].tolist()
            return ux, uy, uz
        smp = self.at(stamp_ns)
        if smp is None:
            return None
        u = world_accel(np.asarray(smp[0], dtype=float)[None],
                        np.asarray(smp[1], dtype=float).reshape(1, 3), g)[0]
        return float(u[0]), float(u[1]), float(u[2])


def world_accel(R: np.ndarray, accel: np.ndarray, g: float) -> np.ndarray:
    """u = R a + g e3 for (N, 3, 3) attitudes and (N, 3) specific forces [m/s^2, FRD] -> (N, 3)
    [m/s^2, world, z down]. Written element by element (no matrix product) so that the result
    does not depend on how many samples are computed at once (BLAS kernels may fuse
    multiply-adds): the simulator (one sample at a time) and the replay (all at once) get the
    same floats."""
    a0, a1, a2 = accel[:, 0], accel[:, 1], accel[:, 2]
    u = np.empty((R.shape[0], 3))
    for r in range(3):
        u[:, r] = R[:, r, 0] * a0 + R[:, r, 1] * a1 + R[:, r, 2] * a2
    u[:, 2] += g
    return u


def choose_target(detections: Sequence[Any], target_id: int) -> Any | None:
    """The detection of ``target_id`` (any id when < 0) with the largest decision margin."""
    best = None
    best_m = -math.inf
    for d in detections:
        if target_id >= 0 and int(d.tag_id) != target_id:
            continue
        m = float(d.decision_margin) if d.decision_margin is not None else 0.0
        if m > best_m:
            best, best_m = d, m
    return best


def make_pose(estimate_pose: Callable[..., Any], camera: Any, vision_cfg: Any
              ) -> Callable[[Any], Any]:
    """``pose(det) -> TagPose | None`` bound to the camera and ``[vision]`` settings (tag size
    per id, ambiguity ratio); ``estimate_pose`` is :func:`quadlog.vision.estimate_pose`,
    injected so that this module does not import cv2."""
    ratio = float(vision_cfg.ambiguity_ratio)

    def pose(det: Any) -> Any:
        return estimate_pose(det, camera, float(vision_cfg.size_of(int(det.tag_id))),
                             ambiguity_ratio=ratio)

    return pose


@dataclass
class FrameFix:
    """What one frame gave (returned by :meth:`OnboardEstimator.add_frame`)."""

    stamp_ns: int
    n_tags: int  #: detections in the frame (-1: a logged tag pose, no detector)
    t_M_C: np.ndarray | None = None  #: target position in the camera optical frame [m]
    R_M_C: np.ndarray | None = None  #: target attitude in the camera optical frame
    s: np.ndarray | None = None  #: eq. (6) relative position [m], set once processed


class OnboardEstimator:
    """detect -> pose -> eq. (6) -> Kalman (Remark 1, optionally IMU-aided); see the module
    docstring for the event order and the IMU rules.

    Args:
        kalman_cfg: ``cfg.kalman`` (noises, ``fuse_velocity``, ``imu_aided``, staleness).
        imu: an :class:`ImuHistory` (or any ``stamp_ns -> (R, accel, omega) | None``).
        target_id: ``cfg.vision.target_id`` (-1: any tag).
        R_C_B, t_C_B: camera mounting (``cfg.camera``), optical -> body, [m].
        g: gravity [m/s^2] (``cfg.vehicle.g``), for u = R a + g e3.
        pose: ``pose(det) -> TagPose | None`` (see :func:`make_pose`); needed for
            :meth:`add_frame` only.
        keep_fixes: keep every processed fix in ``fixes`` (the simulator's truth comparison);
            False keeps none, so that memory does not grow per frame (the replay).
    """

    def __init__(self, kalman_cfg: Any, imu: Callable[[int], Any], *, target_id: int = -1,
                 R_C_B: np.ndarray | None = None, t_C_B: np.ndarray | None = None,
                 g: float = 9.81, pose: Callable[[Any], Any] | None = None,
                 keep_fixes: bool = True) -> None:
        self.cfg = kalman_cfg
        self.kalman = RelativeKalman(kalman_cfg)
        self.imu = imu
        self.target_id = int(target_id)
        self.R_C_B = np.eye(3) if R_C_B is None else np.asarray(R_C_B, dtype=float)
        self.t_C_B = np.zeros(3) if t_C_B is None else np.asarray(t_C_B, dtype=float)
        self.g_e3 = np.array([0.0, 0.0, float(g)])
        self._g = float(g)
        self._accel_world = getattr(imu, "accel_world", None)
        self.pose = pose
        self.imu_aided = bool(getattr(kalman_cfg, "imu_aided", False))
        self.fuse_velocity = bool(getattr(kalman_cfg, "fuse_velocity", True))
        self._queue: list[tuple[int, int, int, Any]] = []
        self._seq = 0
        self._kf_ns: int | None = None  # time the filter state refers to [ns]
        self._origin_ns: int | None = None
        self.last_fix_ns: int | None = None
        self.n_frames = 0  #: frames processed
        self.n_fixes = 0  #: position updates
        self.out_of_order = 0  #: events older than the filter's time
        #: processed frames with a fix, in processing order (kept only with ``keep_fixes``: the
        #: simulator compares them with the truth; the replay does not, and must not let memory
        #: grow per frame)
        self.keep_fixes = bool(keep_fixes)
        self.fixes: list[FrameFix] = []

    @classmethod
    def from_config(cls, cfg: Any, imu: Callable[[int], Any],
                    pose: Callable[[Any], Any] | None = None, *,
                    keep_fixes: bool = True) -> OnboardEstimator:
        """From a full :class:`quadlog.config.Config`."""
        return cls(cfg.kalman, imu, target_id=int(cfg.vision.target_id),
                   R_C_B=np.array(cfg.camera.R_C_B, dtype=float),
                   t_C_B=np.array(cfg.camera.t_C_B, dtype=float), g=float(cfg.vehicle.g),
                   pose=pose, keep_fixes=keep_fixes)

    # -- inputs ----------------------------------------------------------------------------
    def _push(self, stamp_ns: int, kind: int, payload: Any) -> None:
        heapq.heappush(self._queue, (int(stamp_ns), kind, self._seq, payload))
        self._seq += 1

    def add_frame(self, stamp_ns: int, detections: Sequence[Any]) -> FrameFix:
        """Queue a frame's detections; the target's pose is solved now (it does not depend on
        the filter), eq. (6) and the update happen at the next control step."""
        fix = FrameFix(int(stamp_ns), len(detections))
        det = choose_target(detections, self.target_id)
        if det is not None:
            if self.pose is None:
                raise ValueError("OnboardEstimator.add_frame needs a pose callable")
            tp = self.pose(det)
            if tp is not None:
                fix.t_M_C = np.asarray(tp.t_M_C, dtype=float).reshape(3)
                fix.R_M_C = np.asarray(tp.R_M_C, dtype=float)
        self._push(stamp_ns, _FRAME, fix)
        return fix

    def add_tag_pose(self, stamp_ns: int, t_M_C: np.ndarray,
                     R_M_C: np.ndarray | None = None) -> FrameFix:
        """Queue an already solved target pose (a logged /vision/tag_pose)."""
        fix = FrameFix(int(stamp_ns), -1, np.asarray(t_M_C, dtype=float).reshape(3),
                       None if R_M_C is None else np.asarray(R_M_C, dtype=float))
        self._push(stamp_ns, _FRAME, fix)
        return fix

    def add_flow(self, stamp_ns: int, e_v: np.ndarray) -> None:
        """Queue an optical-flow relative velocity (3,) [m/s], world (ignored unless
        ``fuse_velocity``)."""
        if self.fuse_velocity:
            self._push(stamp_ns, _FLOW, np.asarray(e_v, dtype=float).reshape(3))

    # -- filter ----------------------------------------------------------------------------
    def accel_at(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """u = R a + g e3 [m/s^2, world] of the newest IMU sample with stamp <= stamp_ns
        (:func:`world_accel`)."""
        aw = self._accel_world
        if aw is not None:
            return aw(stamp_ns, self._g)
        smp = self.imu(stamp_ns)
        if smp is None:
            return None
        u = world_accel(np.asarray(smp[0], dtype=float)[None],
                        np.asarray(smp[1], dtype=float).reshape(1, 3), self._g)[0]
        return float(u[0]), float(u[1]), float(u[2])

    def _predict_to(self, ns: int, accel: Any = None, *,
                    use_imu: bool = True) -> None:
        if self._kf_ns is None or ns <= self._kf_ns:
            return
        u = accel
        if u is None and use_imu and self.imu_aided:
            u = self.accel_at(ns)
        self.kalman.predict((ns - self._kf_ns) * 1e-9, u)
        self._kf_ns = ns

    def _t(self, ns: int) -> float:
        if self._origin_ns is None:
            self._origin_ns = ns
        return (ns - self._origin_ns) * 1e-9

    def _process(self, ns: int, kind: int, payload: Any) -> None:
        if self._kf_ns is not None and ns < self._kf_ns:
            self.out_of_order += 1
        if kind == _FRAME:
            self.n_frames += 1
            fix: FrameFix = payload
            if fix.t_M_C is None:
                return
            smp = self.imu(ns)
            if smp is None:
                return  # no attitude at or before the frame: no eq. (6)
            s = relative_position(fix.t_M_C, smp[0], self.R_C_B, self.t_C_B)
            if not np.all(np.isfinite(s)):
                return
            self._predict_to(ns)
            self.kalman.update_position(s, self._t(ns))
            if self._kf_ns is None:
                self._kf_ns = ns
            self.last_fix_ns = ns if self.last_fix_ns is None else max(self.last_fix_ns, ns)
            fix.s = s
            if self.keep_fixes:
                self.fixes.append(fix)
            self.n_fixes += 1
        else:
            if not self.kalman.initialized:
                return  # flow before the first position fix: dropped (module docstring)
            self._predict_to(ns)
            self.kalman.update_velocity(payload, self._t(ns))

    def process_until(self, t_ns: int) -> None:
        """Step (a) of the event order: apply every queued event with stamp <= t_ns."""
        q = self._queue
        while q and q[0][0] <= t_ns:
            ns, kind, _, payload = heapq.heappop(q)
            self._process(ns, kind, payload)

    def estimate(self, t_ns: int, accel_world: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray] | None:
        """(s [m], e_v [m/s]) predicted to the control step ``t_ns``, or None before the first
        position fix. ``accel_world``: the known acceleration input over the last prediction
        (default: the IMU rule when ``imu_aided``, else none)."""
        t_ns = int(t_ns)
        self.process_until(t_ns)
        if not self.kalman.initialized:
            return None
        self._predict_to(t_ns, accel_world)
        s, e_v = self.kalman.x
        return s, e_v

    def estimate_list(self, t_ns: int) -> list[float] | None:
        """:meth:`estimate` (IMU rule for the input) as six floats ``[s, e_v]``, without
        array copies: the replay's per-step call."""
        t_ns = int(t_ns)
        self.process_until(t_ns)
        if not self.kalman.initialized:
            return None
        self._predict_to(t_ns)
        return self.kalman.x_list()

    # -- status ----------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self.kalman.initialized

    def age_s(self, t_ns: int) -> float:
        """Seconds since the newest position fix (inf before the first)."""
        return math.inf if self.last_fix_ns is None else (int(t_ns) - self.last_fix_ns) * 1e-9

    def stale(self, t_ns: int) -> bool:
        """The newest fix is older than ``[kalman] stale_after_s`` (or there is none)."""
        return self.age_s(t_ns) > float(getattr(self.cfg, "stale_after_s", 0.25))

    @property
    def pending(self) -> int:
        """Queued events not yet applied."""
        return len(self._queue)
