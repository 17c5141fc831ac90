"""The writer's fixed-layout messages in bulk: many messages of one role from arrays at once.

The high-rate messages (sensor_msgs/Imu, geometry_msgs/PoseStamped, WrenchStamped,
TwistStamped, Vector3Stamped, nav_msgs/Odometry, quadlog_msgs/ControllerState) are a header
and a block of float64 (quadlog.bagio.ros_types.FLOAT_LAYOUT). :class:`BulkWriter`'s
``encode_*`` methods take (n,) stamps and (n, ...) arrays in the paper's frames, convert them
to the log's frames on the whole stack (the permutations and sign flips of quadlog.bagio.writer,
the quaternion by so3.matrix_to_quat_xyzw on the stack) and serialise the n records with numpy
(:meth:`FastSerializer.serialize_many`): an :class:`Encoded` block. :meth:`BulkWriter.push_encoded`
then queues blocks as if their messages had been pushed one at a time in the order of the
keys given with them: the writer's reorder rule (a message is written once the newest log time
pushed is ``reorder_window_s`` past it; at equal push steps by log time, then push order) is
computed on the arrays (:func:`write_steps`), so the file is byte for byte the one the
per-message role methods give (tests/test_bagio_bulk.py checks every type, MCAP and ROS1).
The per-message role methods of :class:`quadlog.bagio.writer.LogWriter` are these encoders on
one row.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadlog.bagio.msgdefs import ROLE_MSGTYPES
from quadlog.bagio.ros_types import FLOAT_LAYOUT, FastSerializer
from quadlog.errors import QuadlogError, UsageError
from quadlog.geometry.so3 import matrix_to_quat_xyzw

# T_W = [[0,1,0],[1,0,0],[0,0,-1]] (x_enu = T_W x_ned), T_B = diag(1,-1,-1) (x_flu = T_B x_frd),
# R_enu_flu = T_W R T_B: rows permuted by T_W, columns signed by T_B.
_PERM_W = np.array([1, 0, 2])
_SIGN_W = np.array([1.0, 1.0, -1.0])
_SIGN_B = np.array([1.0, -1.0, -1.0])
_SIGN_R = np.outer(_SIGN_W, _SIGN_B)
MAX_STAMP_NS = (2**31 - 1) * 1_000_000_000  # ROS2 Time.sec is int32; ROS1 uint32 covers it
_BATCH = 4096  # messages handed to the backend at once (memory flat in the log's length)


class LogWriteError(QuadlogError):
    """A log cannot be written (target exists, unwritable, bad value handed to the writer)."""


@dataclass(frozen=True)
class Encoded:
    """n serialised messages of one topic: the records concatenated (``size`` bytes each) and
    their log times (n,) [ns]; ``kept``: which of the rows given were kept by the recording
    effects (None: all), so that keys given per row still apply; ``offsets`` (n + 1,): the
    records' bounds in ``data`` when their sizes differ (then ``size`` is unused)."""

    topic: str
    msgtype: str
    data: bytes
    size: int
    log_ns: np.ndarray
    kept: np.ndarray | None = None
    offsets: np.ndarray | None = None

    def record(self, i: int) -> bytes:
        """The i-th message's bytes."""
        if self.offsets is not None:
            return self.data[int(self.offsets[i]):int(self.offsets[i + 1])]
        return self.data[i * self.size:(i + 1) * self.size]

    def __len__(self) -> int:
        return int(self.log_ns.shape[0])


# -- frame maps on stacks (the same maps as so3.ned_to_enu / frd_to_flu / R_ned_frd_to_enu_flu,
# as index permutations and sign flips: exact, NaN stays in its own component)
def world_n(v: np.ndarray, convert: bool) -> np.ndarray:
    return v[:, _PERM_W] * _SIGN_W if convert else v


def body_n(v: np.ndarray, convert: bool) -> np.ndarray:
    return v * _SIGN_B if convert else v


def quat_n(R: np.ndarray, convert: bool) -> np.ndarray:
    """(n, 4) xyzw quaternions of (n, 3, 3) attitudes, converted to the log's frames."""
    return matrix_to_quat_xyzw(R[:, _PERM_W] * _SIGN_R if convert else R).reshape(-1, 4)


def _block(n: int, k: int, parts: Sequence[tuple[int, np.ndarray]]) -> np.ndarray:
    """(n, k) float64 zeros with columns [i, i + w) set to each (i, (n, w)) part."""
    out = np.zeros((n, k))
    for i, a in parts:
        out[:, i:i + a.shape[1]] = a
    return out


def imu_block(q: np.ndarray, omega: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """sensor_msgs/Imu's float block (37) with zero ("unknown") covariances."""
    return _block(q.shape[0], 37, ((0, q), (13, omega), (25, accel)))


def odometry_block(p: np.ndarray, q: np.ndarray, lin: np.ndarray, ang: np.ndarray
                   ) -> np.ndarray:
    """nav_msgs/Odometry's float block (85) with zero covariances."""
    return _block(p.shape[0], 85, ((0, p), (3, q), (43, lin), (46, ang)))


def _arr(value: Any, n: int, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64).reshape((n, *shape))
    except (ValueError, TypeError):
        raise LogWriteError(f"{what} must be {n} x {' x '.join(map(str, shape))}, got shape "
                           f"{np.shape(value)}") from None


def write_steps(log_new: np.ndarray, log_old: np.ndarray, max_log: int, window: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """The push step at which each message is written by the reorder rule, for n new messages
    pushed in order (log times ``log_new``) after messages already held (``log_old``), the
    newest log time pushed before being ``max_log``: message m is written at the first push
    i (>= its own) at which the newest log time pushed reaches log_m + window; n: not in
    this batch (it stays held). Returns (steps of the new, steps of the held)."""
    n = log_new.shape[0]
    M = np.maximum(np.maximum.accumulate(log_new), max_log) if n else log_new
    p_new = np.maximum(np.arange(n), np.searchsorted(M, log_new + window, side="left"))
    p_old = np.searchsorted(M, log_old + window, side="left")
    return p_new, p_old


def _keys(e: Encoded, k: Any) -> np.ndarray:
    """The push-order keys of e's messages: one per message, or one per row given (the rows
    the effects kept are taken)."""
    k = np.asarray(k, dtype=np.int64).reshape(-1)
    if e.kept is not None and k.shape[0] != len(e):
        k = k[e.kept]
    if k.shape[0] != len(e):
        raise LogWriteError(f"{e.topic}: {k.shape[0]} keys for {len(e)} messages")
    return k


class BulkWriter:
    """The bulk half of :class:`quadlog.bagio.writer.LogWriter` (see the module docstring)."""

    # set by LogWriter.__init__
    topics: dict[str, str]
    frame_ids: dict[str, str]
    effects: Any
    stats: Any
    path: Any
    _convert: bool
    _fast: FastSerializer
    _seq_hdr: dict[str, int]
    _seq: Counter
    _conns: dict[str, tuple[Any, str]]
    _heap: list[tuple[int, int, str, bytes]]
    _push_seq: int
    _max_log_ns: int
    _last_written_ns: int
    _window_ns: int
    _closed: bool
    _backend: Any

    def _connection(self, topic: str, msgtype: str) -> Any:  # pragma: no cover - LogWriter's
        raise NotImplementedError

    def _late(self, topic: str, log_ns: int) -> None:  # pragma: no cover - LogWriter's
        raise NotImplementedError

    # -- stamps ---------------------------------------------------------------------------------
    def _times_many(self, role: str, topic: str, stamp_ns: Any, log_ns: Any
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(stamps, log times, kept mask or None) of n messages: integer nanoseconds in
        [0, MAX_STAMP_NS] (log = stamp when not given), through the recording effects when
        the writer has them (one draw per message, as the per-message path)."""
        s = np.asarray(stamp_ns)
        lg = s if log_ns is None else np.asarray(log_ns)
        if s.ndim != 1 or lg.shape != s.shape:
            raise UsageError(f"{role}: stamp_ns and log_ns must be (n,) arrays of one length")
        for a, what in ((s, "stamp_ns"), (lg, "log_ns")):
            if a.size and (a.dtype.kind not in "iu" or int(a.min()) < 0
                           or int(a.max()) > MAX_STAMP_NS):
                raise LogWriteError(f"{role} {what} must be integer nanoseconds in "
                                   f"[0, {MAX_STAMP_NS}]")
        s = s.astype(np.int64)
        lg = lg.astype(np.int64)
        if self.effects is None:
            return s, lg, None
        keep = np.ones(s.shape[0], dtype=bool)
        s2, l2 = s.copy(), lg.copy()
        given = log_ns is not None
        for j, (sj, lj) in enumerate(zip(s.tolist(), lg.tolist(), strict=True)):
            out = self.effects.apply(topic, role, sj, lj if given else None)
            if out is None:
                self.stats.dropped[topic] += 1
                keep[j] = False
            else:
                s2[j], l2[j] = out
        return s2[keep], l2[keep], keep

    def _encode(self, role: str, topic: str, msgtype: str, stamp_ns: Any, log_ns: Any,
                frame_key: str, values: Any, child_frame_id: str = "") -> Encoded:
        """Check the stamps, apply the effects, serialise (ROS1 header seq: the topic's
        count of headers built, as the per-message path)."""
        if self._closed:
            raise LogWriteError("writer is closed", path=self.path)
        got = self._conns.get(topic)
        if got is not None and got[1] != msgtype:
            raise LogWriteError(f"topic {topic} already carries {got[1]}, not {msgtype}",
                               path=self.path)
        s, lg, keep = self._times_many(role, topic, stamp_ns, log_ns)
        vals = values() if callable(values) else values
        if keep is not None:
            vals = vals[keep]
        seq0 = self._seq_hdr.get(topic, 0)
        self._seq_hdr[topic] = seq0 + s.shape[0]
        data, size = self._fast.serialize_many(msgtype, s, self.frame_ids.get(frame_key,
                                                                               frame_key),
                                               vals, seq0, child_frame_id)
        return Encoded(topic, msgtype, data, size, lg,
                       None if keep is None else np.flatnonzero(keep))

    # -- role encoders (arrays in the paper's frames; see LogWriter's role methods) -----------
    def encode_imu(self, stamp_ns: Any, R: Any, omega: Any, accel: Any,
                   log_ns: Any = None) -> Encoded:
        """n sensor_msgs/Imu (:meth:`LogWriter.imu`): R (n, 3, 3), omega, accel (n, 3)."""
        n = np.shape(stamp_ns)[0]
        c = self._convert
        return self._encode("imu", self.topics["imu"], ROLE_MSGTYPES["imu"], stamp_ns, log_ns,
                            "body", lambda: imu_block(
                                quat_n(_arr(R, n, (3, 3), "imu R"), c),
                                body_n(_arr(omega, n, (3,), "imu omega"), c),
                                body_n(_arr(accel, n, (3,), "imu accel"), c)))

    def encode_pose(self, role: str, stamp_ns: Any, p: Any, R: Any,
                    log_ns: Any = None) -> Encoded:
        """n geometry_msgs/PoseStamped of a rigid body in the world (:meth:`LogWriter.pose`)."""
        if role not in ("mocap_vehicle", "mocap_target"):
            raise UsageError(f"pose role must be mocap_vehicle or mocap_target, got {role!r}")
        n = np.shape(stamp_ns)[0]
        c = self._convert
        return self._encode(role, self.topics[role], ROLE_MSGTYPES[role], stamp_ns, log_ns,
                            "world", lambda: np.hstack([
                                world_n(_arr(p, n, (3,), f"{role} p"), c),
                                quat_n(_arr(R, n, (3, 3), f"{role} R"), c)]))

    def encode_tag_pose(self, stamp_ns: Any, t_M_C: Any, R_M_C: Any,
                        log_ns: Any = None) -> Encoded:
        """n tag poses in the camera optical frame (:meth:`LogWriter.tag_pose`)."""
        n = np.shape(stamp_ns)[0]
        return self._encode("tag_pose", self.topics["tag_pose"], ROLE_MSGTYPES["tag_pose"],
                            stamp_ns, log_ns, "camera", lambda: np.hstack([
                                _arr(t_M_C, n, (3,), "tag_pose t_M_C"),
                                quat_n(_arr(R_M_C, n, (3, 3), "tag_pose R_M_C"), False)]))

    def encode_command(self, stamp_ns: Any, f: Any, tau: Any, log_ns: Any = None) -> Encoded:
        """n geometry_msgs/WrenchStamped commands (:meth:`LogWriter.command`): f (n,), tau
        (n, 3)."""
        n = np.shape(stamp_ns)[0]
        c = self._convert

        def vals() -> np.ndarray:
            fz = _arr(f, n, (1,), "command f")
            return _block(n, 6, ((2, fz if c else -fz),
                                 (3, body_n(_arr(tau, n, (3,), "command tau"), c))))
        return self._encode("command", self.topics["command"], ROLE_MSGTYPES["command"],
                            stamp_ns, log_ns, "body", vals)

    def encode_relative_state(self, stamp_ns: Any, s: Any, e_v: Any,
                              log_ns: Any = None) -> Encoded:
        """n nav_msgs/Odometry relative states (:meth:`LogWriter.relative_state`)."""
        n = np.shape(stamp_ns)[0]
        c = self._convert
        q = np.zeros((n, 4))
        q[:, 3] = 1.0
        return self._encode("relative_state", self.topics["relative_state"],
                            ROLE_MSGTYPES["relative_state"], stamp_ns, log_ns, "world",
                            lambda: odometry_block(
                                world_n(_arr(s, n, (3,), "relative_state s"), c), q,
                                world_n(_arr(e_v, n, (3,), "relative_state e_v"), c),
                                np.zeros((n, 3))), self.frame_ids["body"])

    def encode_relative_velocity(self, stamp_ns: Any, e_v: Any, log_ns: Any = None) -> Encoded:
        """n geometry_msgs/TwistStamped optical-flow e_v (:meth:`LogWriter.relative_velocity`)."""
        n = np.shape(stamp_ns)[0]
        return self._encode("relative_velocity", self.topics["relative_velocity"],
                            ROLE_MSGTYPES["relative_velocity"], stamp_ns, log_ns, "world",
                            lambda: _block(n, 6, ((0, world_n(_arr(
                                e_v, n, (3,), "relative_velocity e_v"), self._convert)),)))

    def encode_truth_odom(self, role: str, stamp_ns: Any, p: Any, v: Any, R: Any, omega: Any,
                          log_ns: Any = None) -> Encoded:
        """n simulator truths as nav_msgs/Odometry (:meth:`LogWriter.truth_odom`)."""
        if role not in ("truth_vehicle", "truth_target"):
            raise UsageError(f"truth_odom role must be truth_vehicle or truth_target, got {role!r}")
        n = np.shape(stamp_ns)[0]
        c = self._convert
        child = self.frame_ids["body" if role == "truth_vehicle" else "target"]
        return self._encode(role, self.topics[role], ROLE_MSGTYPES[role], stamp_ns, log_ns,
                            "world", lambda: odometry_block(
                                world_n(_arr(p, n, (3,), f"{role} p"), c),
                                quat_n(_arr(R, n, (3, 3), f"{role} R"), c),
                                world_n(_arr(v, n, (3,), f"{role} v"), c),
                                body_n(_arr(omega, n, (3,), f"{role} omega"), c)), child)

    def encode_truth_vector(self, role: str, stamp_ns: Any, v: Any,
                            log_ns: Any = None) -> Encoded:
        """n geometry_msgs/Vector3Stamped truths (:meth:`LogWriter.truth_vector`)."""
        if role not in ("truth_d_f", "truth_d_tau", "truth_eta_f"):
            raise UsageError(f"truth_vector role must be truth_d_f, truth_d_tau or truth_eta_f, "
                             f"got {role!r}")
        n = np.shape(stamp_ns)[0]
        c = self._convert
        body = role == "truth_d_tau"
        return self._encode(role, self.topics[role], ROLE_MSGTYPES[role], stamp_ns, log_ns,
                            "body" if body else "world", lambda: (
                                body_n if body else world_n)(_arr(v, n, (3,), f"{role} v"), c))

    def encode_floats(self, topic: str, msgtype: str, stamp_ns: Any, frame_id: str,
                      values: Any, log_ns: Any = None, child_frame_id: str = "") -> Encoded:
        """n header + float64-block messages (:meth:`LogWriter.floats`): ``values`` (n, k) in
        field order, already in the log's frames (no conversion, no effects)."""
        if msgtype not in FLOAT_LAYOUT:
            raise LogWriteError(f"{msgtype} has no fast layout; use generic()")
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise UsageError(f"topic must start with '/', got {topic!r}")
        effects, self.effects = self.effects, None
        try:
            n = np.shape(stamp_ns)[0]
            return self._encode(topic, topic, msgtype, stamp_ns, log_ns, frame_id,
                                _arr(values, n, (FLOAT_LAYOUT[msgtype],), f"{msgtype} values"),
                                child_frame_id)
        finally:
            self.effects = effects

    # -- queueing -------------------------------------------------------------------------------
    def push_encoded(self, parts: Sequence[tuple[Encoded, np.ndarray]]) -> None:
        """Queue encoded blocks as if their messages were pushed one by one in the order of
        ``keys`` (one int per message of each block; ties in the order of ``parts``), then
        written by the reorder rule: the same file as the per-message role methods called in
        that order. A topic's channel is registered where its first message was pushed."""
        parts = [(e, _keys(e, k)) for e, k in parts if len(e)]
        if not parts:
            return
        if self._closed:
            raise LogWriteError("writer is closed", path=self.path)
        keys = np.concatenate([k for _, k in parts])
        order = np.argsort(keys, kind="stable")
        part_of = np.concatenate([np.full(len(e), i) for i, (e, _) in enumerate(parts)])[order]
        idx = np.concatenate([np.arange(len(e)) for e, _ in parts])[order]
        log_new = np.concatenate([e.log_ns for e, _ in parts])[order]
        n = log_new.shape[0]
        heap = self._heap
        log_old = np.array([h[0] for h in heap], dtype=np.int64)
        p_new, p_old = write_steps(log_new, log_old, self._max_log_ns, self._window_ns)
        seq0 = self._push_seq
        self._push_seq += n
        self.stats.payload_bytes += sum(len(e.data) for e, _ in parts)
        self._max_log_ns = max(self._max_log_ns, int(log_new.max()))
        # the first push of each topic not registered yet: its channel is added at that step
        regs: list[tuple[int, str, str]] = []
        for i, (e, _) in enumerate(parts):
            if e.topic not in self._conns and all(r[1] != e.topic for r in regs):
                first = int(np.flatnonzero(part_of == i)[0])
                regs.append((first, e.topic, e.msgtype))
        regs.sort()
        # written in this batch: by (push step, log time, push order)
        steps = np.concatenate([p_old, p_new])
        logs = np.concatenate([log_old, log_new])
        pseq = np.concatenate([np.array([h[1] for h in heap], dtype=np.int64),
                               seq0 + np.arange(n)])
        wr = np.flatnonzero(steps < n)
        wr = wr[np.lexsort((pseq[wr], logs[wr], steps[wr]))]
        # per message (held ones first, then the new in push order): its topic's number
        n_old = len(heap)
        names = sorted({h[2] for h in heap} | {e.topic for e, _ in parts})
        tnum = {t: i for i, t in enumerate(names)}
        tid = np.concatenate([np.array([tnum[h[2]] for h in heap], dtype=np.int64),
                              np.array([tnum[e.topic] for e, _ in parts],
                                       dtype=np.int64)[part_of]])

        def datas(js: np.ndarray) -> np.ndarray:
            """The bytes of messages js (held: from the heap's tuples; new: cut from their
            block), as an object array in the order of js."""
            out = np.empty(js.shape[0], dtype=object)
            old = js < n_old
            out[old] = [heap[j][3] for j in js[old].tolist()]
            new = js - n_old
            for i, (e, _) in enumerate(parts):
                sel = np.flatnonzero(~old & (part_of[np.maximum(new, 0)] == i))
                if sel.size:
                    d, z = e.data, e.size
                    rows = idx[new[sel]].tolist()
                    out[sel] = ([d[r * z:(r + 1) * z] for r in rows] if e.offsets is None
                                else [e.record(r) for r in rows])
            return out

        # the written messages in order: log times, the late ones (a log time below the
        # newest written before it), the per-topic sequence numbers and counts
        lts = logs[wr]
        tw = tid[wr]
        last = self._last_written_ns
        if lts.shape[0]:
            prev = np.maximum.accumulate(np.concatenate([[last], lts]))
            for k in np.flatnonzero(lts < prev[:-1]).tolist():
                self._late(names[int(tw[k])], int(lts[k]))
            self._last_written_ns = int(prev[-1])
        seqs = np.empty(lts.shape[0], dtype=np.int64)
        seq, written = self._seq, self.stats.written
        for t in np.unique(tw).tolist():
            m = tw == t
            c = int(m.sum())
            seqs[m] = seq[names[t]] + np.arange(c)
            seq[names[t]] += c
            written[names[t]] += c
        data_w = datas(wr)
        # the channels registered where their first message was pushed: the writes before
        # that push step first
        cuts = [int(np.searchsorted(steps[wr], reg[0], side="left")) for reg in regs]
        a = 0
        for cut, reg in [*zip(cuts, regs, strict=True), (lts.shape[0], None)]:
            if cut > a:
                conn_of = np.empty(len(names), dtype=object)
                conn_of[:] = [self._conns[t][0] if t in self._conns else None for t in names]
                for b0 in range(a, cut, _BATCH):
                    b1 = min(cut, b0 + _BATCH)
                    self._backend.write_block(conn_of[tw[b0:b1]].tolist(), lts[b0:b1],
                                              seqs[b0:b1], data_w[b0:b1].tolist())
            if reg is not None:
                self._connection(reg[1], reg[2])
            a = max(a, cut)
        # the rest is held: (log time, push order, topic, bytes), a sorted list is a heap
        hj = np.flatnonzero(steps >= n)
        hj = hj[np.lexsort((pseq[hj], logs[hj]))]
        self._heap = list(zip(logs[hj].tolist(), pseq[hj].tolist(),
                              [names[t] for t in tid[hj].tolist()], datas(hj).tolist(),
                              strict=True))
