"""Message construction shared by the log writers: typestores, default topics, frame ids.

Messages are built as rosbags typestore instances, one typestore per wire format:

- ROS1 (.bag): ``Stores.ROS1_NOETIC`` (the paper's rig ran Noetic), serialised with
  ``serialize_ros1``; ``std_msgs/Header`` has ``seq`` and ``CameraInfo`` has upper-case
  ``D, K, R, P``.
- ROS2 (rosbag2 folder, single-file MCAP): ``Stores.ROS2_HUMBLE``, serialised as CDR; the
  MCAP schemas are the ``ros2msg`` text from ``generate_msgdef``.

The field-name differences between the two are handled here so that the writer's role methods
stay format-agnostic. Custom message types (the replay overlay's stamped scalar) are registered
with :func:`register_msg_text`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

#: role -> default topic (LOG_FORMAT.md "Roles and default topics", INTERFACES.md truth topics)
DEFAULT_TOPICS: dict[str, str] = {
    "imu": "/imu/data",
    "mocap_vehicle": "/mocap/quadrotor/pose",
    "mocap_target": "/mocap/target/pose",
    "tag_pose": "/vision/tag_pose",
    "command": "/controller/command",
    "relative_state": "/estimator/relative_state",
    "relative_velocity": "/vision/relative_velocity",
    "image": "/camera/image_raw",
    "image_compressed": "/camera/image_raw/compressed",
    "camera_info": "/camera/camera_info",
    "truth_vehicle": "/sim/vehicle/odom",
    "truth_target": "/sim/target/odom",
    "truth_d_f": "/sim/disturbance/force",
    "truth_d_tau": "/sim/disturbance/torque",
    "truth_eta_f": "/sim/eta_f",
    "truth_applied": "/sim/actuator/wrench",
}

#: role -> ROS2-style message type name (ROS1 bags store the same type as ``pkg/Type``)
ROLE_MSGTYPES: dict[str, str] = {
    "imu": "sensor_msgs/msg/Imu",
    "mocap_vehicle": "geometry_msgs/msg/PoseStamped",
    "mocap_target": "geometry_msgs/msg/PoseStamped",
    "tag_pose": "geometry_msgs/msg/PoseStamped",
    "command": "geometry_msgs/msg/WrenchStamped",
    "relative_state": "nav_msgs/msg/Odometry",
    "relative_velocity": "geometry_msgs/msg/TwistStamped",
    "image": "sensor_msgs/msg/Image",
    "image_compressed": "sensor_msgs/msg/CompressedImage",
    "camera_info": "sensor_msgs/msg/CameraInfo",
    "truth_vehicle": "nav_msgs/msg/Odometry",
    "truth_target": "nav_msgs/msg/Odometry",
    "truth_d_f": "geometry_msgs/msg/Vector3Stamped",
    "truth_d_tau": "geometry_msgs/msg/Vector3Stamped",
    "truth_eta_f": "geometry_msgs/msg/Vector3Stamped",
    "truth_applied": "geometry_msgs/msg/WrenchStamped",
}

TRUTH_ROLES = frozenset({"truth_vehicle", "truth_target", "truth_d_f", "truth_d_tau",
                         "truth_eta_f", "truth_applied"})

#: frame ids written in headers, per frame convention. The NED/FRD names make a log written
#: without conversion recognisable at a glance.
FRAME_IDS: dict[str, dict[str, str]] = {
    "enu_flu": {"world": "world", "body": "base_link", "camera": "camera_optical",
                "target": "target"},
    "ned_frd": {"world": "world_ned", "body": "base_link_frd", "camera": "camera_optical",
                "target": "target_frd"},
}

NS_PER_S = 1_000_000_000

#: quadlog's own message types (the replay overlay's stamped scalar); registered in every
#: typestore so their schemas are embedded like the standard ones. std_msgs/Float64 has no
#: header, and the overlay needs header stamps beside log times.
QUADLOG_MSGS: dict[str, str] = {
    "quadlog_msgs/msg/Float64Stamped": "std_msgs/Header header\nfloat64 data\n",
    # the simulated controller's internal states (quadlog.sim.runner.CONTROLLER_STATE_TOPIC):
    # z (3), x1, x2, x3 (3x3 row-major each), V_T (3)
    "quadlog_msgs/msg/ControllerState": "std_msgs/Header header\nfloat64[33] data\n",
}

_TYPESTORES: dict[int, Typestore] = {}


def typestore_for(ros_version: int) -> Typestore:
    """A fresh typestore per writer would re-generate classes; one per ROS version is shared.

    Custom types registered through :func:`register_msg_text` are added to this shared store
    (registering the same definition twice is a no-op).
    """
    if ros_version not in _TYPESTORES:
        ts = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
        for name, text in QUADLOG_MSGS.items():
            ts.register(get_types_from_msg(text, name))
        _TYPESTORES[ros_version] = ts
    return _TYPESTORES[ros_version]


def register_msg_text(msgtype: str, text: str) -> None:
    """Register a custom ``.msg`` definition (e.g. ``quadlog_msgs/msg/Float64Stamped``) in both
    typestores. ``text`` uses ROS2 spelling (``std_msgs/Header``); the ROS1 store gets the same
    definition with its own Header (which has ``seq``)."""
    for version in (1, 2):
        ts = typestore_for(version)
        if msgtype in ts.types:
            continue
        ts.register(get_types_from_msg(text, msgtype))


def to_ros1_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Imu`` -> ``sensor_msgs/Imu`` (the name ROS1 bags and tools show)."""
    return msgtype.replace("/msg/", "/")


class MsgFactory:
    """Builds typestore message instances for one ROS version.

    Only the field-name differences between ROS1 Noetic and ROS2 are handled here; all values
    are passed in already converted to the log's frames.
    """

    def __init__(self, ros_version: int) -> None:
        self.ros_version = ros_version
        self.ts = typestore_for(ros_version)
        t = self.ts.types
        self._Header = t["std_msgs/msg/Header"]
        self._Time = t["builtin_interfaces/msg/Time"]
        self._Vector3 = t["geometry_msgs/msg/Vector3"]
        self._Point = t["geometry_msgs/msg/Point"]
        self._Quaternion = t["geometry_msgs/msg/Quaternion"]
        self._Pose = t["geometry_msgs/msg/Pose"]
        self._PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self._PoseWithCov = t["geometry_msgs/msg/PoseWithCovariance"]
        self._Twist = t["geometry_msgs/msg/Twist"]
        self._TwistWithCov = t["geometry_msgs/msg/TwistWithCovariance"]
        self._TwistStamped = t["geometry_msgs/msg/TwistStamped"]
        self._Wrench = t["geometry_msgs/msg/Wrench"]
        self._WrenchStamped = t["geometry_msgs/msg/WrenchStamped"]
        self._Vector3Stamped = t["geometry_msgs/msg/Vector3Stamped"]
        self._Imu = t["sensor_msgs/msg/Imu"]
        self._Odometry = t["nav_msgs/msg/Odometry"]
        self._Image = t["sensor_msgs/msg/Image"]
        self._CompressedImage = t["sensor_msgs/msg/CompressedImage"]
        self._CameraInfo = t["sensor_msgs/msg/CameraInfo"]
        self._Roi = t["sensor_msgs/msg/RegionOfInterest"]
        self._zeros9 = np.zeros(9)
        self._zeros36 = np.zeros(36)

    # -- building blocks -------------------------------------------------------------------
    def header(self, stamp_ns: int, frame_id: str, seq: int = 0) -> Any:
        sec, nsec = divmod(int(stamp_ns), NS_PER_S)
        stamp = self._Time(sec=sec, nanosec=nsec)
        if self.ros_version == 1:
            return self._Header(seq=seq, stamp=stamp, frame_id=frame_id)
        return self._Header(stamp=stamp, frame_id=frame_id)

    def vector3(self, v: np.ndarray) -> Any:
        return self._Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def point(self, v: np.ndarray) -> Any:
        return self._Point(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quaternion(self, q_xyzw: np.ndarray) -> Any:
        return self._Quaternion(x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]),
                                w=float(q_xyzw[3]))

    def pose(self, p: np.ndarray, q_xyzw: np.ndarray) -> Any:
        return self._Pose(position=self.point(p), orientation=self.quaternion(q_xyzw))

    # -- messages ------------------------------------------------------------------------------
    def pose_stamped(self, header: Any, p: np.ndarray, q_xyzw: np.ndarray) -> Any:
        return self._PoseStamped(header=header, pose=self.pose(p, q_xyzw))

    def imu(self, header: Any, q_xyzw: np.ndarray, omega: np.ndarray, accel: np.ndarray) -> Any:
        # zero covariances = "unknown" in sensor_msgs/Imu's documentation
        return self._Imu(header=header, orientation=self.quaternion(q_xyzw),
                         orientation_covariance=self._zeros9,
                         angular_velocity=self.vector3(omega),
                         angular_velocity_covariance=self._zeros9,
                         linear_acceleration=self.vector3(accel),
                         linear_acceleration_covariance=self._zeros9)

    def wrench_stamped(self, header: Any, force: np.ndarray, torque: np.ndarray) -> Any:
        return self._WrenchStamped(header=header, wrench=self._Wrench(
            force=self.vector3(force), torque=self.vector3(torque)))

    def odometry(self, header: Any, child_frame_id: str, p: np.ndarray, q_xyzw: np.ndarray,
                 v_lin: np.ndarray, v_ang: np.ndarray) -> Any:
        return self._Odometry(
            header=header, child_frame_id=child_frame_id,
            pose=self._PoseWithCov(pose=self.pose(p, q_xyzw), covariance=self._zeros36),
            twist=self._TwistWithCov(
                twist=self._Twist(linear=self.vector3(v_lin), angular=self.vector3(v_ang)),
                covariance=self._zeros36))

    def twist_stamped(self, header: Any, v_lin: np.ndarray, v_ang: np.ndarray) -> Any:
        return self._TwistStamped(header=header, twist=self._Twist(
            linear=self.vector3(v_lin), angular=self.vector3(v_ang)))

    def vector3_stamped(self, header: Any, v: np.ndarray) -> Any:
        return self._Vector3Stamped(header=header, vector=self.vector3(v))

    def image_mono8(self, header: Any, gray: np.ndarray) -> Any:
        h, w = gray.shape
        return self._Image(header=header, height=h, width=w, encoding="mono8", is_bigendian=0,
                           step=w, data=np.ascontiguousarray(gray).reshape(-1))

    def compressed_image(self, header: Any, fmt: str, data: bytes) -> Any:
        return self._CompressedImage(header=header, format=fmt,
                                     data=np.frombuffer(data, dtype=np.uint8))

    def camera_info(self, header: Any, K: np.ndarray, D: np.ndarray, width: int, height: int,
                    distortion_model: str) -> Any:
        K = np.asarray(K, dtype=float).reshape(3, 3)
        P = np.zeros((3, 4))
        P[:, :3] = K  # monocular, unrectified: P = [K | 0]
        fields = {
            "d" if self.ros_version == 2 else "D": np.asarray(D, dtype=float).reshape(-1),
            "k" if self.ros_version == 2 else "K": K.reshape(-1).copy(),
            "r" if self.ros_version == 2 else "R": np.eye(3).reshape(-1),
            "p" if self.ros_version == 2 else "P": P.reshape(-1),
        }
        return self._CameraInfo(
            header=header, height=int(height), width=int(width),
            distortion_model=distortion_model, binning_x=0, binning_y=0,
            roi=self._Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            **fields)

    # -- generic ------------------------------------------------------------------------------
    def from_dict(self, msgtype: str, values: Mapping[str, Any]) -> Any:
        """Build ``msgtype`` from a (nested) dict; missing fields get ROS defaults (0, "", [],
        zero arrays). Nested messages may be dicts or instances. ``header`` may be given as
        ``{"stamp_ns": int, "frame_id": str}``."""
        if msgtype not in self.ts.fielddefs:
            raise KeyError(msgtype)
        _, fields = self.ts.fielddefs[msgtype]
        kwargs: dict[str, Any] = {}
        for name, desc in fields:  # desc[0] tells desc[1]'s shape (rosbags' FieldDesc union)
            if name in values:
                val = values[name]
                if desc[0] is Nodetype.NAME and isinstance(val, Mapping):
                    if desc[1] == "std_msgs/msg/Header" and "stamp_ns" in val:
                        val = self.header(val["stamp_ns"], val.get("frame_id", ""),
                                          val.get("seq", 0))
                    else:
                        val = self.from_dict(desc[1], val)
                elif (desc[0] is Nodetype.ARRAY or desc[0] is Nodetype.SEQUENCE) \
                        and not isinstance(val, np.ndarray):
                    sub = desc[1][0]
                    if sub[0] is Nodetype.BASE and sub[1][0] not in ("string",):
                        val = np.asarray(val, dtype=_NUMPY_OF.get(sub[1][0], float))
                kwargs[name] = val
            else:
                kwargs[name] = self._default(desc[0], desc[1])
        return self.ts.types[msgtype](**kwargs)

    def _default(self, node: Any, detail: Any) -> Any:
        if node.name == "BASE":
            base = detail[0]
            if base == "string":
                return ""
            if base == "bool":
                return False
            return 0.0 if base.startswith("float") else 0
        if node.name == "NAME":
            return self.from_dict(detail, {})
        if node.name == "ARRAY":
            sub, n = detail
            if sub[0].name == "BASE" and sub[1][0] != "string":
                return np.zeros(n, dtype=_NUMPY_OF.get(sub[1][0], float))
            return [self._default(*sub) for _ in range(n)]
        if node.name == "SEQUENCE":
            sub = detail[0]
            if sub[0].name == "BASE" and sub[1][0] != "string":
                return np.zeros(0, dtype=_NUMPY_OF.get(sub[1][0], float))
            return []
        raise TypeError(f"unsupported field node {node}")


_NUMPY_OF = {
    "float64": np.float64, "float32": np.float32, "int8": np.int8, "uint8": np.uint8,
    "byte": np.uint8, "char": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "bool": np.bool_,
}
