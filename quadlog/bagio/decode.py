"""Message decoding: fast fixed-layout decoders for the hot types, rosbags for everything else.

The hot types (Imu, PoseStamped, PoseWithCovarianceStamped, WrenchStamped, TwistStamped,
Vector3Stamped, Odometry, TransformStamped) are a std_msgs/Header followed by float64 blocks,
so after the header's frame_id string (and Odometry's or TransformStamped's child_frame_id)
their layout is fixed; ``struct.unpack_from`` at the right offset decodes one
in about a microsecond, in both ROS1 serialisation and CDR (ROS2, with its 8-byte alignment of
float64 relative to the end of the 4-byte encapsulation header). ``bulk_decode_ros1`` and
``bulk_decode_cdr`` decode a whole chunk's messages of one such type with numpy, row for row
bit-identical to the per-message decoders. Other types go through rosbags'
generated deserialisers (measured about 2x faster than mcap_ros2 on small CDR messages), with types
registered from the log's embedded definitions; types without definitions fall back to rosbags'
bundled ROS1 Noetic / ROS2 stores.

Every fast decoder returns ``(sec, nsec, v0, v1, ...)`` (floats) for one "kind":
- ``pose``: p(3), q xyzw(4)
- ``imu``: q xyzw(4), omega(3), accel(3)
- ``wrench``: force(3), torque(3)
- ``twist``: linear(3), angular(3)
- ``vector``: v(3)
- ``odom``: p(3), q xyzw(4), linear(3), angular(3)
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

#: normalised msgtype -> kind of row its fast decoder returns
KIND_OF_TYPE = {
    "sensor_msgs/msg/Imu": "imu",
    "geometry_msgs/msg/PoseStamped": "pose",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose",
    "geometry_msgs/msg/WrenchStamped": "wrench",
    "geometry_msgs/msg/TwistStamped": "twist",
    "geometry_msgs/msg/Vector3Stamped": "vector",
    "nav_msgs/msg/Odometry": "odom",
    "geometry_msgs/msg/TransformStamped": "pose",  # translation(3), rotation xyzw(4)
}

#: types whose header is followed by a child_frame_id string before the float64 body
_CHILD_FRAME = frozenset({"nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped"})

#: number of float values after (sec, nsec) per kind
KIND_WIDTH = {"pose": 7, "imu": 10, "wrench": 6, "twist": 6, "vector": 3, "odom": 13}

# bodies after the header (ROS1 and CDR share them once aligned; only the endianness differs)
_BODY = {
    "sensor_msgs/msg/Imu": "4d72x3d72x3d",  # orientation, cov, angular_velocity, cov, accel
    "geometry_msgs/msg/PoseStamped": "7d",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "7d",
    "geometry_msgs/msg/WrenchStamped": "6d",
    "geometry_msgs/msg/TwistStamped": "6d",
    "geometry_msgs/msg/Vector3Stamped": "3d",
    "nav_msgs/msg/Odometry": "7d288x6d",  # pose, cov(36), twist; after child_frame_id
    "geometry_msgs/msg/TransformStamped": "7d",  # transform; after child_frame_id
}


def normalize_msgtype(name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type' (rosbags' spelling)."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def make_fast_decoder(msgtype: str, encoding: str
                      ) -> Callable[[bytes | memoryview], tuple[float, ...]] | None:
    """The fixed-layout decoder for (normalised type, "ros1"|"cdr"), or None."""
    body = _BODY.get(msgtype)
    if body is None:
        return None
    odom = msgtype in _CHILD_FRAME  # (skip the child_frame_id string)
    if encoding == "ros1":
        st = struct.Struct("<" + body)
        u32 = struct.Struct("<I").unpack_from
        time = struct.Struct("<II").unpack_from
        unpack = st.unpack_from

        if odom:
            def dec_ros1_odom(b: bytes | memoryview) -> tuple[float, ...]:
                (n,) = u32(b, 12)
                o = 16 + n
                (m,) = u32(b, o)
                return time(b, 4) + unpack(b, o + 4 + m)
            return dec_ros1_odom

        def dec_ros1(b: bytes | memoryview) -> tuple[float, ...]:
            (n,) = u32(b, 12)
            return time(b, 4) + unpack(b, 16 + n)
        return dec_ros1

    if encoding == "cdr":
        le = struct.Struct("<" + body).unpack_from
        be = struct.Struct(">" + body).unpack_from
        u32le, u32be = struct.Struct("<I").unpack_from, struct.Struct(">I").unpack_from
        tle, tbe = struct.Struct("<iI").unpack_from, struct.Struct(">iI").unpack_from

        def dec_cdr(b: bytes | memoryview) -> tuple[float, ...]:
            little = b[1] == 1
            u32 = u32le if little else u32be
            # offsets below are relative to the CDR origin (after the 4-byte encapsulation)
            (n,) = u32(b, 12)
            o = 12 + n  # past frame_id (its length includes the NUL)
            if odom:
                o = (o + 3) & ~3
                (m,) = u32(b, 4 + o)
                o += 4 + m
            o = (o + 7) & ~7
            return (tle if little else tbe)(b, 4) + (le if little else be)(b, 4 + o)
        return dec_cdr
    return None


def _double_offsets(body: str) -> np.ndarray:
    """Byte offsets of the float64 fields of a body format like "4d72x3d"."""
    offs: list[int] = []
    pos = 0
    for num, code in re.findall(r"(\d*)([dx])", body):
        k = int(num) if num else 1
        if code == "d":
            offs.extend(pos + 8 * i for i in range(k))
            pos += 8 * k
        else:
            pos += k
    return np.array(offs, dtype=np.int64)


_DOUBLE_BYTES = {t: (_double_offsets(b)[:, None] + np.arange(8)).ravel() for t, b in _BODY.items()}
_BODY_SIZE = {t: struct.calcsize("<" + b) for t, b in _BODY.items()}


def bulk_decode_ros1(msgtype: str, data: bytes, start: np.ndarray, end: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Decode many ROS1-serialised messages of one fast type at once.

    ``data[start[i]:end[i]]`` is message i. Returns (rows (N, 2 + width): sec, nsec, values as
    the per-message decoders give them; ok (N,) bool: False for a message too short for its
    layout, whose row is then garbage). The header's frame_id (and a child_frame_id)
    may differ in length from message to message: the body offsets are computed per message.
    """
    from quadlog.bagio.ros1 import u32_at

    buf = np.frombuffer(data, dtype=np.uint8)
    size = buf.size
    n = start.size
    ok = start + 16 <= end
    s = np.where(ok, start, 0)
    sec = u32_at(buf, s + 4)
    nsec = u32_at(buf, s + 8)
    body = s + 16 + u32_at(buf, s + 12)
    if msgtype in _CHILD_FRAME:
        ok &= body + 4 <= end
        body = np.where(ok, body, 0)
        body = body + 4 + u32_at(buf, np.minimum(body, max(size - 4, 0)))
    ok &= body + _BODY_SIZE[msgtype] <= end
    body = np.where(ok, body, 0)
    idx = body[:, None] + _DOUBLE_BYTES[msgtype][None, :]
    np.minimum(idx, size - 1, out=idx)  # rows of bad messages read garbage, never out of range
    vals = np.ascontiguousarray(buf[idx]).view("<f8").reshape(n, _DOUBLE_BYTES[msgtype].size // 8)
    rows = np.empty((n, 2 + vals.shape[1]))
    rows[:, 0], rows[:, 1], rows[:, 2:] = sec, nsec, vals
    return rows, ok


_DOUBLE_OFFS = {t: _double_offsets(b) for t, b in _BODY.items()}
_B4 = np.arange(4)
_B4_BE = _B4[::-1].copy()


def _u32_endian(buf: np.ndarray, offsets: np.ndarray, little: np.ndarray | None
                ) -> np.ndarray:
    """uint32 at arbitrary byte offsets, little- or big-endian per row (``little`` None: all
    little-endian) -> int64."""
    pat = _B4 if little is None else np.where(little[:, None], _B4, _B4_BE)
    return np.ascontiguousarray(buf[offsets[:, None] + pat]).view("<u4").ravel().astype(np.int64)


def bulk_decode_cdr(msgtype: str, data: bytes | memoryview, start: np.ndarray, end: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Decode many CDR-serialised (ROS2) messages of one fast type at once: the bulk twin of
    ``make_fast_decoder(msgtype, "cdr")``, row for row bit-identical to it.

    ``data[start[i]:end[i]]`` is message i, starting with its 4-byte encapsulation header
    (byte 1 == 1: little-endian, else big-endian, decided per message as the per-message
    decoder does). Offsets follow CDR alignment relative to the end of that header: after the
    header's frame_id (whose length varies per message) a child_frame_id's length is
    4-aligned and the float64 body 8-aligned. Returns (rows (N, 2 + width): sec (int32), nanosec,
    values; ok (N,) bool: False where the per-message decoder raises, i.e. a message too short
    for its layout, whose row is then garbage).
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    size = buf.size
    start = np.asarray(start, dtype=np.int64)
    end = np.asarray(end, dtype=np.int64)
    n = start.size
    rows = np.empty((n, 2 + _DOUBLE_OFFS[msgtype].size))
    if size < 16 or n == 0:  # no message of this buffer can hold a header
        rows[:] = 0.0
        return rows, np.zeros(n, dtype=bool)
    ok = start + 16 <= end  # encapsulation(4) + stamp(8) + frame_id length(4)
    s = np.where(ok, start, 0)
    little_rows = buf[s + 1] == 1
    # the usual case, every message little-endian, indexes without a per-row choice
    little = None if little_rows.all() else little_rows
    sec = _u32_endian(buf, np.minimum(s + 4, max(size - 4, 0)), little)
    sec = np.where(sec >= 2**31, sec - 2**32, sec)  # int32
    nsec = _u32_endian(buf, np.minimum(s + 8, max(size - 4, 0)), little)
    o = 12 + _u32_endian(buf, np.minimum(s + 12, max(size - 4, 0)), little)  # CDR offsets
    if msgtype in _CHILD_FRAME:
        o = (o + 3) & ~3
        ok &= s + 4 + o + 4 <= end
        at = np.where(ok, s + 4 + o, 0)
        o = o + 4 + _u32_endian(buf, np.minimum(at, max(size - 4, 0)), little)
    o = (o + 7) & ~7
    body = s + 4 + o
    ok &= body + _BODY_SIZE[msgtype] <= end
    body = np.where(ok, body, 0)
    offs = _DOUBLE_OFFS[msgtype]
    # byte i of each float64, reversed for big-endian rows, so one little-endian view reads all
    le = _DOUBLE_BYTES[msgtype]
    if little is None:
        idx = body[:, None] + le[None, :]
    else:
        be = (offs[:, None] + np.arange(7, -1, -1)).ravel()
        idx = body[:, None] + np.where(little[:, None], le[None, :], be[None, :])
    np.minimum(idx, size - 1, out=idx)  # rows of bad messages read garbage, never out of range
    vals = np.ascontiguousarray(buf[idx]).view("<f8").reshape(n, offs.size)
    rows[:, 0], rows[:, 1], rows[:, 2:] = sec, nsec, vals
    return rows, ok


# -----------------------------------------------------------------------------------------------
# header stamps (for every topic, during the stamp scan)

def _first_field_type(msgdef: str) -> str | None:
    for line in msgdef.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or line.startswith("==="):
            continue
        if line.startswith("MSG:"):
            return None
        parts = line.split()
        if len(parts) >= 2 and "=" not in parts[1] and "=" not in line.split()[0]:
            return parts[0]
        # a constant (TYPE NAME=VALUE): keep looking
    return None


_HEADER_TYPES = {"Header", "std_msgs/Header", "std_msgs/msg/Header"}
# well-known types that start with a Header (when the log has no definition)
_STAMPED_PREFIXES = ("sensor_msgs/msg/", "geometry_msgs/msg/", "nav_msgs/msg/")


def stamp_kind(msgtype: str, msgdef: str) -> str:
    """How to read a per-message stamp: "header" (std_msgs/Header first), "px4" (PX4 uORB
    ``uint64 timestamp`` [us] first) or "log" (none; the log time is used)."""
    first = _first_field_type(msgdef) if msgdef else None
    if first is None and not msgdef:
        if msgtype in KIND_OF_TYPE or msgtype in ("sensor_msgs/msg/Image",
                                                  "sensor_msgs/msg/CompressedImage",
                                                  "sensor_msgs/msg/CameraInfo"):
            return "header"
        return "log"
    if first in _HEADER_TYPES:
        return "header"
    if msgtype.startswith("px4_msgs/") and first == "uint64":
        for line in msgdef.splitlines():
            s = line.split("#", 1)[0].split()
            if len(s) >= 2 and "=" not in line.split("#", 1)[0]:
                return "px4" if s[1] == "timestamp" else "log"
    return "log"


def make_stamp_reader(kind: str, encoding: str) -> Callable[[bytes | memoryview], int] | None:
    """A function bytes -> stamp_ns for a stamp kind, or None for "log"."""
    if kind == "header":
        if encoding == "ros1":
            t = struct.Struct("<II").unpack_from
            return lambda b: (lambda s: s[0] * 1_000_000_000 + s[1])(t(b, 4))
        if encoding == "cdr":
            tle, tbe = struct.Struct("<iI").unpack_from, struct.Struct(">iI").unpack_from

            def cdr_stamp(b: bytes | memoryview) -> int:
                s, ns = (tle if b[1] == 1 else tbe)(b, 4)
                return s * 1_000_000_000 + ns
            return cdr_stamp
    if kind == "px4" and encoding == "cdr":
        qle, qbe = struct.Struct("<Q").unpack_from, struct.Struct(">Q").unpack_from
        return lambda b: (qle if b[1] == 1 else qbe)(b, 4)[0] * 1000
    return None


# -----------------------------------------------------------------------------------------------
# generic decoding through rosbags

_MSG_SPLIT = re.compile(r"^=+\s*$", re.M)


class TypeRegistry:
    """rosbags typestores for one log: embedded definitions first, bundled stores second."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self._embedded = {"ros1": get_typestore(Stores.EMPTY), "cdr": get_typestore(Stores.EMPTY)}
        self._bundled: dict[str, Any] = {}
        self._stores = Stores
        self._get = get_typestore
        self._where: dict[tuple[str, str], Any] = {}

    def _bundle(self, encoding: str) -> Any:
        if encoding not in self._bundled:
            store = self._stores.ROS1_NOETIC if encoding == "ros1" else self._stores.ROS2_HUMBLE
            self._bundled[encoding] = self._get(store)
        return self._bundled[encoding]

    def prepare(self, msgtype: str, encoding: str, msgdef: str, schema_encoding: str = "") -> str:
        """Make ``msgtype`` decodable; returns "" when it is, else the reason it is not."""
        key = (msgtype, encoding)
        if key in self._where:
            return ""
        if encoding not in ("ros1", "cdr"):
            return f"unsupported serialization format {encoding!r}"
        reason = ""
        if msgdef.strip():
            from rosbags.typesys import get_types_from_idl, get_types_from_msg

            try:
                if schema_encoding == "ros2idl":
                    types = get_types_from_idl(msgdef)
                else:
                    types = get_types_from_msg(msgdef, msgtype)
                store = self._embedded[encoding]
                try:
                    store.register(types)
                except Exception:  # noqa: BLE001 - conflicting duplicate: use a fresh store
                    store = self._get(self._stores.EMPTY)
                    store.register(types)
                self._where[key] = store
                return ""
            except Exception as err:  # noqa: BLE001 - rosbags parse errors of many kinds
                reason = f"its embedded definition does not parse ({type(err).__name__}: {err})"
        bundle = self._bundle(encoding)
        if msgtype in bundle.fielddefs:
            self._where[key] = bundle
            return ""
        return reason or ("no message definition in the log and the type is unknown to the "
                          f"bundled {'ROS1' if encoding == 'ros1' else 'ROS2'} types")

    def decoder(self, msgtype: str, encoding: str) -> Callable[[bytes | memoryview], Any]:
        store = self._where[(msgtype, encoding)]
        if encoding == "ros1":
            return lambda b: store.deserialize_ros1(b, msgtype)
        return lambda b: store.deserialize_cdr(b, msgtype)
