"""The accumulators of one pass over a log (quadlog.bagio.reader.Log._gather): each role's
messages gathered as rows, then turned into its stream (``finish``), with the stamp policy
(receive order, header stamps running backwards dropped, stamp order). ``log`` arguments are a
quadlog.bagio.reader.Log (typed loosely: the reader imports this module, not the other way)."""

from __future__ import annotations

import math
from array import array
from typing import Any

import numpy as np

from quadlog._spill import allocator
from quadlog.bagio import decode as dec
from quadlog.bagio.streams import CameraInfoStream
from quadlog.bagio.timing import diagnose
from quadlog.config import VehicleConfig
from quadlog.errors import DataLoss, LogReadError
from quadlog.geometry import so3

_BLOCK = 8192  # rows gathered before stacking into a numpy block


def _attr(m: Any, *names: str) -> Any:
    for n in names:
        if hasattr(m, n):
            return getattr(m, n)
    raise AttributeError(names[0])


def _quat_rows_to_R(q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw -> (N, 3, 3); zero or non-finite quaternions give NaN matrices."""
    q = np.asarray(q_xyzw, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # garbage values become NaN rows
        n = np.linalg.norm(q, axis=1)
    ok = np.isfinite(n) & (n > 1e-12)
    if ok.all():  # the usual case: no NaN-filled copy to scatter into (memory, long logs)
        return so3.quat_xyzw_to_matrix(q)
    R = np.full((q.shape[0], 3, 3), np.nan)
    if ok.any():
        R[ok] = so3.quat_xyzw_to_matrix(q[ok])
    return R


def _generic_row_decoder(msgtype: str, decode: Any, log: Any = None,
                         role: str = "") -> tuple[str, Any]:
    """(kind, bytes -> row) for types without a fast decoder (PX4 uORB messages, mavros'
    AttitudeTarget: its thrust for the command role, its body rates for rate_setpoint)."""
    if msgtype in ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"):
        return "pose", TfPairDecoder(decode, *log.frame_pairs[role])
    if msgtype == "mavros_msgs/msg/AttitudeTarget" and role == "rate_setpoint":
        def att_rates(b: Any) -> tuple[float, ...]:
            m = decode(b)
            st = m.header.stamp
            br = m.body_rate
            return (int(st.sec), int(_attr(st, "nanosec", "nsec")), float(br.x), float(br.y),
                    float(br.z))
        return "vector", att_rates
    if msgtype == "mavros_msgs/msg/AttitudeTarget":
        # normalised thrust in [0, 1] -> f [N] (the log's thrust_scale); written as a wrench
        # row whose force.z is the thrust along body up (FLU), or -f in a ned_frd log; the
        # message carries body rates, not torque: NaN (not compared)
        scale = log.vehicle.thrust_scale if log is not None else VehicleConfig().thrust_scale
        sign = 1.0 if log is None or log.frames == "enu_flu" else -1.0

        def att_target(b: Any) -> tuple[float, ...]:
            m = decode(b)
            st = m.header.stamp
            return (int(st.sec), int(_attr(st, "nanosec", "nsec")), 0.0, 0.0,
                    sign * float(m.thrust) * scale, math.nan, math.nan, math.nan)
        return "wrench", att_target
    if msgtype == "px4_msgs/msg/VehicleThrustSetpoint":
        # normalised thrust along body z (FRD: up is -z), as a wrench row in the log's
        # ned_frd frames (force.z = -f, see Log._fields); torque NaN (a separate topic)
        scale = log.vehicle.thrust_scale if log is not None else VehicleConfig().thrust_scale

        def thrust_sp(b: Any) -> tuple[float, ...]:
            m = decode(b)
            us = int(m.timestamp)
            return (us // 1_000_000, (us % 1_000_000) * 1000, 0.0, 0.0,
                    float(m.xyz[2]) * scale, math.nan, math.nan, math.nan)
        return "wrench", thrust_sp
    if msgtype == "px4_msgs/msg/VehicleOdometry":
        def odom(b: Any) -> tuple[float, ...]:
            m = decode(b)
            us = int(m.timestamp)
            w, x, y, z = (float(v) for v in m.q)
            return (us // 1_000_000, (us % 1_000_000) * 1000, *map(float, m.position),
                    x, y, z, w, *map(float, m.velocity), *map(float, m.angular_velocity))
        return "odom", odom
    if msgtype == "px4_msgs/msg/VehicleAttitude":
        def att(b: Any) -> tuple[float, ...]:
            m = decode(b)
            us = int(m.timestamp)
            w, x, y, z = (float(v) for v in m.q)
            return (us // 1_000_000, (us % 1_000_000) * 1000, math.nan, math.nan, math.nan,
                    x, y, z, w)
        return "pose", att
    raise LogReadError(f"no reader for message type {msgtype}")


class TfPairDecoder:
    """bytes -> the pose row (sec, nsec, translation(3), rotation xyzw(4)) of the transform
    ``parent > child`` in one tf message (its transform's own header stamp), or None when the
    message holds no such transform (a tf tree carries many frame pairs). Frame names compare
    without leading slashes (ROS1's "/world" is "world"). ``seen``: the pairs met (at most 50),
    to name them when the wanted one never comes."""

    def __init__(self, decode: Any, parent: str, child: str) -> None:
        self.decode, self.parent, self.child = decode, parent, child
        self.seen: set[str] = set()

    def __call__(self, b: bytes | memoryview) -> tuple[float, ...] | None:
        m = self.decode(b)
        for tr in m.transforms:
            par = str(tr.header.frame_id).lstrip("/")
            chi = str(tr.child_frame_id).lstrip("/")
            if par == self.parent and chi == self.child:
                st = tr.header.stamp
                t, q = tr.transform.translation, tr.transform.rotation
                return (int(st.sec), int(_attr(st, "nanosec", "nsec")), float(t.x), float(t.y),
                        float(t.z), float(q.x), float(q.y), float(q.z), float(q.w))
            if len(self.seen) < 50:
                self.seen.add(f"{par}>{chi}")
        return None


class _RoleRows:
    """One role's messages gathered during a pass (``Log._gather``), turned into its stream by
    ``finish``. ``add`` takes one raw message; ``add_batch`` the role's messages of a ROS1 chunk
    batch (``sel`` selects them), by default message by message as ``iter_raw`` yields them."""

    def __init__(self, log: Any, role: str, topic: str) -> None:
        self.log, self.role, self.topic = log, role, topic
        cs = log._conns[topic]
        self.c0 = cs[0]
        self.gids = {c.gid for c in cs}

    def add(self, t: int, data: bytes | memoryview) -> None:
        raise NotImplementedError

    def add_batch(self, b: Any, sel: np.ndarray) -> None:
        data = b.data
        for t, s, e in zip(b.log_ns[sel].tolist(), b.start[sel].tolist(), b.end[sel].tolist(),
                           strict=True):
            self.add(t, data[s:e])

    def finish(self, stamps: str) -> Any:
        raise NotImplementedError


class _ScalarRows(_RoleRows):
    """Scalar roles: fixed-layout (or generic PX4) row decoders, rows stacked in blocks."""

    def __init__(self, log: Any, role: str, topic: str, spill: Any = None) -> None:
        super().__init__(log, role, topic)
        self.spill = spill
        self.alloc = allocator(spill)
        c0 = self.c0
        self.fast = dec.make_fast_decoder(c0.msgtype, c0.encoding)
        if self.fast is not None:
            self.kind, self.decoder = dec.KIND_OF_TYPE[c0.msgtype], self.fast
        else:
            assert log._registry is not None
            self.kind, self.decoder = _generic_row_decoder(
                c0.msgtype, log._registry.decoder(c0.msgtype, c0.encoding), log, role)
        self.width = 2 + dec.KIND_WIDTH[self.kind]
        # chunk batches (indexed ROS1 bags, MCAP with a summary) of a fast type: numpy decoding
        self.bulk = (dec.bulk_decode_ros1 if c0.encoding == "ros1" else dec.bulk_decode_cdr
                     ) if self.fast is not None and c0.encoding in ("ros1", "cdr") else None
        self.rows: list[tuple[float, ...]] = []
        self.logt = array("q")
        self.skipped = 0
        self.seen = 0  # messages of the topic met in the pass
        # rows are converted to the stream's arrays a batch at a time (Log._fields), straight
        # into arrays sized by the index's message count (grown if the count was short): the
        # raw rows are never held whole, nor thousands of per-chunk blocks and their
        # concatenation (two copies at the end of a pass, and the freed blocks stayed in the
        # heap)
        self._out: dict[str, np.ndarray] | None = None
        self._hdr = self._logt = np.zeros(0, dtype=np.int64)
        self._nbuf = 0
        # (a count from a damaged index can be anything: never more rows than the file could
        # hold at 16 bytes a message)
        size = int(getattr(log, "size_bytes", 0) or 0) or (1 << 30)
        self._expect = min(int(sum(c.count or 0 for c in log._conns[topic])), size // 16)
        # the role must be buildable from this kind of message (LogReadError before the pass)
        self._empty = log._fields(role, topic, self.kind,
                                  np.zeros((0, self.width - 2), dtype=np.float64))

    def _put(self, M: np.ndarray, lt: np.ndarray) -> None:
        """Raw rows (sec, nsec, values...) and their log times, converted and stored."""
        n, k = self._nbuf, M.shape[0]
        if k == 0:
            return
        fields = self.log._fields(self.role, self.topic, self.kind, M[:, 2:])
        # every row starts with (sec, nsec): the header stamp, or PX4's timestamp [us]
        hdr = M[:, 0].astype(np.int64) * 1_000_000_000 + M[:, 1].astype(np.int64)
        if self._out is None or n + k > self._hdr.shape[0]:
            cap = max(self._expect, 2 * n + k, 1024) if self._out is None else 2 * (n + k)
            alloc = self.alloc
            out = {f: alloc((cap,) + v.shape[1:], dtype=v.dtype) for f, v in fields.items()}
            H, L = alloc(cap, dtype=np.int64), alloc(cap, dtype=np.int64)
            if self._out is not None:
                for f, v in self._out.items():
                    out[f][:n] = v[:n]
                H[:n], L[:n] = self._hdr[:n], self._logt[:n]
            self._out, self._hdr, self._logt = out, H, L
        for f, v in fields.items():
            self._out[f][n:n + k] = v
        self._hdr[n:n + k] = hdr
        self._logt[n:n + k] = lt
        self._nbuf = n + k
        if self.spill is not None:
            self.spill.touch(16 * k + sum(v.nbytes for v in fields.values()))

    def add(self, t: int, data: bytes | memoryview) -> None:
        self.seen += 1
        try:
            row = self.decoder(data)
        except Exception:  # noqa: BLE001 - a malformed message is skipped and counted
            self.skipped += 1
            return
        if row is None:  # a tf message without the role's frame pair
            return
        self.rows.append(row)
        self.logt.append(t)
        if len(self.rows) >= _BLOCK:
            self._flush()

    def _flush(self) -> None:
        if self.rows:
            self._put(np.array(self.rows, dtype=np.float64),
                      np.frombuffer(self.logt, dtype=np.int64))
            self.rows, self.logt = [], array("q")

    def add_batch(self, b: Any, sel: np.ndarray) -> None:
        if self.bulk is None:
            super().add_batch(b, sel)
            return
        # decode the chunk's messages of this role at once with numpy
        self.seen += int(np.count_nonzero(sel))
        R, ok = self.bulk(self.c0.msgtype, b.data, b.start[sel], b.end[sel])
        lt = b.log_ns[sel]
        if not ok.all():
            self.skipped += int((~ok).sum())
            R, lt = R[ok], lt[ok]
        self._put(R, lt)

    def finish(self, stamps: str) -> Any:
        log, topic, role = self.log, self.topic, self.role
        self._flush()
        if self.skipped:
            log._warn(DataLoss(f"{topic}: {self.skipped} malformed messages skipped"))
        if self.seen < self._expect and any(isinstance(w, DataLoss) for w in log.warnings):
            # the index counted messages that the damaged part held
            log._warn(DataLoss(f"{topic}: {self.seen} of its {self._expect} messages (per the "
                               f"index) read; {self._expect - self.seen} lost to the damage"))
        n = self._nbuf
        if n == 0 and isinstance(self.decoder, TfPairDecoder):
            d = self.decoder
            seen = ", ".join(sorted(d.seen)) or "none"
            raise LogReadError(f"role {role}: {topic} holds no transform {d.parent}>{d.child} "
                               f"(the frame pairs it holds: {seen}); name one of them, e.g. "
                               f"--topic {role}={topic}:PARENT>CHILD", path=log.path)
        out = self._out if self._out is not None else self._empty
        fields = {f: v[:n] for f, v in out.items()}
        log_ns, hdr = self._logt[:n], self._hdr[:n]
        self._out, self._nbuf = None, 0
        self._hdr = self._logt = np.zeros(0, dtype=np.int64)
        alloc = self.alloc
        order = _sort_perm(log_ns)  # receive order
        log_ns = _take(log_ns, order, alloc)
        header_ns = _take(hdr, order, alloc)
        diag = diagnose(header_ns, source="header" if self.fast is not None or isinstance(
            self.decoder, TfPairDecoder) else "px4")
        log.topics[topic].stamps = diag
        base = header_ns if stamps == "header" else log_ns
        stamp_ns = alloc(n, dtype=np.int64)
        np.add(base, log._offset_ns(topic, role), out=stamp_ns)
        srt = _sort_perm(stamp_ns)
        if srt is not None and stamps == "header" and getattr(log, "backwards", "drop") == "drop":
            # a message whose header stamp runs backwards against the messages around it in
            # receive order is out of order: dropped with a note, not sorted into the past
            # (10 state messages stamped 0.5 s early had replaced the correct ones there)
            keep = _in_order(stamp_ns)
            if not keep.all():
                sel = np.flatnonzero(keep)
                n_drop = int(n - sel.size)
                log.backwards_dropped[role] = log.backwards_dropped.get(role, 0) + n_drop
                log._warn(f"{topic}: {n_drop} messages whose header stamp runs backwards "
                          "against the messages around them (in log-time order) dropped as "
                          "out of order")
                order = sel if order is None else order[sel]
                stamp_ns, log_ns, header_ns = stamp_ns[sel], log_ns[sel], header_ns[sel]
                srt = _sort_perm(stamp_ns)  # what the transport reordered is sorted as before
        # the rows are permuted once (receive order, then stamp order, composed), and not at
        # all when already in order: the transient memory is one field's copy at most
        perm = order if srt is None else srt if order is None else order[srt]
        for f in fields:
            fields[f] = _take(fields[f], perm, alloc)
        stream = log._build(role, topic, _take(stamp_ns, srt, alloc), _take(log_ns, srt, alloc),
                            _take(header_ns, srt, alloc), fields, diag)
        if self.spill is not None:
            self.spill.release()
        return stream


#: a header stamp further than this behind (or ahead of) its in-order neighbours in receive
#: order is a wrong stamp, not transport reordering [ns] (at least; or 10 periods of the topic)
BACKWARDS_TOL_NS = 50_000_000


def _in_order(a: np.ndarray, tol_ns: int | None = None) -> np.ndarray:
    """Mask of the samples of ``a`` (header stamps in receive order) that are in order: the
    longest non-decreasing run of stamps, plus the samples outside it whose stamp lies within
    ``tol_ns`` of their in-order neighbours (messages reordered by the transport, sorted into
    place as before). The others run backwards (or far ahead) against their neighbours: a sample
    stamped 0.5 s early is dropped, and one sample stamped far ahead drops only itself, not every
    sample after it. ``tol_ns`` None: BACKWARDS_TOL_NS or 10 median periods, the larger."""
    keep = _longest_run(a)
    if keep.all():
        return keep
    if tol_ns is None:
        d = np.diff(np.sort(a))
        d = d[d > 0]
        tol_ns = max(BACKWARDS_TOL_NS, int(10 * np.median(d)) if d.size else 0)
    lo, hi = np.iinfo(np.int64).min // 4, np.iinfo(np.int64).max // 4
    before = np.maximum.accumulate(np.where(keep, a, lo))  # newest in-order stamp so far
    after = np.minimum.accumulate(np.where(keep, a, hi)[::-1])[::-1]  # oldest one to come
    near = (a >= before - tol_ns) & (a <= after + tol_ns)
    return keep | near


def _longest_run(a: np.ndarray) -> np.ndarray:
    """Mask of a longest non-decreasing subsequence of ``a``."""
    import bisect

    vals = a.tolist()
    tails: list[int] = []  # smallest tail value of a run of each length
    tail_i: list[int] = []
    prev = [-1] * len(vals)
    for i, v in enumerate(vals):
        j = bisect.bisect_right(tails, v)
        if j == len(tails):
            tails.append(v)
            tail_i.append(i)
        else:
            tails[j] = v
            tail_i[j] = i
        prev[i] = tail_i[j - 1] if j else -1
    keep = np.zeros(len(vals), dtype=bool)
    k = tail_i[-1] if tail_i else -1
    while k >= 0:
        keep[k] = True
        k = prev[k]
    return keep


def _sort_perm(a: np.ndarray) -> np.ndarray | None:
    """The stable sort order of ``a``; None when ``a`` is already sorted (no copy needed)."""
    if a.size < 2 or bool((a[1:] >= a[:-1]).all()):
        return None
    return np.argsort(a, kind="stable")


def _take(a: np.ndarray, perm: np.ndarray | None, alloc: Any) -> np.ndarray:
    """``a[perm]`` (rows) in an array from ``alloc``; ``a`` itself when ``perm`` is None."""
    if perm is None:
        return a
    out = alloc((len(perm), *a.shape[1:]), dtype=a.dtype)
    np.take(a, perm, axis=0, out=out)
    return out


def _camera_info_row(decode: Any, data: bytes | memoryview
                     ) -> tuple[np.ndarray, np.ndarray, int, int, int] | None:
    """(K 3x3, D (5,), width, height, header stamp [ns]) of one serialized CameraInfo, or None
    when it is malformed."""
    try:
        m = decode(data)
        # a copy: the decoded array is a view into the message's chunk, and holding one view
        # per message kept every decompressed chunk of the log alive
        K = np.array(_attr(m, "K", "k"), dtype=float).reshape(3, 3)
        D = np.zeros(5)
        d = np.asarray(_attr(m, "D", "d"), dtype=float).ravel()[:5]
        D[: d.size] = d
        st = m.header.stamp
        hdr = int(st.sec) * 1_000_000_000 + int(_attr(st, "nanosec", "nsec"))
        return K, D, int(m.width), int(m.height), hdr
    except Exception:  # noqa: BLE001 - a malformed message is skipped
        return None


def _fan_out(accs: list[_RoleRows]) -> Any:
    """One message to several roles mapped to the same topic."""
    adds = [a.add for a in accs]

    def add(t: int, data: bytes | memoryview) -> None:
        for f in adds:
            f(t, data)
    return add


class _CameraInfoRows(_RoleRows):
    """sensor_msgs/CameraInfo, decoded generically (rosbags)."""

    def __init__(self, log: Any, role: str, topic: str) -> None:
        super().__init__(log, role, topic)
        assert log._registry is not None
        self.decode = log._registry.decoder(self.c0.msgtype, self.c0.encoding)
        self.got: list[tuple[np.ndarray, np.ndarray, int, int, int]] = []
        self.logs: list[int] = []

    def add(self, t: int, data: bytes | memoryview) -> None:
        row = _camera_info_row(self.decode, data)
        if row is not None:
            self.got.append(row)
            self.logs.append(t)

    def finish(self, stamps: str) -> CameraInfoStream:
        got = self.got
        header_ns = np.array([r[4] for r in got], dtype=np.int64)
        log_ns = np.array(self.logs, dtype=np.int64)
        base = (header_ns if stamps == "header" else log_ns) + self.log._offset_ns(
            self.topic, "camera_info")
        o = np.argsort(base, kind="stable")
        return CameraInfoStream(
            stamp_ns=base[o], log_ns=log_ns[o], header_ns=header_ns[o], topic=self.topic,
            role="camera_info", diagnostics=diagnose(header_ns),
            K=np.array([r[0] for r in got]).reshape(-1, 3, 3)[o],
            D=np.array([r[1] for r in got]).reshape(-1, 5)[o],
            width=np.array([r[2] for r in got], dtype=np.int64)[o],
            height=np.array([r[3] for r in got], dtype=np.int64)[o])


class _UlogRows(_RoleRows):
    """A role of a PX4 ULog: built from pyulog's arrays (quadlog.bagio.ulog_roles.role_arrays), not
    from a pass over raw messages (``gids`` is empty, so ``_gather`` skips it)."""

    def __init__(self, log: Any, role: str, topic: str) -> None:
        super().__init__(log, role, topic)
        self.gids = set()

    def add(self, t: int, data: bytes | memoryview) -> None:  # pragma: no cover - no pass
        pass

    def finish(self, stamps: str) -> Any:
        from quadlog.bagio.ulog import UlogSource
        from quadlog.bagio.ulog_roles import role_arrays

        log, role, topic = self.log, self.role, self.topic
        src = log._src
        assert isinstance(src, UlogSource)
        try:
            t, fields, notes = role_arrays(src, role, topic, (log.vehicle.thrust_scale,
                                                              log.vehicle.torque_scale))
        except (KeyError, ValueError) as err:
            raise LogReadError(f"topic {topic}: role {role} cannot be read ({err})",
                               path=log.path) from None
        for n in notes:
            log._note(n)
        diag = diagnose(t, source="px4")
        log.topics[topic].stamps = diag
        stamp_ns = t + log._offset_ns(topic, role)
        return log._build(role, topic, stamp_ns, t.copy(), t.copy(), fields, diag)
