"""Write flight logs in the default layout of ../shared/LOG_FORMAT.md, in three formats.

``LogWriter`` takes everything in the paper's frames (world z down, NED-like; body FRD; ``R``
maps body to world) and writes ROS REP 103 frames (world ENU, body FLU) through
:mod:`quadlog.geometry.so3`; the tag pose stays in the camera optical frame. All values are
written as float64, so a log round-trips bit-exactly apart from the attitude, which is stored
as a quaternion (1 ulp-level error).

Formats
-------
- ``"mcap"``: one ``.mcap`` file, profile ``ros2``, CDR messages with their ``ros2msg`` schemas
  embedded (``mcap.writer.Writer``); chunk compression zstd (default), lz4 or none.
- ``"bag"``: ROS1 Noetic ``.bag`` (``rosbags.rosbag1.Writer``); chunk compression lz4
  (default), bz2 or none.
- ``"ros2"``: rosbag2 folder with MCAP storage and ``metadata.yaml``
  (``rosbags.rosbag2.Writer``, version 9, with its MCAP storage written by ``mcap.writer.Writer``
  so that chunks and summary carry CRCs, :class:`_CrcMcapStorage`); compression zstd (default,
  per MCAP chunk — what rosbag2's storage presets do) or none. Chunk size 1 MiB.

Message order
-------------
The simulator emits sensors in sim-time order per sensor, but different sensors can be a little
out of step (a camera frame is written after its processing delay, a command before the next
IMU sample). The writer therefore keeps a reorder buffer: messages are held in a heap keyed by
log time and written once the newest log time seen is ``reorder_window_s`` past them, and all
at close. Output is thus in non-decreasing log time whenever no message arrives more than the
window late. A later message is still written (every format stays valid: ROS1 chunk records
carry their own time range, MCAP allows unordered messages in a chunk), counted in
``stats.late`` and reported once in ``warnings``.

Imitating a real recording
--------------------------
``effects=RecordingEffects(...)`` adds per-topic clock offsets, Gaussian stamp jitter,
receive latency and dropped messages, drawn from a ``numpy.random.Generator`` (deterministic
per seed). Keys are a topic name, a role name or ``"*"`` (every role except the ``truth_*``
ones, which stay exact so metrics can be checked against them).
"""

from __future__ import annotations

import heapq
import shutil
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from quadlog.bagio.backends import _BACKENDS
from quadlog.bagio.bulk import MAX_STAMP_NS as _MAX_STAMP_NS
from quadlog.bagio.bulk import BulkWriter, Encoded, LogWriteError
from quadlog.bagio.msgdefs import (
    DEFAULT_TOPICS,
    FRAME_IDS,
    NS_PER_S,
    ROLE_MSGTYPES,
    TRUTH_ROLES,
    MsgFactory,
    register_msg_text,
    to_ros1_name,
)
from quadlog.bagio.ros_types import (
    FLOAT_LAYOUT,
    FastSerializer,
)
from quadlog.camera import CameraModel
from quadlog.config import TopicsConfig
from quadlog.errors import UsageError

FORMATS = ("mcap", "bag", "ros2")
IMAGE_ENCODINGS = ("raw", "jpeg", "png")
#: allowed chunk compressions per format; the first is the default
COMPRESSIONS: dict[str, tuple[str, ...]] = {
    "mcap": ("zstd", "lz4", "none"),
    "bag": ("lz4", "bz2", "none"),
    "ros2": ("zstd", "none"),
}
#: file suffix each format's path gets when it has none
SUFFIX = {"mcap": ".mcap", "bag": ".bag", "ros2": ""}



# ---------------------------------------------------------------------------------------------
# recording imperfections


@dataclass
class RecordingEffects:
    """Imperfections of a real recording, applied as messages are written.

    Every mapping is keyed by topic name, role name (``"imu"``, ``"mocap_vehicle"``, ...) or
    ``"*"``; the most specific key wins. ``"*"`` never applies to ``truth_*`` roles.

    - ``clock_offset_s``: constant added to the header stamp (a sensor clock that is off; a
      reader corrects it with ``[topics] clock_offsets_s = {topic = -offset}``).
    - ``stamp_jitter_s``: standard deviation of zero-mean Gaussian noise on the header stamp.
    - ``latency_s``: mean of an exponential delay from the true stamp to the log (receive)
      time, used when the caller does not give ``log_ns``.
    - ``drop_prob``: probability that a message is not written at all.
    """

    clock_offset_s: Mapping[str, float] = field(default_factory=dict)
    stamp_jitter_s: Mapping[str, float] = field(default_factory=dict)
    latency_s: Mapping[str, float] = field(default_factory=dict)
    drop_prob: Mapping[str, float] = field(default_factory=dict)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "rng":
                continue
            for key, val in getattr(self, f.name).items():
                v = float(val)
                bad = (not np.isfinite(v)) or (f.name != "clock_offset_s" and v < 0) or (
                    f.name == "drop_prob" and v > 1)
                if bad:
                    raise UsageError(f"RecordingEffects.{f.name}[{key!r}] = {val} is out of range")

    def _lookup(self, table: Mapping[str, float], topic: str, role: str) -> float:
        if topic in table:
            return float(table[topic])
        if role in table:
            return float(table[role])
        if role == "image_compressed" and "image" in table:  # one camera, either encoding
            return float(table["image"])
        if "*" in table and role not in TRUTH_ROLES:
            return float(table["*"])
        return 0.0

    def apply(self, topic: str, role: str, stamp_ns: int,
              log_ns: int | None) -> tuple[int, int] | None:
        """Return (stamp_ns, log_ns) as recorded, or None when the message is dropped."""
        p = self._lookup(self.drop_prob, topic, role)
        if p > 0.0 and self.rng.random() < p:
            return None
        if log_ns is None:
            lat = self._lookup(self.latency_s, topic, role)
            log_ns = stamp_ns + (int(round(self.rng.exponential(lat) * NS_PER_S)) if lat > 0 else 0)
        off = self._lookup(self.clock_offset_s, topic, role)
        jit = self._lookup(self.stamp_jitter_s, topic, role)
        delta = off + (self.rng.normal(0.0, jit) if jit > 0 else 0.0)
        return max(0, stamp_ns + int(round(delta * NS_PER_S))), log_ns


@dataclass
class WriterStats:
    """What a writer did: messages written and dropped per topic, late (out-of-window)
    messages, and payload bytes serialised."""

    written: Counter = field(default_factory=Counter)
    dropped: Counter = field(default_factory=Counter)
    late: int = 0
    payload_bytes: int = 0

    @property
    def total(self) -> int:
        return sum(self.written.values())


# ---------------------------------------------------------------------------------------------
# input checking


def _ns(value: Any, what: str) -> int:
    """Integer nanoseconds; floats are refused so that seconds are never passed by mistake."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise LogWriteError(f"{what} must be integer nanoseconds, got {value!r}")
    v = int(value)
    if v < 0 or v > _MAX_STAMP_NS:
        raise LogWriteError(f"{what} = {v} ns is outside [0, {_MAX_STAMP_NS}]")
    return v


def _vec3(value: Any, what: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (ValueError, TypeError):
        raise LogWriteError(f"{what} must be a 3-vector, got shape "
                            f"{np.shape(value)}") from None
    return v


def _mat3(value: Any, what: str) -> np.ndarray:
    try:
        R = np.asarray(value, dtype=np.float64).reshape(3, 3)
    except (ValueError, TypeError):
        raise LogWriteError(f"{what} must be a 3x3 matrix, got shape "
                            f"{np.shape(value)}") from None
    return R


def _resolve_topics(topics: TopicsConfig | Mapping[str, str] | None) -> dict[str, str]:
    out = dict(DEFAULT_TOPICS)
    if topics is None:
        return out
    if isinstance(topics, TopicsConfig):
        items = {r: getattr(topics, r) for r in DEFAULT_TOPICS if hasattr(topics, r)}
    else:
        items = dict(topics)
        unknown = sorted(set(items) - set(DEFAULT_TOPICS))
        if unknown:
            raise UsageError(f"unknown topic role(s) {unknown}; known: {sorted(DEFAULT_TOPICS)}")
    for role, name in items.items():
        if name:
            if not isinstance(name, str) or not name.startswith("/"):
                raise UsageError(f"topic for role {role!r} must start with '/', got {name!r}")
            out[role] = name
    return out


# ---------------------------------------------------------------------------------------------


class LogWriter(BulkWriter):
    """Write a flight log in the default topic layout (LOG_FORMAT.md), as a context manager.

    Args:
        path: output file (``mcap``, ``bag``) or folder (``ros2``). Must not exist unless
            ``overwrite`` (a folder is only removed if it is empty or a rosbag2 folder).
        fmt: ``"mcap"`` | ``"bag"`` | ``"ros2"``.
        image_encoding: ``"raw"`` (sensor_msgs/Image mono8 on ``/camera/image_raw``) or
            ``"jpeg"`` / ``"png"`` (sensor_msgs/CompressedImage on
            ``/camera/image_raw/compressed``).
        jpeg_quality: 1..100, for ``"jpeg"``.
        topics: per-role topic overrides: a :class:`TopicsConfig` (its non-empty role fields)
            or a mapping role -> topic (any role, truth roles included). Its ``frames`` field,
            when set, selects the frame convention.
        compression: chunk compression, see :data:`COMPRESSIONS` (None: the format default).
        chunk_size: target uncompressed chunk size [bytes] (mcap and bag).
        frames: ``"enu_flu"`` (default, REP 103) or ``"ned_frd"`` (write the paper's frames
            unconverted, frame ids ``world_ned`` / ``base_link_frd``).
        effects: optional :class:`RecordingEffects` (clock offsets, jitter, latency, drops).
        reorder_window_s: how long [s of log time] messages are held to be written in order.
        overwrite: replace an existing output.
    """

    def __init__(self, path: str | Path, fmt: str = "mcap", image_encoding: str = "raw", *,
                 jpeg_quality: int = 90,
                 topics: TopicsConfig | Mapping[str, str] | None = None,
                 compression: str | None = None, chunk_size: int = 1 << 20,
                 frames: str | None = None, effects: RecordingEffects | None = None,
                 reorder_window_s: float = 1.0, overwrite: bool = False) -> None:
        if fmt not in FORMATS:
            raise UsageError(f"unknown log format {fmt!r}; choose one of {', '.join(FORMATS)}")
        if image_encoding not in IMAGE_ENCODINGS:
            raise UsageError(f"unknown image encoding {image_encoding!r}; choose one of "
                             f"{', '.join(IMAGE_ENCODINGS)}")
        compression = COMPRESSIONS[fmt][0] if compression is None else compression
        if compression not in COMPRESSIONS[fmt]:
            raise UsageError(f"compression {compression!r} is not available for format {fmt!r}; "
                             f"choose one of {', '.join(COMPRESSIONS[fmt])}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise UsageError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
        if int(chunk_size) < 1024:
            raise UsageError(f"chunk_size must be at least 1024 bytes, got {chunk_size}")
        if not reorder_window_s >= 0:
            raise UsageError(f"reorder_window_s must be >= 0, got {reorder_window_s}")
        if frames is None:
            frames = (topics.frames if isinstance(topics, TopicsConfig) and topics.frames
                      else "enu_flu")
        if frames not in FRAME_IDS:
            raise UsageError(f"unknown frames {frames!r}; choose enu_flu or ned_frd")

        self.path = Path(path)
        self.fmt = fmt
        self.image_encoding = image_encoding
        self.jpeg_quality = int(jpeg_quality)
        self.compression = compression
        self.frames = frames
        self.frame_ids = FRAME_IDS[frames]
        self.topics = _resolve_topics(topics)
        self.effects = effects
        self.stats = WriterStats()
        self.warnings: list[str] = []

        self._convert = frames == "enu_flu"
        self._window_ns = int(round(reorder_window_s * NS_PER_S))
        self._heap: list[tuple[int, int, str, bytes]] = []
        self._push_seq = 0
        self._max_log_ns = -1
        self._last_written_ns = -1
        self._conns: dict[str, tuple[Any, str]] = {}  # topic -> (backend handle, msgtype)
        self._seq: Counter = Counter()  # per-topic count of messages written (MCAP sequence)
        self._seq_hdr: dict[str, int] = {}  # per-topic count of headers built (ROS1 seq)
        self._closed = False

        self._prepare_path(overwrite)
        try:
            self._backend = _BACKENDS[fmt](self.path, compression, int(chunk_size))
        except Exception as exc:  # OSError, rosbags' WriterError, ...: one line for the user
            raise LogWriteError(f"cannot create log ({type(exc).__name__}: {exc})",
                                path=self.path) from None
        self._factory = MsgFactory(self._backend.ros_version)
        self._serialize = (self._factory.ts.serialize_ros1 if self._backend.ros_version == 1
                           else self._factory.ts.serialize_cdr)
        # header + float64-block messages (the high-rate ones) bypass the typestore
        self._fast = FastSerializer(self._backend.ros_version)

    # -- lifecycle -------------------------------------------------------------------------
    def _prepare_path(self, overwrite: bool) -> None:
        p = self.path
        if not p.parent.exists():
            raise LogWriteError("parent folder does not exist", path=p)
        if not (p.exists() or p.is_symlink()):
            return
        if not overwrite:
            raise LogWriteError("exists already; not overwriting (--force replaces it)",
                                path=p)
        if p.is_dir():
            # only ever delete something that is plainly a rosbag2 folder (or empty)
            if any(p.iterdir()) and not (p / "metadata.yaml").exists():
                raise LogWriteError("is a folder that is not a rosbag2 log; refusing to delete "
                                    "it", path=p)
            shutil.rmtree(p)
        else:
            p.unlink()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # On an exception the log is still closed properly, so a crashed simulation leaves a
        # valid (truncated) log; a second failure while closing must not mask the first.
        if exc_type is None:
            self.close()
        else:
            try:
                self.close()
            except Exception:  # noqa: BLE001
                pass

    def close(self) -> None:
        """Write everything still buffered and finish the file (index, summary, metadata)."""
        if self._closed:
            return
        self._closed = True
        while self._heap:
            self._write_entry(heapq.heappop(self._heap))
        try:
            self._backend.close()
        except OSError as exc:
            raise LogWriteError(f"cannot finish log: {exc}", path=self.path) from None

    # -- core ----------------------------------------------------------------------------------
    def _times(self, role: str, topic: str, stamp_ns: Any,
               log_ns: Any) -> tuple[int, int] | None:
        s = _ns(stamp_ns, f"{role} stamp_ns")
        lg = None if log_ns is None else _ns(log_ns, f"{role} log_ns")
        if self.effects is not None:
            out = self.effects.apply(topic, role, s, lg)
            if out is None:
                self.stats.dropped[topic] += 1
            return out
        return s, (s if lg is None else lg)

    def _connection(self, topic: str, msgtype: str) -> Any:
        got = self._conns.get(topic)
        if got is None:
            try:
                handle = self._backend.add_connection(topic, msgtype, self._factory)
            except KeyError:
                raise LogWriteError(f"unknown message type {msgtype!r} for {topic}; register it "
                                    "with LogWriter.register_msgdef") from None
            got = self._conns[topic] = (handle, msgtype)
        elif got[1] != msgtype:
            raise LogWriteError(f"topic {topic} already carries {got[1]}, not {msgtype}",
                                path=self.path)
        return got[0]

    def _push(self, topic: str, msgtype: str, msg: Any, log_ns: int) -> None:
        """Serialise a typestore message and queue it."""
        if self._closed:
            raise LogWriteError("writer is closed", path=self.path)
        self._connection(topic, msgtype)
        self._push_bytes(topic, bytes(self._serialize(msg, msgtype)), log_ns)

    def _push_one(self, enc: Encoded) -> None:
        """Queue the message of a one-row :class:`Encoded` (none when the effects dropped it)."""
        if len(enc):
            self._connection(enc.topic, enc.msgtype)
            self._push_bytes(enc.topic, enc.data, int(enc.log_ns[0]))

    def _one_stamp(self, role: str, stamp_ns: Any, log_ns: Any
                   ) -> tuple[np.ndarray, np.ndarray | None]:
        """One message's stamps as (1,) arrays, checked with the per-message wording."""
        s = np.array([_ns(stamp_ns, f"{role} stamp_ns")], dtype=np.int64)
        lg = None if log_ns is None else np.array([_ns(log_ns, f"{role} log_ns")],
                                                  dtype=np.int64)
        return s, lg

    def _push_bytes(self, topic: str, data: bytes, log_ns: int) -> None:
        self.stats.payload_bytes += len(data)
        if log_ns > self._max_log_ns:
            self._max_log_ns = log_ns
        heapq.heappush(self._heap, (log_ns, self._push_seq, topic, data))
        self._push_seq += 1
        limit = self._max_log_ns - self._window_ns
        while self._heap and self._heap[0][0] <= limit:
            self._write_entry(heapq.heappop(self._heap))

    def _late(self, topic: str, log_ns: int) -> None:
        """Count a message written out of log-time order (the first one is warned about)."""
        self.stats.late += 1
        if self.stats.late == 1:
            self.warnings.append(
                f"{topic}: message at log time {log_ns} ns arrived more than the reorder "
                f"window late and was written out of log-time order")

    def _write_entry(self, entry: tuple[int, int, str, bytes]) -> None:
        log_ns, _, topic, data = entry
        if log_ns < self._last_written_ns:
            self._late(topic, log_ns)
        else:
            self._last_written_ns = log_ns
        handle, _ = self._conns[topic]
        self._backend.write(handle, log_ns, data, self._seq[topic])
        self._seq[topic] += 1
        self.stats.written[topic] += 1

    def _header(self, topic: str, stamp_ns: int, frame_key: str) -> Any:
        # ROS1 header.seq: per-topic counter of messages built (dropped ones included, as a
        # real publisher's seq would show the gap)
        seq = self._seq_hdr.get(topic, 0)
        self._seq_hdr[topic] = seq + 1
        return self._factory.header(stamp_ns, self.frame_ids.get(frame_key, frame_key), seq)

    # -- role methods (INTERFACES.md "Logs — Writing"): the bulk encoders (quadlog.bagio.bulk)
    # on one row, so that one message and many give the same bytes
    def imu(self, stamp_ns: int, R: np.ndarray, omega: np.ndarray, accel: np.ndarray,
            log_ns: int | None = None) -> None:
        """sensor_msgs/Imu: orientation = attitude R (body FRD -> world NED) as an ENU/FLU
        quaternion, angular_velocity = body rates Omega [rad/s] (FLU), linear_acceleration =
        specific force [m/s^2] (FLU; +g along body up in hover)."""
        s, lg = self._one_stamp("imu", stamp_ns, log_ns)
        self._push_one(self.encode_imu(s, _mat3(R, "imu R")[None],
                                       _vec3(omega, "imu omega")[None],
                                       _vec3(accel, "imu accel")[None], lg))

    def pose(self, role: str, stamp_ns: int, p: np.ndarray, R: np.ndarray,
             log_ns: int | None = None) -> None:
        """geometry_msgs/PoseStamped of a rigid body in the world frame (mocap): position p [m]
        (NED -> ENU) and attitude R (body FRD -> world NED, written as ENU/FLU)."""
        if role not in ("mocap_vehicle", "mocap_target"):
            raise UsageError(f"pose role must be mocap_vehicle or mocap_target, got {role!r}")
        s, lg = self._one_stamp(role, stamp_ns, log_ns)
        self._push_one(self.encode_pose(role, s, _vec3(p, f"{role} p")[None],
                                        _mat3(R, f"{role} R")[None], lg))

    def tag_pose(self, stamp_ns: int, t_M_C: np.ndarray, R_M_C: np.ndarray,
                 log_ns: int | None = None) -> None:
        """geometry_msgs/PoseStamped of the tag in the camera optical frame (R_M^C, t_M^C [m]);
        no frame conversion (the optical frame is the same in every convention)."""
        s, lg = self._one_stamp("tag_pose", stamp_ns, log_ns)
        self._push_one(self.encode_tag_pose(s, _vec3(t_M_C, "tag_pose t_M_C")[None],
                                            _mat3(R_M_C, "tag_pose R_M_C")[None], lg))

    def command(self, stamp_ns: int, f: float, tau: np.ndarray,
                log_ns: int | None = None) -> None:
        """geometry_msgs/WrenchStamped: force.z = collective thrust f [N] along body up (FLU +z,
        the paper's -z FRD), so positive in hover; torque = tau [N m] (FRD -> FLU). (In ned_frd
        logs force is written as the FRD vector (0, 0, -f).)"""
        s, lg = self._one_stamp("command", stamp_ns, log_ns)
        self._push_one(self.encode_command(s, np.array([float(f)]),
                                           _vec3(tau, "command tau")[None], lg))

    def relative_state(self, stamp_ns: int, s: np.ndarray, e_v: np.ndarray,
                       log_ns: int | None = None) -> None:
        """nav_msgs/Odometry: pose.position = s = p - p_t [m], twist.linear = e_v = v - v_t
        [m/s], both world frame (NED -> ENU); orientation identity, covariances zero."""
        st, lg = self._one_stamp("relative_state", stamp_ns, log_ns)
        self._push_one(self.encode_relative_state(st, _vec3(s, "relative_state s")[None],
                                                  _vec3(e_v, "relative_state e_v")[None], lg))

    def relative_velocity(self, stamp_ns: int, e_v: np.ndarray,
                          log_ns: int | None = None) -> None:
        """geometry_msgs/TwistStamped: twist.linear = e_v [m/s] from optical flow, world frame."""
        s, lg = self._one_stamp("relative_velocity", stamp_ns, log_ns)
        self._push_one(self.encode_relative_velocity(
            s, _vec3(e_v, "relative_velocity e_v")[None], lg))

    def image(self, stamp_ns: int, gray_uint8: np.ndarray, log_ns: int | None = None) -> None:
        """A grey frame (H x W uint8): sensor_msgs/Image mono8, or CompressedImage (format
        "jpeg" / "png", encoded with cv2.imencode) per ``image_encoding``."""
        self._push_one(self.encode_image(stamp_ns, gray_uint8, log_ns))

    def camera_info(self, stamp_ns: int, camera: CameraModel, log_ns: int | None = None) -> None:
        """sensor_msgs/CameraInfo: K, D (plumb_bob), width, height, R = I, P = [K | 0]."""
        self._push_one(self.encode_camera_info(stamp_ns, camera, log_ns))

    def _encoded_one(self, role: str, stamp_ns: Any, log_ns: Any,
                     build: Callable[[str, int], Any]) -> Encoded:
        """One typestore message (``build(topic, stamp) -> msg``) as an :class:`Encoded`
        (none when the effects drop it). The stamps: an int or a (1,) array."""
        topic = self.topics[role]
        msgtype = ROLE_MSGTYPES[role]
        one = np.ndim(stamp_ns) == 1
        t = self._times(role, topic, int(np.asarray(stamp_ns).reshape(-1)[0]) if one
                        else stamp_ns,
                        None if log_ns is None else (int(np.asarray(log_ns).reshape(-1)[0])
                                                     if one else log_ns))
        if t is None:
            return Encoded(topic, msgtype, b"", 0, np.zeros(0, np.int64), np.zeros(0, np.int64))
        if self._closed:
            raise LogWriteError("writer is closed", path=self.path)
        data = bytes(self._serialize(build(topic, t[0]), msgtype))
        return Encoded(topic, msgtype, data, len(data), np.array([t[1]], dtype=np.int64))

    def encode_image(self, stamp_ns: Any, gray_uint8: np.ndarray, log_ns: Any = None
                     ) -> Encoded:
        """:meth:`image` as an :class:`Encoded` message (for :meth:`push_encoded`)."""
        role = "image" if self.image_encoding == "raw" else "image_compressed"
        img = np.asarray(gray_uint8)

        def build(topic: str, stamp: int) -> Any:
            if img.dtype != np.uint8 or img.ndim != 2 or img.size == 0:
                raise LogWriteError(f"image must be a non-empty H x W uint8 array, got "
                                    f"{img.dtype} {img.shape}")
            header = self._header(topic, stamp, "camera")
            if self.image_encoding == "raw":
                return self._factory.image_mono8(header, img)
            # the one encoder, shared with the simulated camera driver (it must detect on
            # exactly the pixels the log stores)
            from quadlog.bagio.images import encode_gray

            try:
                data = encode_gray(img, self.image_encoding, self.jpeg_quality)
            except ValueError as err:
                raise LogWriteError(str(err)) from err
            return self._factory.compressed_image(header, self.image_encoding, data)
        return self._encoded_one(role, stamp_ns, log_ns, build)

    def encode_camera_info(self, stamp_ns: Any, camera: CameraModel, log_ns: Any = None
                           ) -> Encoded:
        """:meth:`camera_info` as an :class:`Encoded` message (for :meth:`push_encoded`)."""
        return self._encoded_one("camera_info", stamp_ns, log_ns, lambda topic, stamp: (
            self._factory.camera_info(self._header(topic, stamp, "camera"), camera.K, camera.D,
                                      camera.width, camera.height, camera.distortion_model)))

    def truth_odom(self, role: str, stamp_ns: int, p: np.ndarray, v: np.ndarray, R: np.ndarray,
                   omega: np.ndarray, log_ns: int | None = None) -> None:
        """Simulator truth as nav_msgs/Odometry: pose = world pose (p [m], R), twist.linear =
        world velocity v [m/s], twist.angular = body rates omega [rad/s]; child_frame_id set.
        (Unlike REP 105 odometry the linear twist is in the world frame, as LOG_FORMAT.md's
        relative state.)"""
        if role not in ("truth_vehicle", "truth_target"):
            raise UsageError(f"truth_odom role must be truth_vehicle or truth_target, got {role!r}")
        s, lg = self._one_stamp(role, stamp_ns, log_ns)
        self._push_one(self.encode_truth_odom(
            role, s, _vec3(p, f"{role} p")[None], _vec3(v, f"{role} v")[None],
            _mat3(R, f"{role} R")[None], _vec3(omega, f"{role} omega")[None], lg))

    def truth_vector(self, role: str, stamp_ns: int, v: np.ndarray,
                     log_ns: int | None = None) -> None:
        """geometry_msgs/Vector3Stamped: truth_d_f (the disturbance d_f of (4b), an
        acceleration [m/s^2], world: d_f enters v' = -f R e3 / m + g e3 + d_f),
        truth_d_tau (torque disturbance [N m], body), truth_eta_f (lumped eta_f [m/s^2], world)."""
        if role not in ("truth_d_f", "truth_d_tau", "truth_eta_f"):
            raise UsageError(f"truth_vector role must be truth_d_f, truth_d_tau or truth_eta_f, "
                             f"got {role!r}")
        s, lg = self._one_stamp(role, stamp_ns, log_ns)
        self._push_one(self.encode_truth_vector(role, s, _vec3(v, f"{role} v")[None], lg))

    # -- escape hatch --------------------------------------------------------------------------
    def register_msgdef(self, msgtype: str, text: str) -> None:
        """Make a custom message type (``pkg/msg/Name`` and its ``.msg`` text, ROS2 spelling)
        available to :meth:`generic`; its schema is embedded like the standard ones."""
        try:
            register_msg_text(msgtype, text)
        except Exception as exc:  # rosbags raises several parser error types
            raise LogWriteError(f"bad message definition for {msgtype}: {exc}") from None

    def generic(self, topic: str, msgtype: str, msg: Any, stamp_ns: int | None = None,
                log_ns: int | None = None, frame_id: str = "") -> None:
        """Write any message: ``msg`` is a typestore instance or a (nested) dict of fields.

        ``msgtype`` is ``pkg/msg/Name`` (``pkg/Name`` is accepted). For a dict without a
        ``header`` on a type that has one, the header is filled from ``stamp_ns`` and
        ``frame_id``. Log time = ``log_ns``, else ``stamp_ns``. No frame conversion is applied
        and recording effects are not (the caller owns the content).
        """
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise UsageError(f"topic must start with '/', got {topic!r}")
        if "/msg/" not in msgtype and msgtype.count("/") == 1:
            msgtype = msgtype.replace("/", "/msg/")
        if stamp_ns is None and log_ns is None:
            raise UsageError(f"{topic}: generic() needs stamp_ns or log_ns")
        s = None if stamp_ns is None else _ns(stamp_ns, f"{topic} stamp_ns")
        lg = s if log_ns is None else _ns(log_ns, f"{topic} log_ns")
        assert lg is not None
        if isinstance(msg, Mapping):
            values = dict(msg)
            fdefs = self._factory.ts.fielddefs.get(msgtype)
            if fdefs is None:
                raise LogWriteError(f"unknown message type {msgtype!r} for {topic}; register it "
                                    "with LogWriter.register_msgdef")
            has_header = any(n == "header" for n, _ in fdefs[1])
            if has_header and "header" not in values:
                values["header"] = self._header(topic, s if s is not None else lg, frame_id)
            try:
                msg = self._factory.from_dict(msgtype, values)
            except (TypeError, ValueError, KeyError) as exc:
                raise LogWriteError(f"{topic}: cannot build {msgtype} from the given fields: "
                                    f"{exc}") from None
        self._push(topic, msgtype, msg, lg)

    def floats(self, topic: str, msgtype: str, stamp_ns: int, frame_id: str,
               values: list[float], log_ns: int | None = None, child_frame_id: str = "") -> None:
        """Fast path for a header + float64-block message (``ros_types.FLOAT_LAYOUT``): the
        ``values`` in field order, already in the log's frames (no conversion, no effects)."""
        if not self._fast.supports(msgtype):
            raise LogWriteError(f"{msgtype} has no fast layout; use generic()")
        s, lg = self._one_stamp(topic, stamp_ns, log_ns)
        self._push_one(self.encode_floats(topic, msgtype, s, frame_id, [values], lg,
                                          child_frame_id))

    def floats_rows(self, topics: Sequence[tuple[str, str, str]], stamp_ns: np.ndarray,
                    log_ns: np.ndarray, values: Sequence[np.ndarray],
                    ok: Sequence[np.ndarray],
                    serialized: Sequence[tuple[str, str, Sequence[bytes | None]]] = ()
                    ) -> None:
        """Many :meth:`floats` messages at once, in the order the loop

            for j in rows: for t in topics: if ok[t][j]: floats(topic_t, ..., values[t][j])

        would write them, with the same bytes: ``topics`` are (topic, msgtype, frame key),
        ``stamp_ns`` / ``log_ns`` (n,) integer nanoseconds, ``values[t]`` (n, k_t) float64 in
        field order and ``ok[t]`` (n,) which rows carry topic t (encoded in bulk, queued by
        :meth:`push_encoded` in that order).

        ``serialized``: (topic, msgtype, payloads) of topics whose messages are already serialised
        (ROS2 CDR, e.g. ros_types.TfSerializer's /tf), one payload or None per row, written
        after the row's float topics (ROS2 writers only)."""
        stamp = np.asarray(stamp_ns)
        logt = np.asarray(log_ns)
        n = stamp.shape[0]
        nt = len(topics) + len(serialized)
        if serialized and self._backend.ros_version != 2:
            raise LogWriteError("pre-serialised (CDR) rows need a ROS2 writer", path=self.path)
        for topic, msgtype, pl in serialized:
            if len(pl) != n:
                raise LogWriteError(f"{topic}: {len(pl)} payloads for {n} rows")
            got = self._conns.get(topic)
            if got is not None and got[1] != msgtype:
                raise LogWriteError(f"topic {topic} already carries {got[1]}, not {msgtype}",
                                    path=self.path)
        parts = []
        for t, (topic, msgtype, frame) in enumerate(topics):
            if not self._fast.supports(msgtype):
                raise LogWriteError(f"{msgtype} has no fast layout; use generic()")
            m = np.asarray(ok[t], dtype=bool).reshape(n)
            v = np.asarray(values[t], dtype=np.float64)
            if v.shape != (n, FLOAT_LAYOUT[msgtype]):
                raise LogWriteError(f"{msgtype} needs {FLOAT_LAYOUT[msgtype]} float64 values "
                                    f"per row, got {v.shape[1:]}")
            rows = np.flatnonzero(m)
            parts.append((self.encode_floats(topic, msgtype, stamp[rows], frame, v[rows],
                                             logt[rows]), rows * nt + t))
        for i, (topic, msgtype, pl) in enumerate(serialized):
            rows = np.array([j for j, b in enumerate(pl) if b is not None], dtype=np.int64)
            blobs = [pl[j] for j in rows.tolist()]
            sizes = np.array([len(b) for b in blobs], dtype=np.int64)  # type: ignore[arg-type]
            offsets = np.concatenate([[0], np.cumsum(sizes)])
            enc = Encoded(topic, msgtype, b"".join(blobs), 0,  # type: ignore[arg-type]
                          np.asarray(logt, dtype=np.int64)[rows], offsets=offsets)
            parts.append((enc, rows * nt + len(topics) + i))
        self.push_encoded(parts)

    @property
    def msg_factory(self) -> MsgFactory:
        """The message factory (and its ``ts`` typestore) this writer serialises with."""
        return self._factory

    @property
    def ros_msgtype_names(self) -> dict[str, str]:
        """topic -> message type as stored (ROS1 ``pkg/Type`` for bags)."""
        conv = to_ros1_name if self.fmt == "bag" else (lambda x: x)
        return {t: conv(mt) for t, (_, mt) in self._conns.items()}
