"""LogWriter: every format, read back with the libraries directly (rosbags AnyReader for .bag and
rosbag2, mcap make_reader + mcap_ros2 for MCAP), checked against values computed here from the
frame conventions of LOG_FORMAT.md (not through the writer's own conversion code)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlog.bagio.writer import LogWriteError, LogWriter, RecordingEffects
from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, TopicsConfig
from quadlog.errors import QuadlogError, UsageError

FORMATS = ["mcap", "bag", "ros2"]
T0 = 1_700_000_000_000_000_000  # a realistic epoch stamp [ns]
G = 9.81


def out_path(tmp_path: Path, fmt: str, name: str = "log") -> Path:
    return tmp_path / (name + {"mcap": ".mcap", "bag": ".bag", "ros2": ""}[fmt])


def Rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def Rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def read_all(path: Path, fmt: str) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(log_ns, decoded msg)] in file order, read with the libraries only."""
    out: dict[str, list[tuple[int, Any]]] = {}
    if fmt == "mcap":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with path.open("rb") as fh:
            reader = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for _, ch, m, dec in reader.iter_decoded_messages(log_time_order=False):
                out.setdefault(ch.topic, []).append((m.log_time, dec))
        return out
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as r:
        for conn, ts, raw in r.messages():
            out.setdefault(conn.topic, []).append((ts, r.deserialize(raw, conn.msgtype)))
    return out


def msgtypes(path: Path, fmt: str) -> dict[str, str]:
    if fmt == "mcap":
        from mcap.reader import make_reader

        with path.open("rb") as fh:
            summ = make_reader(fh).get_summary()
            assert summ is not None
            return {c.topic: summ.schemas[c.schema_id].name for c in summ.channels.values()}
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as r:
        return {c.topic: c.msgtype for c in r.connections}


def stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def xyz(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def quat(q: Any) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w])


def same_rotation(q: np.ndarray, q_expected: np.ndarray, tol: float = 1e-12) -> bool:
    return abs(abs(float(q @ q_expected)) - 1.0) < tol


def field(msg: Any, name: str) -> Any:
    """CameraInfo fields are upper case in ROS1, lower case in ROS2."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


# ---------------------------------------------------------------------------------------------


def write_scene(path: Path, fmt: str, **kw: Any) -> dict[str, Any]:
    """A short log with every role, 5 samples per topic, known values (paper frames)."""
    psi = 0.3
    R = Rz(psi)  # yaw psi about the paper's z (down) axis: heading psi east of north
    vals: dict[str, Any] = {"psi": psi, "n": 5}
    cam = CameraModel.from_config(CameraConfig())
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, size=(24, 32), dtype=np.uint8) for _ in range(5)]
    vals["frames"] = frames
    vals["camera"] = cam
    with LogWriter(path, fmt, **kw) as w:
        for k in range(5):
            t = T0 + k * 10_000_000
            w.imu(t, R, [0.1, 0.2, 0.3], [0.0, 0.0, -G])
            w.pose("mocap_vehicle", t, [1.0, 2.0, -3.0], R)
            w.pose("mocap_target", t, [0.5, -0.5, 0.0], np.eye(3))
            w.tag_pose(t, [0.1, -0.2, 2.5], Rx(0.2))
            w.command(t, 1.5 * G, [0.01, 0.02, 0.03], log_ns=t + 1000)
            w.relative_state(t, [0.5, 2.5, -3.0], [0.1, -0.2, 0.3])
            w.relative_velocity(t, [0.1, -0.2, 0.3])
            w.image(t, frames[k])
            w.camera_info(t, cam)
            w.truth_odom("truth_vehicle", t, [1.0, 2.0, -3.0], [0.4, 0.5, 0.6], R, [0.1, 0.2, 0.3])
            w.truth_odom("truth_target", t, [0.5, -0.5, 0.0], [0.0, 1.0, 0.0], np.eye(3),
                         [0.0, 0.0, 0.0])
            w.truth_vector("truth_d_f", t, [1.0, 2.0, 3.0])
            w.truth_vector("truth_d_tau", t, [0.1, 0.2, 0.3])
            w.truth_vector("truth_eta_f", t, [-1.0, -2.0, -3.0])
    vals["writer"] = w
    return vals


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_role_types_counts_stamps_frames(tmp_path: Path, fmt: str) -> None:
    p = out_path(tmp_path, fmt)
    vals = write_scene(p, fmt)
    msgs = read_all(p, fmt)
    types = msgtypes(p, fmt)
    expected_types = {
        "/imu/data": "sensor_msgs/msg/Imu",
        "/mocap/quadrotor/pose": "geometry_msgs/msg/PoseStamped",
        "/mocap/target/pose": "geometry_msgs/msg/PoseStamped",
        "/vision/tag_pose": "geometry_msgs/msg/PoseStamped",
        "/controller/command": "geometry_msgs/msg/WrenchStamped",
        "/estimator/relative_state": "nav_msgs/msg/Odometry",
        "/vision/relative_velocity": "geometry_msgs/msg/TwistStamped",
        "/camera/image_raw": "sensor_msgs/msg/Image",
        "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "/sim/vehicle/odom": "nav_msgs/msg/Odometry",
        "/sim/target/odom": "nav_msgs/msg/Odometry",
        "/sim/disturbance/force": "geometry_msgs/msg/Vector3Stamped",
        "/sim/disturbance/torque": "geometry_msgs/msg/Vector3Stamped",
        "/sim/eta_f": "geometry_msgs/msg/Vector3Stamped",
    }
    assert types == expected_types
    assert {t: len(v) for t, v in msgs.items()} == {t: 5 for t in expected_types}
    assert vals["writer"].stats.total == 5 * len(expected_types)
    for topic, lst in msgs.items():
        stamps = [stamp_ns(m) for _, m in lst]
        assert stamps == [T0 + k * 10_000_000 for k in range(5)], topic
        logs = [ln for ln, _ in lst]
        offset = 1000 if topic == "/controller/command" else 0  # log_ns given explicitly
        assert logs == [s + offset for s in stamps], topic
    frame = {t: lst[0][1].header.frame_id for t, lst in msgs.items()}
    assert frame["/imu/data"] == "base_link"
    assert frame["/controller/command"] == "base_link"
    assert frame["/mocap/quadrotor/pose"] == "world"
    assert frame["/estimator/relative_state"] == "world"
    assert frame["/vision/tag_pose"] == "camera_optical"
    assert frame["/camera/image_raw"] == "camera_optical"
    assert frame["/sim/disturbance/torque"] == "base_link"
    assert frame["/sim/disturbance/force"] == "world"
    assert msgs["/sim/vehicle/odom"][0][1].child_frame_id == "base_link"
    assert msgs["/sim/target/odom"][0][1].child_frame_id == "target"
    assert msgs["/estimator/relative_state"][0][1].child_frame_id == "base_link"


@pytest.mark.parametrize("fmt", FORMATS)
def test_values_in_ros_frames(tmp_path: Path, fmt: str) -> None:
    p = out_path(tmp_path, fmt)
    vals = write_scene(p, fmt)
    msgs = {t: lst[0][1] for t, lst in read_all(p, fmt).items()}
    psi = vals["psi"]
    # A heading psi measured clockwise from north (NED, body x forward) is a yaw of pi/2 - psi
    # counter-clockwise from east in ENU/FLU: a pure z rotation there.
    yaw_enu = math.pi / 2 - psi
    q_expected = np.array([0.0, 0.0, math.sin(yaw_enu / 2), math.cos(yaw_enu / 2)])

    imu = msgs["/imu/data"]
    assert same_rotation(quat(imu.orientation), q_expected)
    np.testing.assert_array_equal(xyz(imu.angular_velocity), [0.1, -0.2, -0.3])  # FRD -> FLU
    # hover specific force is along body up: +g on FLU z
    np.testing.assert_array_equal(xyz(imu.linear_acceleration), [0.0, 0.0, G])

    pose = msgs["/mocap/quadrotor/pose"].pose
    np.testing.assert_array_equal(xyz(pose.position), [2.0, 1.0, 3.0])  # NED (1,2,-3) -> ENU
    assert same_rotation(quat(pose.orientation), q_expected)
    # a level, unyawed paper attitude (body x north) faces north in ENU: yaw +90 deg
    tgt = msgs["/mocap/target/pose"].pose
    assert same_rotation(quat(tgt.orientation),
                         np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]))

    tag = msgs["/vision/tag_pose"].pose  # optical frame: written as given
    np.testing.assert_array_equal(xyz(tag.position), [0.1, -0.2, 2.5])
    assert same_rotation(quat(tag.orientation), np.array([math.sin(0.1), 0, 0, math.cos(0.1)]))

    cmd = msgs["/controller/command"].wrench
    assert cmd.force.z == 1.5 * G and cmd.force.z > 0  # hover thrust positive along FLU up
    assert cmd.force.x == 0.0 and cmd.force.y == 0.0
    np.testing.assert_array_equal(xyz(cmd.torque), [0.01, -0.02, -0.03])

    rel = msgs["/estimator/relative_state"]
    np.testing.assert_array_equal(xyz(rel.pose.pose.position), [2.5, 0.5, 3.0])
    np.testing.assert_array_equal(xyz(rel.twist.twist.linear), [-0.2, 0.1, -0.3])
    np.testing.assert_array_equal(xyz(msgs["/vision/relative_velocity"].twist.linear),
                                  [-0.2, 0.1, -0.3])

    odom = msgs["/sim/vehicle/odom"]
    np.testing.assert_array_equal(xyz(odom.pose.pose.position), [2.0, 1.0, 3.0])
    np.testing.assert_array_equal(xyz(odom.twist.twist.linear), [0.5, 0.4, -0.6])  # world
    np.testing.assert_array_equal(xyz(odom.twist.twist.angular), [0.1, -0.2, -0.3])  # body
    assert same_rotation(quat(odom.pose.pose.orientation), q_expected)
    np.testing.assert_array_equal(xyz(msgs["/sim/target/odom"].twist.twist.linear),
                                  [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(xyz(msgs["/sim/disturbance/force"].vector), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(xyz(msgs["/sim/disturbance/torque"].vector), [0.1, -0.2, -0.3])
    np.testing.assert_array_equal(xyz(msgs["/sim/eta_f"].vector), [-2.0, -1.0, 3.0])

    info = msgs["/camera/camera_info"]
    cam = vals["camera"]
    assert (info.width, info.height, info.distortion_model) == (640, 480, "plumb_bob")
    np.testing.assert_array_equal(np.asarray(field(info, "k")).reshape(3, 3), cam.K)
    np.testing.assert_array_equal(np.asarray(field(info, "d")), cam.D)
    P = np.asarray(field(info, "p")).reshape(3, 4)
    np.testing.assert_array_equal(P[:, :3], cam.K)
    np.testing.assert_array_equal(P[:, 3], 0.0)
    np.testing.assert_array_equal(np.asarray(field(info, "r")).reshape(3, 3), np.eye(3))

    img = read_all(p, fmt)["/camera/image_raw"]
    for k, (_, m) in enumerate(img):
        assert m.encoding == "mono8" and (m.height, m.width, m.step) == (24, 32, 32)
        np.testing.assert_array_equal(np.frombuffer(bytes(m.data), np.uint8).reshape(24, 32),
                                      vals["frames"][k])


@pytest.mark.parametrize("fmt", FORMATS)
def test_float64_exact_and_attitude_round_trip(tmp_path: Path, fmt: str) -> None:
    """Values are written as float64 bit for bit; the attitude via its quaternion to 1e-15."""
    from quadlog.geometry.so3 import exp_so3

    rng = np.random.default_rng(7)
    n = 40
    f = rng.uniform(0, 30, n)
    tau = rng.normal(0, 0.1, (n, 3)) * 10.0 ** rng.integers(-12, 3, (n, 1))
    s = rng.normal(0, 3, (n, 3))
    R = exp_so3(rng.normal(0, 1.5, (n, 3)))
    p = out_path(tmp_path, fmt)
    with LogWriter(p, fmt) as w:
        for k in range(n):
            t = T0 + k * 2_000_000
            w.command(t, f[k], tau[k])
            w.relative_state(t, s[k], -s[k])
            w.imu(t, R[k], s[k], s[k])
    msgs = read_all(p, fmt)
    T_W = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
    T_B = np.diag([1.0, -1, -1])
    for k, (_, m) in enumerate(msgs["/controller/command"]):
        assert m.wrench.force.z == f[k]
        np.testing.assert_array_equal(T_B @ xyz(m.wrench.torque), tau[k])
    for k, (_, m) in enumerate(msgs["/estimator/relative_state"]):
        np.testing.assert_array_equal(T_W @ xyz(m.pose.pose.position), s[k])
        np.testing.assert_array_equal(T_W @ xyz(m.twist.twist.linear), -s[k])
    from quadlog.geometry.so3 import quat_xyzw_to_matrix

    for k, (_, m) in enumerate(msgs["/imu/data"]):
        R_back = T_W @ quat_xyzw_to_matrix(quat(m.orientation)) @ T_B
        assert np.max(np.abs(R_back - R[k])) < 2e-15


def test_conversions_equal_so3_maps(tmp_path: Path) -> None:
    """The writer's inline conversions (on stacks, quadlog.bagio.bulk) are exactly so3's
    documented maps."""
    from quadlog.bagio.bulk import body_n, quat_n, world_n
    from quadlog.geometry import so3

    rng = np.random.default_rng(11)
    for _ in range(20):
        v = rng.normal(size=3)
        R = so3.exp_so3(rng.normal(size=3))
        np.testing.assert_array_equal(world_n(v[None], True)[0], so3.ned_to_enu(v))
        np.testing.assert_array_equal(body_n(v[None], True)[0], so3.frd_to_flu(v))
        np.testing.assert_array_equal(quat_n(R[None], True)[0], so3.matrix_to_quat_xyzw(
            so3.R_ned_frd_to_enu_flu(R)))
    nan = np.array([[np.nan, 1.0, 2.0]])
    np.testing.assert_array_equal(world_n(nan, True), [[1.0, np.nan, -2.0]])  # NaN stays put


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("enc", ["jpeg", "png"])
def test_compressed_images(tmp_path: Path, fmt: str, enc: str) -> None:
    import cv2

    p = out_path(tmp_path, fmt)
    yy, xx = np.mgrid[0:48, 0:64]
    frame = ((xx * 4 + yy * 2) % 256).astype(np.uint8)  # smooth: JPEG stays close
    with LogWriter(p, fmt, image_encoding=enc, jpeg_quality=95) as w:
        for k in range(3):
            w.image(T0 + k * 50_000_000, frame)
    msgs = read_all(p, fmt)
    assert set(msgs) == {"/camera/image_raw/compressed"}
    assert msgtypes(p, fmt)["/camera/image_raw/compressed"] == "sensor_msgs/msg/CompressedImage"
    for _, m in msgs["/camera/image_raw/compressed"]:
        assert m.format == enc
        dec = cv2.imdecode(np.frombuffer(bytes(m.data), np.uint8), cv2.IMREAD_UNCHANGED)
        assert dec.shape == frame.shape and dec.dtype == np.uint8
        if enc == "png":
            np.testing.assert_array_equal(dec, frame)
        else:
            assert np.mean(np.abs(dec.astype(int) - frame)) < 3.0


def test_ros1_bag_is_noetic(tmp_path: Path) -> None:
    """The .bag carries ROS1 type names and Noetic md5sums (what rosbag/rqt_bag check)."""
    from rosbags.rosbag1 import Reader

    p = tmp_path / "x.bag"
    write_scene(p, "bag", compression="bz2")
    with Reader(p) as r:
        md5 = {c.topic: c.digest for c in r.connections}
    # well-known md5sums of the ROS1 definitions
    assert md5["/imu/data"] == "6a62c6daae103f4ff57a132d6f95cec2"
    assert md5["/mocap/quadrotor/pose"] == "d3812c3cbc69362b77dc0b19b345f8f5"
    assert md5["/sim/vehicle/odom"] == "cd5e73d190d741a2f92e81eda573aca7"
    raw = p.read_bytes()
    assert raw.startswith(b"#ROSBAG V2.0\n")
    assert b"sensor_msgs/Imu" in raw and b"sensor_msgs/msg/Imu" not in raw
    assert b"compression=bz2" in raw
    # ROS1 header.seq counts per topic
    seqs = [m.header.seq for _, m in read_all(p, "bag")["/imu/data"]]
    assert seqs == [0, 1, 2, 3, 4]


def test_mcap_profile_schemas_and_compression(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    for comp in ("zstd", "lz4", "none"):
        p = tmp_path / f"x_{comp}.mcap"
        write_scene(p, "mcap", compression=comp, chunk_size=4096)
        with p.open("rb") as fh:
            r = make_reader(fh)
            assert r.get_header().profile == "ros2"
            summ = r.get_summary()
            assert summ is not None and summ.statistics is not None
            assert summ.statistics.message_count == 70
            assert len(summ.chunk_indexes) > 1  # small chunk size -> several chunks
            assert {ci.compression for ci in summ.chunk_indexes} == {
                "" if comp == "none" else comp}
            schemas = {sch.name: sch for sch in summ.schemas.values()}
            assert {sch.encoding for sch in schemas.values()} == {"ros2msg"}
            imu_def = schemas["sensor_msgs/msg/Imu"].data.decode()
            assert imu_def.startswith("std_msgs/Header header\n")
            assert "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec" in imu_def
            assert {c.message_encoding for c in summ.channels.values()} == {"cdr"}
        assert sum(len(v) for v in read_all(p, "mcap").values()) == 70


def test_ros2_folder_metadata(tmp_path: Path) -> None:
    import yaml

    p = tmp_path / "bag2"
    write_scene(p, "ros2")
    meta = yaml.safe_load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == 70
    assert meta["starting_time"]["nanoseconds_since_epoch"] == T0
    assert meta["duration"]["nanoseconds"] == 4 * 10_000_000 + 1000  # last command log time
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    assert counts["/imu/data"] == 5 and len(counts) == 14
    assert all(t["topic_metadata"]["serialization_format"] == "cdr"
               for t in meta["topics_with_message_count"])
    assert all(t["topic_metadata"]["offered_qos_profiles"] == []
               for t in meta["topics_with_message_count"])
    files = meta["relative_file_paths"]
    assert len(files) == 1 and (p / files[0]).is_file() and files[0].endswith(".mcap")
    # the storage file is a standalone MCAP too (Foxglove opens it directly)
    inner = read_all(p / files[0], "mcap")
    assert sum(len(v) for v in inner.values()) == 70
    assert inner["/controller/command"][0][1].wrench.force.z == 1.5 * G


# ---------------------------------------------------------------------------------------------
# ordering


@pytest.mark.parametrize("fmt", FORMATS)
def test_out_of_order_within_window_is_sorted(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(3)
    n = 60
    stamps = T0 + np.arange(n, dtype=np.int64) * 5_000_000
    order = np.argsort(np.arange(n) + rng.uniform(-8, 8, n))  # shuffled by up to 40 ms
    p = out_path(tmp_path, fmt)
    with LogWriter(p, fmt, reorder_window_s=0.1) as w:
        for k in order:
            topic_role = "mocap_vehicle" if k % 2 else "mocap_target"
            w.pose(topic_role, int(stamps[k]), [float(k), 0, 0], np.eye(3))
    assert w.stats.late == 0 and not w.warnings
    if fmt == "mcap":  # file order, not the reader's sorting
        from mcap.reader import make_reader

        with p.open("rb") as fh:
            logs = [m.log_time for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]
    else:
        logs = sorted(ln for lst in read_all(p, fmt).values() for ln, _ in lst)
    assert logs == sorted(logs) and len(logs) == n
    got = {int(ln): m.pose.position.y for lst in read_all(p, fmt).values() for ln, m in lst}
    assert got == {int(stamps[k]): float(k) for k in range(n)}  # ENU y = NED x


@pytest.mark.parametrize("fmt", FORMATS)
def test_message_later_than_window_is_kept_and_reported(tmp_path: Path, fmt: str) -> None:
    p = out_path(tmp_path, fmt)
    with LogWriter(p, fmt, reorder_window_s=0.01) as w:
        for k in range(10):
            w.relative_velocity(T0 + k * 100_000_000, [k, 0, 0])
        w.relative_velocity(T0 + 50_000_000, [99, 0, 0])  # 0.85 s late
    assert w.stats.late == 1 and len(w.warnings) == 1 and "out of log-time order" in w.warnings[0]
    msgs = read_all(p, fmt)["/vision/relative_velocity"]
    assert len(msgs) == 11
    assert sorted(stamp_ns(m) for _, m in msgs)[1] == T0 + 50_000_000


# ---------------------------------------------------------------------------------------------
# recording effects


def test_effects_offsets_drops_jitter_deterministic(tmp_path: Path) -> None:
    def run(name: str, seed: int) -> dict[str, list[tuple[int, Any]]]:
        eff = RecordingEffects(
            clock_offset_s={"/mocap/quadrotor/pose": 0.25},
            stamp_jitter_s={"imu": 0.001},
            drop_prob={"*": 0.3},
            latency_s={"imu": 0.002},
            rng=np.random.default_rng(seed))
        p = tmp_path / f"{name}.mcap"
        with LogWriter(p, effects=eff) as w:
            for k in range(200):
                t = T0 + k * 5_000_000
                w.imu(t, np.eye(3), np.zeros(3), [float(k), 0.0, 0.0])  # index in accel x
                w.pose("mocap_vehicle", t, np.zeros(3), np.eye(3))
                w.truth_vector("truth_d_f", t, np.zeros(3))
        run.stats = w.stats  # type: ignore[attr-defined]
        return read_all(p, "mcap")

    a = run("a", 5)
    stats = run.stats  # type: ignore[attr-defined]
    b = run("b", 5)
    c = run("c", 6)
    key = {t: [(ln, stamp_ns(m)) for ln, m in lst] for t, lst in a.items()}
    assert key == {t: [(ln, stamp_ns(m)) for ln, m in lst] for t, lst in b.items()}
    assert key != {t: [(ln, stamp_ns(m)) for ln, m in lst] for t, lst in c.items()}
    # truth is exempt from "*": never dropped, never shifted
    assert len(a["/sim/disturbance/force"]) == 200
    assert all(stamp_ns(m) == ln for ln, m in a["/sim/disturbance/force"])
    # drops: 30 % of 200, binomial sd ~6.5
    for topic in ("/imu/data", "/mocap/quadrotor/pose"):
        n = len(a[topic])
        assert 100 < n < 180 and stats.dropped[topic] == 200 - n
    # the mocap clock is 0.25 s ahead, exactly; log time stays the true time
    for ln, m in a["/mocap/quadrotor/pose"]:
        assert stamp_ns(m) - ln == 250_000_000
    # imu: header = true + N(0, 1 ms); log = true + Exp(2 ms) >= true
    d_stamp = np.array([stamp_ns(m) for _, m in a["/imu/data"]], dtype=np.int64)
    logs = np.array([ln for ln, _ in a["/imu/data"]], dtype=np.int64)
    true = T0 + np.array([round(m.linear_acceleration.x) for _, m in a["/imu/data"]],
                         dtype=np.int64) * 5_000_000
    lat = (logs - true) / 1e9
    assert np.all(lat >= 0) and 0.0005 < lat.mean() < 0.004
    jit = (d_stamp - true) / 1e9
    assert 0.0005 < jit.std() < 0.002 and abs(jit.mean()) < 0.0005


def test_effects_image_key_covers_compressed_frames(tmp_path: Path) -> None:
    eff = RecordingEffects(drop_prob={"image": 1.0})
    with LogWriter(tmp_path / "x.mcap", image_encoding="png", effects=eff) as w:
        for k in range(3):
            w.image(T0 + k, np.zeros((4, 4), np.uint8))
        w.command(T0, 1.0, np.zeros(3))
    assert w.stats.dropped["/camera/image_raw/compressed"] == 3
    assert set(read_all(tmp_path / "x.mcap", "mcap")) == {"/controller/command"}


def test_effects_reject_bad_values() -> None:
    with pytest.raises(UsageError):
        RecordingEffects(drop_prob={"imu": 1.5})
    with pytest.raises(UsageError):
        RecordingEffects(stamp_jitter_s={"imu": -1.0})


# ---------------------------------------------------------------------------------------------
# configuration, generic messages, errors


def test_topic_overrides_and_ned_frames(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    topics = TopicsConfig(imu="/mavros/imu/data", command="/ctrl/wrench", frames="ned_frd")
    with LogWriter(p, topics=topics) as w:
        w.imu(T0, Rz(0.3), [0.1, 0.2, 0.3], [0, 0, -G])
        w.command(T0, 10.0, [0.1, 0.2, 0.3])
        w.pose("mocap_vehicle", T0, [1.0, 2.0, -3.0], Rz(0.3))
    msgs = {t: lst[0][1] for t, lst in read_all(p, "mcap").items()}
    assert set(msgs) == {"/mavros/imu/data", "/ctrl/wrench", "/mocap/quadrotor/pose"}
    imu = msgs["/mavros/imu/data"]
    assert imu.header.frame_id == "base_link_frd"
    assert same_rotation(quat(imu.orientation), np.array([0, 0, math.sin(0.15), math.cos(0.15)]))
    np.testing.assert_array_equal(xyz(imu.linear_acceleration), [0, 0, -G])
    np.testing.assert_array_equal(xyz(msgs["/ctrl/wrench"].wrench.force), [0, 0, -10.0])
    np.testing.assert_array_equal(xyz(msgs["/mocap/quadrotor/pose"].pose.position), [1, 2, -3])
    with LogWriter(tmp_path / "y.mcap", topics={"truth_d_f": "/gt/force"}) as w:
        w.truth_vector("truth_d_f", T0, [1, 2, 3])
    assert set(read_all(tmp_path / "y.mcap", "mcap")) == {"/gt/force"}
    with pytest.raises(UsageError):
        LogWriter(tmp_path / "z.mcap", topics={"nonsense": "/x"})


FLOAT64_STAMPED = "std_msgs/Header header\nfloat64 data\n"


@pytest.mark.parametrize("fmt", FORMATS)
def test_generic_custom_and_standard_types(tmp_path: Path, fmt: str) -> None:
    p = out_path(tmp_path, fmt)
    with LogWriter(p, fmt) as w:
        w.register_msgdef("quadlog_test/msg/Float64Stamped", FLOAT64_STAMPED)
        for k in range(4):
            w.generic("/quadlog/h", "quadlog_test/msg/Float64Stamped", {"data": 0.5 * k},
                      stamp_ns=T0 + k, log_ns=T0 + 10 + k, frame_id="world")
        w.generic("/quadlog/U", "geometry_msgs/Vector3Stamped",
                  {"vector": {"x": 1.0, "y": 2.0, "z": 3.0}}, stamp_ns=T0)
        w.generic("/plain", "std_msgs/msg/Float64", {"data": 2.0}, log_ns=T0 + 5)
        fac = w.msg_factory
        w.generic("/inst", "geometry_msgs/msg/Vector3Stamped",
                  fac.vector3_stamped(fac.header(T0, "x"), np.array([4.0, 5.0, 6.0])), T0)
    msgs = read_all(p, fmt)
    h = msgs["/quadlog/h"]
    assert [m.data for _, m in h] == [0.0, 0.5, 1.0, 1.5]
    assert [stamp_ns(m) for _, m in h] == [T0 + k for k in range(4)]
    assert [ln for ln, _ in h] == [T0 + 10 + k for k in range(4)]
    assert h[0][1].header.frame_id == "world"
    assert xyz(msgs["/quadlog/U"][0][1].vector).tolist() == [1.0, 2.0, 3.0]
    assert msgs["/plain"][0][1].data == 2.0 and msgs["/plain"][0][0] == T0 + 5
    assert xyz(msgs["/inst"][0][1].vector).tolist() == [4.0, 5.0, 6.0]
    assert msgtypes(p, fmt)["/quadlog/h"] == "quadlog_test/msg/Float64Stamped"


def test_bad_input_raises_quadlog_errors(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    with pytest.raises(UsageError):
        LogWriter(p, fmt="csv")
    with pytest.raises(UsageError):
        LogWriter(p, fmt="bag", compression="zstd")
    with pytest.raises(UsageError):
        LogWriter(p, fmt="ros2", compression="lz4")
    with pytest.raises(UsageError):
        LogWriter(p, image_encoding="webp")
    with pytest.raises(LogWriteError):
        LogWriter(tmp_path / "missing" / "x.mcap")
    with LogWriter(p) as w:
        with pytest.raises(LogWriteError, match="integer nanoseconds"):
            w.imu(1.5e9, np.eye(3), np.zeros(3), np.zeros(3))
        with pytest.raises(LogWriteError):
            w.imu(-1, np.eye(3), np.zeros(3), np.zeros(3))
        with pytest.raises(LogWriteError, match="3-vector"):
            w.command(T0, 1.0, [1.0, 2.0])
        with pytest.raises(LogWriteError, match="uint8"):
            w.image(T0, np.zeros((4, 4, 3), np.uint8))
        with pytest.raises(UsageError):
            w.pose("mocap_drone", T0, np.zeros(3), np.eye(3))
        with pytest.raises(LogWriteError, match="unknown message type"):
            w.generic("/x", "nope_msgs/msg/Nope", {}, T0)
        w.command(T0, 1.0, np.zeros(3))
        with pytest.raises(LogWriteError, match="already carries"):
            w.generic("/controller/command", "std_msgs/msg/Float64", {"data": 1.0}, T0)
    assert issubclass(LogWriteError, QuadlogError)
    # exists -> refused; overwrite -> replaced
    with pytest.raises(LogWriteError, match="exists"):
        LogWriter(p)
    with LogWriter(p, overwrite=True) as w:
        w.command(T0, 2.0, np.zeros(3))
    assert [m.wrench.force.z for _, m in read_all(p, "mcap")["/controller/command"]] == [2.0]
    # a folder that is not a rosbag2 log is never deleted
    d = tmp_path / "precious"
    d.mkdir()
    (d / "notes.txt").write_text("keep")
    with pytest.raises(LogWriteError, match="refusing"):
        LogWriter(d, fmt="ros2", overwrite=True)
    assert (d / "notes.txt").exists()
    with LogWriter(tmp_path / "r2", fmt="ros2") as w:
        w.command(T0, 1.0, np.zeros(3))
    with LogWriter(tmp_path / "r2", fmt="ros2", overwrite=True) as w:
        w.command(T0, 3.0, np.zeros(3))
    assert [m.wrench.force.z for _, m in read_all(tmp_path / "r2", "ros2")[
        "/controller/command"]] == [3.0]


@pytest.mark.parametrize("fmt", FORMATS)
def test_exception_inside_context_leaves_valid_log(tmp_path: Path, fmt: str) -> None:
    p = out_path(tmp_path, fmt)
    with pytest.raises(RuntimeError):
        with LogWriter(p, fmt) as w:
            for k in range(3):
                w.command(T0 + k, 1.0 + k, np.zeros(3))
            raise RuntimeError("simulator crashed")
    assert [m.wrench.force.z for _, m in read_all(p, fmt)["/controller/command"]] == [1, 2, 3]


def test_writer_closed_refuses_more(tmp_path: Path) -> None:
    w = LogWriter(tmp_path / "x.mcap")
    w.close()
    w.close()  # idempotent
    with pytest.raises(LogWriteError, match="closed"):
        w.command(T0, 1.0, np.zeros(3))


# ---------------------------------------------------------------------------------------------
# the fast serialisers are byte-identical to rosbags' for every type, version and alignment


def _as_dict(msgtype: str, v: np.ndarray, child: str) -> dict[str, Any]:
    def vec(a: np.ndarray) -> dict[str, float]:
        return {"x": a[0], "y": a[1], "z": a[2]}

    def q(a: np.ndarray) -> dict[str, float]:
        return {"x": a[0], "y": a[1], "z": a[2], "w": a[3]}

    if msgtype == "geometry_msgs/msg/PoseStamped":
        return {"pose": {"position": vec(v[:3]), "orientation": q(v[3:7])}}
    if msgtype == "geometry_msgs/msg/WrenchStamped":
        return {"wrench": {"force": vec(v[:3]), "torque": vec(v[3:6])}}
    if msgtype == "geometry_msgs/msg/TwistStamped":
        return {"twist": {"linear": vec(v[:3]), "angular": vec(v[3:6])}}
    if msgtype == "geometry_msgs/msg/Vector3Stamped":
        return {"vector": vec(v)}
    if msgtype == "geometry_msgs/msg/QuaternionStamped":
        return {"quaternion": q(v)}
    if msgtype == "quadlog_msgs/msg/Float64Stamped":
        return {"data": v[0]}
    if msgtype == "quadlog_msgs/msg/ControllerState":
        return {"data": v}
    from quadlog.bagio.overlay import MSG_DEFS

    if msgtype in MSG_DEFS:  # the overlay's signal groups: Vector3 / Quaternion / float64
        out: dict[str, Any] = {}
        k = 0
        for line in MSG_DEFS[msgtype].splitlines()[1:]:
            typ, name = line.split()
            width = {"geometry_msgs/Vector3": 3, "geometry_msgs/Quaternion": 4}.get(typ, 1)
            part = v[k:k + width]
            out[name] = vec(part) if width == 3 else q(part) if width == 4 else part[0]
            k += width
        assert k == len(v)
        return out
    if msgtype == "sensor_msgs/msg/Imu":
        return {"orientation": q(v[:4]), "orientation_covariance": v[4:13],
                "angular_velocity": vec(v[13:16]), "angular_velocity_covariance": v[16:25],
                "linear_acceleration": vec(v[25:28]),
                "linear_acceleration_covariance": v[28:37]}
    assert msgtype == "nav_msgs/msg/Odometry"
    return {"child_frame_id": child,
            "pose": {"pose": {"position": vec(v[:3]), "orientation": q(v[3:7])},
                     "covariance": v[7:43]},
            "twist": {"twist": {"linear": vec(v[43:46]), "angular": vec(v[46:49])},
                      "covariance": v[49:85]}}


@pytest.mark.parametrize("ros_version", [1, 2])
def test_fast_serializer_matches_rosbags(ros_version: int) -> None:
    import quadlog.bagio.overlay  # noqa: F401  (declares the signal-group layouts, checked too)
    from quadlog.bagio.msgdefs import MsgFactory
    from quadlog.bagio.ros_types import FLOAT_LAYOUT, FastSerializer

    fast = FastSerializer(ros_version)
    fac = MsgFactory(ros_version)
    ser = fac.ts.serialize_ros1 if ros_version == 1 else fac.ts.serialize_cdr
    rng = np.random.default_rng(ros_version)
    for msgtype, n in FLOAT_LAYOUT.items():
        for flen in range(10):  # every alignment of the strings
            frame_id = "abcdefghij"[:flen]
            child = "xyz_012345"[: (flen * 3) % 10]
            v = rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, n)
            stamp = int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 10**9))
            seq = int(rng.integers(0, 2**32))
            values = _as_dict(msgtype, v, child)
            values["header"] = fac.header(stamp, frame_id, seq)
            expected = bytes(ser(fac.from_dict(msgtype, values), msgtype))
            got = fast.serialize(msgtype, stamp, frame_id, v.tolist(), seq, child)
            assert got == expected, (msgtype, flen)
    with pytest.raises(ValueError):
        fast.serialize("geometry_msgs/msg/Vector3Stamped", 0, "", [1.0, 2.0])


# ---------------------------------------------------------------------------------------------
# round trips through quadlog's own reader (open_log): paper frames in, paper frames out


def _random_flight(n: int, seed: int) -> dict[str, np.ndarray]:
    from quadlog.geometry.so3 import exp_so3

    rng = np.random.default_rng(seed)
    return {"t": T0 + np.cumsum(rng.integers(1_000_000, 9_000_000, n)),
            "p": rng.normal(0, 3, (n, 3)), "v": rng.normal(0, 1, (n, 3)),
            "R": exp_so3(rng.normal(0, 1.2, (n, 3))), "w": rng.normal(0, 2, (n, 3)),
            "f": rng.uniform(0, 30, n), "tau": rng.normal(0, 0.2, (n, 3))}


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("frames", ["enu_flu", "ned_frd"])
def test_round_trip_through_open_log(tmp_path: Path, fmt: str, frames: str) -> None:
    reader = pytest.importorskip("quadlog.bagio.reader")
    d = _random_flight(25, seed=42)
    n = len(d["t"])
    topics = TopicsConfig(frames=frames) if frames == "ned_frd" else None
    p = out_path(tmp_path, fmt)
    cam = CameraModel(K=np.array([[500.0, 0, 320.5], [0, 510.0, 240.25], [0, 0, 1]]),
                      D=np.array([0.01, -0.02, 0.001, 0.002, 0.003]), width=640, height=480)
    with LogWriter(p, fmt, topics=topics) as w:
        for k in range(n):
            t = int(d["t"][k])
            w.imu(t, d["R"][k], d["w"][k], d["v"][k], log_ns=t + 7)
            w.pose("mocap_vehicle", t, d["p"][k], d["R"][k])
            w.pose("mocap_target", t, -d["p"][k], d["R"][-1 - k])
            w.tag_pose(t, d["v"][k], d["R"][k])
            w.command(t, d["f"][k], d["tau"][k])
            w.relative_state(t, d["p"][k], d["v"][k])
            w.relative_velocity(t, d["v"][k])
            w.truth_odom("truth_vehicle", t, d["p"][k], d["v"][k], d["R"][k], d["w"][k])
            w.truth_odom("truth_target", t, -d["p"][k], -d["v"][k], d["R"][-1 - k], -d["w"][k])
            w.truth_vector("truth_d_f", t, d["v"][k])
            w.truth_vector("truth_d_tau", t, d["tau"][k])
            w.truth_vector("truth_eta_f", t, d["p"][k])
        w.camera_info(int(d["t"][0]), cam)
    with reader.open_log(p, topics=topics) as log:
        assert log.format == {"mcap": "mcap", "bag": "ros1bag", "ros2": "ros2-mcap"}[fmt]
        for role in ("imu", "mocap_vehicle", "mocap_target", "tag_pose", "command",
                     "relative_state", "relative_velocity", "truth_vehicle", "truth_target",
                     "truth_d_f", "truth_d_tau", "truth_eta_f"):
            assert log.has(role), role
        imu = log.read("imu")
        np.testing.assert_array_equal(imu.stamp_ns, d["t"])
        np.testing.assert_array_equal(imu.log_ns, d["t"] + 7)
        np.testing.assert_allclose(imu.R, d["R"], rtol=0, atol=2e-15)
        np.testing.assert_array_equal(imu.omega, d["w"])
        np.testing.assert_array_equal(imu.accel, d["v"])
        mv = log.read("mocap_vehicle")
        np.testing.assert_array_equal(mv.p, d["p"])
        np.testing.assert_allclose(mv.R, d["R"], rtol=0, atol=2e-15)
        np.testing.assert_array_equal(log.read("mocap_target").p, -d["p"])
        tag = log.read("tag_pose")  # optical frame: as written in every convention
        np.testing.assert_array_equal(tag.p, d["v"])
        np.testing.assert_allclose(tag.R, d["R"], rtol=0, atol=2e-15)
        cmd = log.read("command")
        np.testing.assert_array_equal(cmd.f, d["f"])  # exact: the replay compares to 1e-9
        np.testing.assert_array_equal(cmd.tau, d["tau"])
        rel = log.read("relative_state")
        np.testing.assert_array_equal(rel.s, d["p"])
        np.testing.assert_array_equal(rel.e_v, d["v"])
        np.testing.assert_array_equal(log.read("relative_velocity").v, d["v"])
        tv = log.read("truth_vehicle")
        np.testing.assert_array_equal(tv.p, d["p"])
        np.testing.assert_array_equal(tv.v, d["v"])
        np.testing.assert_array_equal(tv.omega, d["w"])
        np.testing.assert_allclose(tv.R, d["R"], rtol=0, atol=2e-15)
        tt = log.read("truth_target")
        np.testing.assert_array_equal(tt.v, -d["v"])
        np.testing.assert_array_equal(tt.omega, -d["w"])
        np.testing.assert_array_equal(log.read("truth_d_f").v, d["v"])
        np.testing.assert_array_equal(log.read("truth_d_tau").v, d["tau"])
        np.testing.assert_array_equal(log.read("truth_eta_f").v, d["p"])
        got = log.camera_model()
        assert got.source == "camera_info" and (got.width, got.height) == (640, 480)
        np.testing.assert_array_equal(got.K, cam.K)
        np.testing.assert_array_equal(got.D, cam.D)
        assert log.warnings == []  # a clean log: nothing for the reader to complain about


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("enc", ["raw", "png", "jpeg"])
def test_images_round_trip_through_open_log(tmp_path: Path, fmt: str, enc: str) -> None:
    reader = pytest.importorskip("quadlog.bagio.reader")
    rng = np.random.default_rng(9)
    yy, xx = np.mgrid[0:60, 0:80]
    frames = [((xx * 3 + yy * (k + 1)) % 256).astype(np.uint8) for k in range(4)]
    frames[0] = rng.integers(0, 256, (60, 80), dtype=np.uint8) if enc != "jpeg" else frames[0]
    p = out_path(tmp_path, fmt)
    with LogWriter(p, fmt, image_encoding=enc, jpeg_quality=98) as w:
        for k, fr in enumerate(frames):
            w.image(T0 + k * 50_000_000, fr, log_ns=T0 + k * 50_000_000 + 3_000_000)
    with reader.open_log(p) as log:
        got = list(log.iter_images())
    assert [g.stamp_ns for g in got] == [T0 + k * 50_000_000 for k in range(4)]
    assert [g.log_ns for g in got] == [T0 + k * 50_000_000 + 3_000_000 for k in range(4)]
    for g, fr in zip(got, frames, strict=True):
        assert g.gray.dtype == np.uint8 and g.gray.shape == fr.shape
        if enc == "jpeg":
            assert np.mean(np.abs(g.gray.astype(int) - fr)) < 3.0
        else:
            np.testing.assert_array_equal(g.gray, fr)


def test_clock_offset_is_undone_by_reader_config(tmp_path: Path) -> None:
    """A sensor clock 0.3 s ahead, written by RecordingEffects, is corrected by the reader's
    ``[topics] clock_offsets_s`` with the opposite sign (config doc: "added to stamps")."""
    reader = pytest.importorskip("quadlog.bagio.reader")
    p = tmp_path / "x.mcap"
    eff = RecordingEffects(clock_offset_s={"mocap_vehicle": 0.3})
    stamps = [T0 + k * 8_333_333 for k in range(10)]
    with LogWriter(p, effects=eff) as w:
        for t in stamps:
            w.pose("mocap_vehicle", t, np.zeros(3), np.eye(3))
    with reader.open_log(p) as log:
        np.testing.assert_array_equal(log.read("mocap_vehicle").stamp_ns,
                                      np.array(stamps) + 300_000_000)
    cfg = TopicsConfig(clock_offsets_s=(("/mocap/quadrotor/pose", -0.3),))
    with reader.open_log(p, topics=cfg) as log:
        np.testing.assert_array_equal(log.read("mocap_vehicle").stamp_ns, stamps)
