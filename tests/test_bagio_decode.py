"""The fixed-layout decoders against rosbags' serialisers (an independent implementation):
every fast type, ROS1 and CDR, frame ids of varying length, per message and in bulk."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from quadlog.bagio.decode import (
    KIND_OF_TYPE,
    bulk_decode_ros1,
    make_fast_decoder,
    make_stamp_reader,
    stamp_kind,
)

rng = np.random.default_rng(3)


def _msg(store: Any, msgtype: str, i: int, ros1: bool) -> tuple[Any, list[float]]:
    T = store.types
    sec, nsec = 1_600_000_000 + i, int(rng.integers(0, 10**9))
    hkw = {"stamp": T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
           "frame_id": "f" * int(rng.integers(0, 13))}
    if ros1:
        hkw["seq"] = i
    hdr = T["std_msgs/msg/Header"](**hkw)
    r = rng.normal(size=13)
    V3 = lambda a: T["geometry_msgs/msg/Vector3"](x=a[0], y=a[1], z=a[2])  # noqa: E731
    P = lambda a: T["geometry_msgs/msg/Point"](x=a[0], y=a[1], z=a[2])  # noqa: E731
    Q = lambda a: T["geometry_msgs/msg/Quaternion"](x=a[0], y=a[1], z=a[2], w=a[3])  # noqa: E731
    pose = T["geometry_msgs/msg/Pose"](position=P(r[0:3]), orientation=Q(r[3:7]))
    cov = rng.normal(size=36)
    if msgtype == "sensor_msgs/msg/Imu":
        m = T[msgtype](header=hdr, orientation=Q(r[0:4]), orientation_covariance=cov[:9],
                       angular_velocity=V3(r[4:7]), angular_velocity_covariance=cov[9:18],
                       linear_acceleration=V3(r[7:10]),
                       linear_acceleration_covariance=cov[18:27])
        vals = r[0:10]
    elif msgtype == "geometry_msgs/msg/PoseStamped":
        m, vals = T[msgtype](header=hdr, pose=pose), r[0:7]
    elif msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
        pc = T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov)
        m, vals = T[msgtype](header=hdr, pose=pc), r[0:7]
    elif msgtype == "geometry_msgs/msg/WrenchStamped":
        w = T["geometry_msgs/msg/Wrench"](force=V3(r[0:3]), torque=V3(r[3:6]))
        m, vals = T[msgtype](header=hdr, wrench=w), r[0:6]
    elif msgtype == "geometry_msgs/msg/TwistStamped":
        tw = T["geometry_msgs/msg/Twist"](linear=V3(r[0:3]), angular=V3(r[3:6]))
        m, vals = T[msgtype](header=hdr, twist=tw), r[0:6]
    elif msgtype == "geometry_msgs/msg/Vector3Stamped":
        m, vals = T[msgtype](header=hdr, vector=V3(r[0:3])), r[0:3]
    elif msgtype == "geometry_msgs/msg/TransformStamped":
        tf = T["geometry_msgs/msg/Transform"](translation=V3(r[0:3]), rotation=Q(r[3:7]))
        m = T[msgtype](header=hdr, child_frame_id="c" * int(rng.integers(0, 9)), transform=tf)
        vals = r[0:7]
    else:
        tw = T["geometry_msgs/msg/Twist"](linear=V3(r[7:10]), angular=V3(r[10:13]))
        m = T[msgtype](header=hdr, child_frame_id="c" * int(rng.integers(0, 9)),
                       pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                       twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=tw,
                                                                         covariance=cov))
        vals = r[0:13]
    return m, [float(sec), float(nsec), *vals]


@pytest.mark.parametrize("msgtype", sorted(KIND_OF_TYPE))
@pytest.mark.parametrize("encoding", ["ros1", "cdr"])
def test_fast_decoders_match_rosbags(msgtype: str, encoding: str) -> None:
    from rosbags.typesys import Stores, get_typestore

    ros1 = encoding == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    msgs, ref = [], []
    for i in range(25):
        m, v = _msg(store, msgtype, i, ros1)
        msgs.append(bytes(ser(m, msgtype)))
        ref.append(v)
    dec = make_fast_decoder(msgtype, encoding)
    assert dec is not None
    got = np.array([dec(b) for b in msgs])
    assert np.array_equal(got, np.array(ref))
    stamp = make_stamp_reader(stamp_kind(msgtype, ""), encoding)
    assert stamp is not None
    assert [stamp(b) for b in msgs] == [int(v[0]) * 10**9 + int(v[1]) for v in ref]
    if ros1:  # the same messages laid end to end in one buffer, decoded in bulk
        data = b"".join(msgs)
        ends = np.cumsum([len(b) for b in msgs])
        starts = ends - np.array([len(b) for b in msgs])
        rows, ok = bulk_decode_ros1(msgtype, data, starts.astype(np.int64), ends.astype(np.int64))
        assert ok.all() and np.array_equal(rows, np.array(ref))
        # a message cut short is flagged, the others are unaffected
        ends2 = ends.copy()
        ends2[3] = starts[3] + 20  # inside the header or the first values
        rows2, ok2 = bulk_decode_ros1(msgtype, data, starts.astype(np.int64),
                                      ends2.astype(np.int64))
        assert not ok2[3] and ok2.sum() == len(msgs) - 1
        assert np.array_equal(rows2[ok2], np.delete(np.array(ref), 3, axis=0))


def test_stamp_kind_from_definitions() -> None:
    assert stamp_kind("x/msg/A", "# comment\nstd_msgs/Header header\nfloat64 x\n") == "header"
    assert stamp_kind("x/msg/A", "uint8 K=1\nHeader header\n") == "header"
    assert stamp_kind("std_msgs/msg/String", "string data\n") == "log"
    assert stamp_kind("px4_msgs/msg/X", "uint64 timestamp # us\nfloat32 y\n") == "px4"
    assert stamp_kind("px4_msgs/msg/X", "uint64 other\n") == "log"
    assert stamp_kind("sensor_msgs/msg/Imu", "") == "header"  # known type, no definition
