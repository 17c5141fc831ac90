"""Fast serialisers for the fixed-layout, high-rate messages the writer emits.

A rosbags typestore message is a tree of dataclasses that its generated serialiser walks; for
the IMU at 400 Hz, commands at 500 Hz and mocap at 120 Hz that dominated the writer's time.
The messages here are a ``std_msgs/Header`` (plus ``child_frame_id`` for Odometry) followed by
float64 fields only, so their wire form is the header bytes followed by one packed float64
block:

- ROS2 CDR (little endian): 4-byte encapsulation header ``00 01 00 00``; ``int32 sec,
  uint32 nanosec``; strings as ``uint32 length-with-NUL`` + bytes + NUL; every float64
  aligned to 8 bytes relative to the end of the encapsulation header.
- ROS1: ``uint32 seq, uint32 sec, uint32 nsec``; strings as ``uint32 length`` + bytes; no
  padding.

``tests/test_bagio_writer.py`` checks these bytes against rosbags' own serialisers for every
type, both ROS versions and frame ids of every alignment.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import cast

import numpy as np

NS_PER_S = 1_000_000_000

#: message type -> number of float64 values after the header (and child_frame_id), in field
#: order
FLOAT_LAYOUT: dict[str, int] = {
    "geometry_msgs/msg/PoseStamped": 7,  # position xyz, orientation xyzw
    "geometry_msgs/msg/WrenchStamped": 6,  # force xyz, torque xyz
    "geometry_msgs/msg/TwistStamped": 6,  # linear xyz, angular xyz
    "geometry_msgs/msg/Vector3Stamped": 3,
    # orientation xyzw, covariance[9], angular_velocity xyz, covariance[9],
    # linear_acceleration xyz, covariance[9]
    "sensor_msgs/msg/Imu": 37,
    # child_frame_id, pose (position, orientation), covariance[36], twist (linear, angular),
    # covariance[36]
    "nav_msgs/msg/Odometry": 85,
    "geometry_msgs/msg/QuaternionStamped": 4,  # xyzw
    "quadlog_msgs/msg/Float64Stamped": 1,  # data (a stamped scalar, see msgdefs.QUADLOG_MSGS)
    "quadlog_msgs/msg/ControllerState": 33,  # data: float64[33] (a fixed array: no length)
}
HAS_CHILD_FRAME = frozenset({"nav_msgs/msg/Odometry"})


def register_float_layout(msgtype: str, n_floats: int) -> None:
    """Declare a header + ``n_floats`` float64 message type (e.g. the replay overlay's signal
    groups, quadlog.bagio.overlay) so that the writer's fast paths serialise it."""
    if FLOAT_LAYOUT.get(msgtype, n_floats) != n_floats:
        raise ValueError(f"{msgtype} is already declared with {FLOAT_LAYOUT[msgtype]} floats")
    FLOAT_LAYOUT[msgtype] = int(n_floats)

_CDR_ENCAP = b"\x00\x01\x00\x00"


def _cdr_string(s: bytes, offset: int) -> tuple[bytes, int]:
    """CDR string at payload ``offset`` (after the encapsulation header): align 4, length with
    the NUL, bytes, NUL. Returns the bytes and the new offset."""
    pad = (-offset) % 4
    out = b"\x00" * pad + struct.pack("<I", len(s) + 1) + s + b"\x00"
    return out, offset + len(out)


class FastSerializer:
    """Serialise header + float64-block messages for one ROS version (1 or 2)."""

    def __init__(self, ros_version: int) -> None:
        if ros_version not in (1, 2):
            raise ValueError(f"ros_version must be 1 or 2, got {ros_version}")
        self.ros_version = ros_version
        self._mid: dict[tuple[str, str, str], bytes] = {}

    def supports(self, msgtype: str) -> bool:
        return msgtype in FLOAT_LAYOUT

    def _middle(self, msgtype: str, frame_id: str, child_frame_id: str) -> bytes:
        """The bytes between the stamp and the float block (strings and padding): constant
        per (type, frame ids), so cached."""
        key = (msgtype, frame_id, child_frame_id)
        mid = self._mid.get(key)
        if mid is not None:
            return mid
        fid = frame_id.encode()
        cid = child_frame_id.encode()
        if self.ros_version == 1:
            mid = struct.pack("<I", len(fid)) + fid
            if msgtype in HAS_CHILD_FRAME:
                mid += struct.pack("<I", len(cid)) + cid
        else:
            offset = 8  # after sec, nanosec
            mid, offset = _cdr_string(fid, offset)
            if msgtype in HAS_CHILD_FRAME:
                more, offset = _cdr_string(cid, offset)
                mid += more
            mid += b"\x00" * ((-offset) % 8)  # align the first float64
        self._mid[key] = mid
        return mid

    def serialize(self, msgtype: str, stamp_ns: int, frame_id: str, values: Sequence[float],
                  seq: int = 0, child_frame_id: str = "") -> bytes:
        """Wire bytes of ``msgtype`` with header stamp ``stamp_ns`` [ns] (>= 0), ``frame_id``,
        ROS1 ``seq`` and the float64 ``values`` in field order (see :data:`FLOAT_LAYOUT`):
        :meth:`serialize_many` of one message."""
        n = FLOAT_LAYOUT[msgtype]
        if len(values) != n:
            raise ValueError(f"{msgtype} needs {n} float64 values, got {len(values)}")
        data, _ = self.serialize_many(msgtype, np.array([int(stamp_ns)], dtype=np.int64),
                                      frame_id, np.array([values], dtype=np.float64), seq,
                                      child_frame_id)
        return data

    def serialize_many(self, msgtype: str, stamp_ns: np.ndarray, frame_id: str,
                       values: np.ndarray, seq0: int = 0, child_frame_id: str = ""
                       ) -> tuple[bytes, int]:
        """The wire bytes of n messages of ``msgtype`` at once, one fixed-size record each
        (header stamps ``stamp_ns`` (n,) [ns] >= 0, ``frame_id``, ROS1 seq ``seq0``,
        ``seq0 + 1``, ... (mod 2^32), ``values`` (n, k) float64 in field order): built as one
        numpy byte array (n, size) of the header, the constant strings and the float block.
        Returns (the n records concatenated, the record size)."""
        k = FLOAT_LAYOUT[msgtype]
        stamp = np.asarray(stamp_ns, dtype=np.int64).reshape(-1)
        n = stamp.shape[0]
        v = np.ascontiguousarray(values, dtype="<f8")
        if v.shape != (n, k):
            raise ValueError(f"{msgtype} needs {k} float64 values per message, got shape "
                             f"{v.shape}")
        sec, nsec = np.divmod(stamp, NS_PER_S)
        mid = self._middle(msgtype, frame_id, child_frame_id)
        u8 = np.uint8
        if self.ros_version == 1:
            head = 12 + len(mid)
            buf = np.empty((n, head + 8 * k), dtype=u8)
            seqs = (np.arange(n, dtype=np.int64) + int(seq0)) & 0xFFFFFFFF
            buf[:, 0:4] = seqs.astype("<u4").view(u8).reshape(n, 4)
            buf[:, 4:8] = sec.astype("<u4").view(u8).reshape(n, 4)
        else:
            head = len(_CDR_ENCAP) + 8 + len(mid)
            buf = np.empty((n, head + 8 * k), dtype=u8)
            buf[:, 0:4] = np.frombuffer(_CDR_ENCAP, dtype=u8)
            buf[:, 4:8] = sec.astype("<i4").view(u8).reshape(n, 4)
        buf[:, 8:12] = nsec.astype("<u4").view(u8).reshape(n, 4)
        buf[:, 12:head] = np.frombuffer(mid, dtype=u8)
        buf[:, head:] = v.view(u8).reshape(n, 8 * k)
        return buf.tobytes(), head + 8 * k


#: tf2's transform message (a sequence of geometry_msgs/TransformStamped), written by the
#: overlays as /tf so that Foxglove's 3D panel places the bodies
TF_MSGTYPE = "tf2_msgs/msg/TFMessage"


class TfSerializer:
    """ROS2 CDR bytes of ``tf2_msgs/msg/TFMessage``: for each row, one TransformStamped per
    transform present on it (header stamp, parent frame, child frame, translation xyz,
    rotation xyzw). The frame ids are fixed per serialiser, so the layout of each combination
    of present transforms is one ``struct`` format, built once. Checked against rosbags'
    serialiser in tests/test_overlay_tf.py."""

    def __init__(self, parent: str, children: Sequence[str]) -> None:
        self.parent = parent.encode()
        self.children = [c.encode() for c in children]
        self._formats: dict[tuple[int, ...], tuple[struct.Struct, list[bytes]]] = {}

    def _format(self, present: tuple[int, ...]) -> tuple[struct.Struct, list[bytes]]:
        got = self._formats.get(present)
        if got is not None:
            return got
        fmt, consts, off = ["<I"], [], 4  # offsets after the encapsulation header
        for k in present:
            fmt.append("x" * ((-off) % 4) + "iI")
            off += (-off) % 4 + 8
            for s in (self.parent, self.children[k]):
                pad = (-off) % 4
                fmt.append("x" * pad + f"I{len(s) + 1}s")
                off += pad + 4 + len(s) + 1
                consts.append(s + b"\x00")
            pad = (-off) % 8
            fmt.append("x" * pad + "7d")
            off += pad + 56
        got = self._formats[present] = (struct.Struct("".join(fmt)), consts)
        return got

    def serialize(self, stamp_ns: int, transforms: Sequence[Sequence[float] | None]) -> bytes:
        """One message at ``stamp_ns`` [ns] with the transforms (7 floats each, in the order
        of the children; None: that child is not on this row)."""
        present = tuple(k for k, t in enumerate(transforms) if t is not None)
        packer, consts = self._format(present)
        sec, nsec = divmod(int(stamp_ns), NS_PER_S)
        args: list[object] = [len(present)]
        for i, k in enumerate(present):
            args += [sec, nsec, len(consts[2 * i]), consts[2 * i],
                     len(consts[2 * i + 1]), consts[2 * i + 1], *transforms[k]]  # type: ignore[misc]
        return _CDR_ENCAP + packer.pack(*args)

    def rows(self, stamp_ns: np.ndarray, values: Sequence[np.ndarray]) -> list[bytes | None]:
        """One message per row: ``values[k]`` (n, 7) the k-th child's transform per row; a row
        of child k is present when all its 7 values are finite; a row with none is None."""
        stamps = np.asarray(stamp_ns, dtype=np.int64).tolist()
        cols = [np.asarray(v, dtype=np.float64) for v in values]
        oks = [cast("list[bool]", np.isfinite(v).all(axis=1).tolist()) for v in cols]
        lists: list[list[list[float]]] = [v.tolist() for v in cols]
        out: list[bytes | None] = []
        for j, st in enumerate(stamps):
            tfs = [lists[k][j] if oks[k][j] else None for k in range(len(cols))]
            out.append(self.serialize(st, tfs) if any(t is not None for t in tfs) else None)
        return out
