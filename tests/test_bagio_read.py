"""Reading the real logs in ../shared/data/real-bags (skipped when absent), checked against an
independent decode by rosbags / mcap of the same files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import open_log
from quadlog.errors import LogReadError, MissingTopicError

ALL = ["robot_localization_test2.bag", "ros_numpy_images.bag", "rosbag2_talker_mcap",
       "rosbag2_talker_sqlite3", "rosbag2_wrong_rmw_mcap", "rosbagjs_empty-file.bag",
       "rosbagjs_example-lz4.bag", "rosbagjs_example-unsorted-chunks.bag",
       "rosbagjs_no-messages.bag", "webviz_invalid.bag",
       "webviz_bag-with-empty-message-definition.bag"]


@pytest.mark.parametrize("name", ALL)
def test_every_real_file_reads_or_fails_in_one_line(real_bags: Path, name: str) -> None:
    path = real_bags / name
    try:
        with open_log(path) as log:
            topics = log.check_stamps()
            for t in topics.values():
                assert t.count is not None and t.count >= 0
                assert t.decodable or t.skip_reason
    except LogReadError as err:
        text = str(err)
        assert "\n" not in text
        assert str(path) in text
        assert name in ("rosbagjs_empty-file.bag", "webviz_invalid.bag"), text


def test_empty_and_truncated_real_files(real_bags: Path) -> None:
    with pytest.raises(LogReadError, match=r"empty file \(0 bytes\)"):
        open_log(real_bags / "rosbagjs_empty-file.bag")
    with pytest.raises(LogReadError, match=r"runs past the end of the file.*0 messages recovered"):
        open_log(real_bags / "webviz_invalid.bag")


def test_imu_matches_rosbags_decode(real_bags: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = real_bags / "robot_localization_test2.bag"
    ref_stamp, ref_w, ref_a, ref_q = [], [], [], []
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as r:
        conns = [c for c in r.connections if c.topic == "/imu/data"]
        for c, _t, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            ref_stamp.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
            w, a, q = m.angular_velocity, m.linear_acceleration, m.orientation
            ref_w.append((w.x, w.y, w.z))
            ref_a.append((a.x, a.y, a.z))
            ref_q.append((q.x, q.y, q.z, q.w))
    with open_log(path) as log:
        assert log.format == "ros1bag" and log.roles["imu"] == "/imu/data"
        imu = log.read("imu")
    order = np.argsort(ref_stamp, kind="stable")
    assert len(imu) == len(ref_stamp) == 3061
    assert np.array_equal(imu.stamp_ns, np.array(ref_stamp)[order])
    # FLU -> FRD flips y and z of body vectors
    flip = np.array([1.0, -1.0, -1.0])
    assert np.array_equal(imu.omega, np.array(ref_w)[order] * flip)
    assert np.array_equal(imu.accel, np.array(ref_a)[order] * flip)
    from quadlog.geometry.so3 import R_enu_flu_to_ned_frd, quat_xyzw_to_matrix

    R_ref = R_enu_flu_to_ned_frd(quat_xyzw_to_matrix(np.array(ref_q)[order]))
    assert np.allclose(imu.R, R_ref, atol=1e-12)
    assert imu.diagnostics is not None and imu.diagnostics.problems == 0
    assert abs(imu.diagnostics.median_dt_s - 0.02) < 1e-3


def test_counts_match_rosbags_on_lz4_and_unsorted(real_bags: Path) -> None:
    from rosbags.rosbag1 import Reader

    for name in ("rosbagjs_example-lz4.bag", "rosbagjs_example-unsorted-chunks.bag"):
        with Reader(real_bags / name) as r:
            ref: dict[str, int] = {}
            for c in r.connections:
                ref[c.topic] = ref.get(c.topic, 0) + c.msgcount
        with open_log(real_bags / name) as log:
            got = {n: t.count for n, t in log.check_stamps().items()}
        assert got == ref
    with open_log(real_bags / "rosbagjs_example-unsorted-chunks.bag") as log:
        assert log.duration_s == pytest.approx(2.0, abs=1e-9)  # last - first log time


def test_rosbag2_folders_read_all_promised_messages(real_bags: Path) -> None:
    """rosbags' folder reader yields 0 of the 20 messages here (QoS text mismatch); reading the
    storage directly must give all of them, with the counts metadata.yaml promises."""
    for name, fmt in (("rosbag2_talker_mcap", "ros2-mcap"),
                      ("rosbag2_talker_sqlite3", "ros2-sqlite3")):
        with open_log(real_bags / name) as log:
            assert log.format == fmt
            t = log.check_stamps()
            assert t["/topic"].count == 10 and t["/rosout"].count == 10
            assert t["/topic"].msgtype == "std_msgs/msg/String"
            assert t["/topic"].rate_hz == pytest.approx(2.0, rel=0.01)
            assert not any("promises more" in w for w in log.warnings)
            # the QoS mismatch that makes rosbags' folder reader yield nothing is detected
            assert any("QoS text differs" in w and "/topic" in w for w in log.warnings)
            assert log.duration_s == pytest.approx(4.531096768, abs=1e-9)


def test_unsupported_encoding_and_missing_definition_are_listed_and_skipped(real_bags: Path
                                                                           ) -> None:
    with open_log(real_bags / "rosbag2_wrong_rmw_mcap") as log:
        t = log.topics
        assert set(t) == {"/array_topic", "/test_topic"}
        assert all(not i.decodable and "wrong_format" in i.skip_reason for i in t.values())
    with open_log(real_bags / "webviz_bag-with-empty-message-definition.bag") as log:
        info = log.topics["/led_array_status"]
        assert not info.decodable and "no message definition" in info.skip_reason
        assert log.check_stamps()["/led_array_status"].count == 14


def test_images_decode_both_kinds(real_bags: Path) -> None:
    with open_log(real_bags / "ros_numpy_images.bag") as log:
        raw = list(log.iter_images(role="image"))
        comp = list(log.iter_images(role="image_compressed"))
        assert len(raw) == 1 and raw[0].gray.shape == (240, 360) and raw[0].gray.dtype == np.uint8
        assert len(comp) == 1 and comp[0].gray.dtype == np.uint8 and comp[0].gray.ndim == 2
        with pytest.warns(UserWarning, match="no CameraInfo"):
            cam = log.camera_model()
        assert cam.source == "config"
        with pytest.raises(MissingTopicError, match="role imu"):
            log.read("imu")


def test_no_messages_bag(real_bags: Path) -> None:
    with open_log(real_bags / "rosbagjs_no-messages.bag") as log:
        assert log.check_stamps() == {} or all(t.count == 0 for t in log.topics.values())
        assert log.duration_s == 0.0
        assert "no camera: vision replay impossible" in log.capabilities()


def test_generic_messages_from_embedded_definitions(real_bags: Path) -> None:
    """turtlesim types are not in rosbags' bundled stores: the bag's definitions decode them."""
    from rosbags.typesys import Stores, get_typestore

    assert "turtlesim/msg/Pose" not in get_typestore(Stores.ROS1_NOETIC).fielddefs
    with open_log(real_bags / "rosbagjs_example-lz4.bag") as log:
        msgs = list(log.iter_messages("/turtle1/pose"))
        assert len(msgs) == 1344
        t, m = msgs[0]
        assert isinstance(t, int) and all(hasattr(m, f) for f in ("x", "y", "theta"))
        assert 0 <= m.x <= 12 and 0 <= m.y <= 12  # turtlesim's 11.09 m square
    with open_log(real_bags / "webviz_bag-with-empty-message-definition.bag") as log:
        with pytest.raises(LogReadError, match="no message definition"):
            next(log.iter_messages("/led_array_status"))
        with pytest.raises(MissingTopicError):
            next(log.iter_messages("/nope"))


def test_stamp_scan_matches_rosbags(real_bags: Path) -> None:
    """check_stamps (bulk header-stamp gathering on indexed bags) against rosbags' decode."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from quadlog.bagio.timing import diagnose

    path = real_bags / "robot_localization_test2.bag"
    per_topic: dict[str, list[tuple[int, int]]] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as r:
        for c, t, raw in r.messages():
            st = r.deserialize(raw, c.msgtype).header.stamp
            per_topic.setdefault(c.topic, []).append((t, st.sec * 10**9 + st.nanosec))
    with open_log(path) as log:
        topics = log.check_stamps()
        assert log.start_ns == min(t for v in per_topic.values() for t, _ in v)
    for name, pairs in per_topic.items():
        pairs.sort(key=lambda p: p[0])
        ref = diagnose(np.array([s for _, s in pairs], dtype=np.int64))
        got = topics[name].stamps
        assert got is not None and topics[name].count == len(pairs)
        assert got.to_dict() == ref.to_dict()
