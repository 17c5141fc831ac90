"""Round trips through quadlog's LogWriter (every format, both frame conventions, the mavros and
px4 profiles, split logs): what is written in the paper's frames is read back equal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log
from quadlog.camera import CameraModel
from quadlog.config import CameraConfig, TopicsConfig
from quadlog.geometry import so3

N = 120
T0 = 1_700_000_000_000_000_000


def _signals(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"t": T0 + np.arange(N, dtype=np.int64) * 10_000_000,
            "R": so3.exp_so3(rng.normal(size=(N, 3))), "Rt": so3.exp_so3(rng.normal(size=(N, 3))),
            "w": rng.normal(size=(N, 3)), "a": rng.normal(size=(N, 3)),
            "p": rng.normal(size=(N, 3)), "q": rng.normal(size=(N, 3)),
            "f": 10 + rng.random(N), "v": rng.normal(size=(N, 3))}


def _write_all(path: Path, fmt: str, sig: dict[str, np.ndarray], **kw: object) -> None:
    cam = CameraModel(K=np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]]),
                      D=np.array([0.1, -0.01, 0.001, 0.002, 0.0]), width=640, height=480,
                      source="camera_info")
    with LogWriter(path, fmt=fmt, overwrite=True, **kw) as w:  # type: ignore[arg-type]
        for i in range(N):
            t = int(sig["t"][i])
            w.imu(t, sig["R"][i], sig["w"][i], sig["a"][i], log_ns=t + 1000)
            w.pose("mocap_vehicle", t, sig["p"][i], sig["R"][i])
            w.pose("mocap_target", t, sig["q"][i], sig["Rt"][i])
            w.tag_pose(t, sig["p"][i], sig["Rt"][i])
            w.command(t, float(sig["f"][i]), sig["w"][i])
            w.relative_state(t, sig["p"][i] - sig["q"][i], sig["v"][i])
            w.relative_velocity(t, sig["v"][i])
            w.truth_odom("truth_vehicle", t, sig["p"][i], sig["v"][i], sig["R"][i], sig["w"][i])
            w.truth_vector("truth_d_f", t, sig["a"][i])
            w.truth_vector("truth_d_tau", t, sig["w"][i])
            w.truth_vector("truth_eta_f", t, sig["v"][i])
            if i % 20 == 0:
                w.image(t, np.full((48, 64), i, dtype=np.uint8))
                w.camera_info(t, cam)


def _check_all(log: object, sig: dict[str, np.ndarray]) -> None:
    lg: object = log
    imu = lg.read("imu")  # type: ignore[attr-defined]
    assert np.array_equal(imu.stamp_ns, sig["t"])
    assert np.array_equal(imu.log_ns, sig["t"] + 1000)
    assert np.allclose(imu.R, sig["R"], atol=1e-12)
    assert np.array_equal(imu.omega, sig["w"]) and np.array_equal(imu.accel, sig["a"])
    mv, mt = lg.read("mocap_vehicle"), lg.read("mocap_target")  # type: ignore[attr-defined]
    assert np.array_equal(mv.p, sig["p"]) and np.allclose(mv.R, sig["R"], atol=1e-12)
    assert np.array_equal(mt.p, sig["q"]) and np.allclose(mt.R, sig["Rt"], atol=1e-12)
    tp = lg.read("tag_pose")  # type: ignore[attr-defined]
    assert np.array_equal(tp.p, sig["p"]) and np.allclose(tp.R, sig["Rt"], atol=1e-12)
    cmd = lg.read("command")  # type: ignore[attr-defined]
    assert np.array_equal(cmd.f, sig["f"]) and np.array_equal(cmd.tau, sig["w"])
    rs = lg.read("relative_state")  # type: ignore[attr-defined]
    assert np.allclose(rs.s, sig["p"] - sig["q"], atol=1e-15)
    assert np.array_equal(rs.e_v, sig["v"])
    assert np.array_equal(lg.read("relative_velocity").v, sig["v"])  # type: ignore[attr-defined]
    tv = lg.read("truth_vehicle")  # type: ignore[attr-defined]
    assert np.array_equal(tv.p, sig["p"]) and np.array_equal(tv.v, sig["v"])
    assert np.allclose(tv.R, sig["R"], atol=1e-12) and np.array_equal(tv.omega, sig["w"])
    assert np.array_equal(lg.read("truth_d_f").v, sig["a"])  # type: ignore[attr-defined]
    assert np.array_equal(lg.read("truth_d_tau").v, sig["w"])  # type: ignore[attr-defined]
    assert np.array_equal(lg.read("truth_eta_f").v, sig["v"])  # type: ignore[attr-defined]
    frames = list(lg.iter_images())  # type: ignore[attr-defined]
    assert [int(f.gray[0, 0]) for f in frames] == list(range(0, N, 20))
    assert all(f.gray.shape == (48, 64) for f in frames)
    cam = lg.camera_model(CameraConfig())  # type: ignore[attr-defined]
    # the CameraInfo is 640x480, the frames 64x48: the same lens scaled by 0.1, with a warning
    assert cam.source == "camera_info" and (cam.width, cam.height) == (64, 48)
    assert cam.fx == pytest.approx(50.0) and cam.fy == pytest.approx(51.0)
    assert any("K scaled by 0.1" in w for w in lg.warnings)  # type: ignore[attr-defined]
    assert np.allclose(cam.D, [0.1, -0.01, 0.001, 0.002, 0.0])


@pytest.mark.parametrize("fmt,expect", [("mcap", "mcap"), ("bag", "ros1bag"),
                                        ("ros2", "ros2-mcap")])
def test_roundtrip_default_profile(tmp_path: Path, fmt: str, expect: str) -> None:
    sig = _signals()
    p = tmp_path / {"mcap": "a.mcap", "bag": "a.bag", "ros2": "a_ros2"}[fmt]
    _write_all(p, fmt, sig)
    with open_log(p) as log:
        assert log.format == expect and log.profile.name == "default"
        # the span comes from the index/summary (no scan yet) and matches the messages
        assert log.start_ns == int(sig["t"][0]) and log.end_ns == int(sig["t"][-1]) + 1000
        _check_all(log, sig)
        info = log.check_stamps()
        assert info["/imu/data"].count == N and info["/imu/data"].rate_hz == pytest.approx(100.0)
        assert info["/imu/data"].stamps is not None and info["/imu/data"].stamps.problems == 0
        assert log.duration_s == pytest.approx((N - 1) * 0.01 + 1e-6, abs=1e-9)


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_roundtrip_ned_frd(tmp_path: Path, fmt: str) -> None:
    sig = _signals(1)
    p = tmp_path / f"n.{fmt}"
    _write_all(p, fmt, sig, frames="ned_frd")
    with open_log(p, topics=TopicsConfig(frames="ned_frd")) as log:
        _check_all(log, sig)
    # read as if ENU/FLU, the same numbers come back converted once: T_W R T_B, etc.
    with open_log(p) as log:
        imu = log.read("imu")
        assert np.allclose(imu.R, so3.T_W @ sig["R"] @ so3.T_B, atol=1e-12)
        assert np.array_equal(imu.omega, so3.flu_to_frd(sig["w"]))
        assert np.array_equal(log.read("mocap_vehicle").p, so3.enu_to_ned(sig["p"]))


def test_mavros_profile_auto_detected(tmp_path: Path) -> None:
    sig = _signals(2)
    p = tmp_path / "mavros.bag"
    topics = {"imu": "/mavros/imu/data", "mocap_vehicle": "/vrpn_client_node/quad1/pose",
              "mocap_target": "/vrpn_client_node/landing_pad/pose"}
    with LogWriter(p, fmt="bag", topics=topics) as w:
        for i in range(N):
            t = int(sig["t"][i])
            w.imu(t, sig["R"][i], sig["w"][i], sig["a"][i])
            w.pose("mocap_vehicle", t, sig["p"][i], sig["R"][i])
            w.pose("mocap_target", t, sig["q"][i], sig["Rt"][i])
    with open_log(p) as log:
        assert log.profile.name == "mavros"
        assert log.roles == {"imu": "/mavros/imu/data",
                             "mocap_vehicle": "/vrpn_client_node/quad1/pose",
                             "mocap_target": "/vrpn_client_node/landing_pad/pose"}
        assert np.array_equal(log.read("mocap_target").p, sig["q"])
        assert np.allclose(log.read("imu").R, sig["R"], atol=1e-12)
        # why command stays unmapped (mavros' AttitudeTarget would be taken, normalised)
        assert any("no command topic" in n and "AttitudeTarget" in n for n in log.notes)
    with open_log(p, profile="default") as log:  # by-type fallback still finds the IMU
        assert log.roles == {"imu": "/mavros/imu/data"}


PX4_ODOM = """uint64 timestamp
uint64 timestamp_sample
uint8 POSE_FRAME_NED = 1
uint8 pose_frame
float32[3] position
float32[4] q
uint8 VELOCITY_FRAME_NED = 1
uint8 velocity_frame
float32[3] velocity
float32[3] angular_velocity
float32[3] position_variance
float32[3] orientation_variance
float32[3] velocity_variance
uint8 reset_counter
int8 quality
"""


def test_px4_profile_from_embedded_definitions(tmp_path: Path) -> None:
    """px4_msgs are unknown to rosbags' stores: they must decode from the MCAP schema; NED/FRD
    values come through unconverted, stamps from ``timestamp`` [us]."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(PX4_ODOM, "px4_msgs/msg/VehicleOdometry"))
    cls = store.types["px4_msgs/msg/VehicleOdometry"]
    sig = _signals(3)
    qwxyz = so3.matrix_to_quat_wxyz(sig["R"]).astype(np.float32)
    p = tmp_path / "px4.mcap"
    z3 = np.zeros(3, np.float32)
    with p.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema("px4_msgs/msg/VehicleOdometry", "ros2msg", PX4_ODOM.encode())
        cid = w.register_channel("/fmu/out/vehicle_odometry", "cdr", sid)
        for i in range(N):
            us = 5_000_000 + i * 10_000
            m = cls(timestamp=us, timestamp_sample=us, pose_frame=1,
                    position=sig["p"][i].astype(np.float32), q=qwxyz[i], velocity_frame=1,
                    velocity=sig["v"][i].astype(np.float32),
                    angular_velocity=sig["w"][i].astype(np.float32), position_variance=z3,
                    orientation_variance=z3, velocity_variance=z3, reset_counter=0, quality=0)
            w.add_message(cid, log_time=T0 + i, data=bytes(store.serialize_cdr(m, cls.__msgtype__)),
                          publish_time=T0 + i)
        w.finish()
    with open_log(p) as log:
        assert log.profile.name == "px4" and log.frames == "ned_frd"
        assert log.roles["imu"] == log.roles["mocap_vehicle"] == "/fmu/out/vehicle_odometry"
        imu = log.read("imu")
        assert np.array_equal(imu.stamp_ns, (5_000_000 + np.arange(N) * 10_000) * 1000)
        assert np.allclose(imu.R, sig["R"], atol=1e-6)
        assert np.allclose(imu.omega, sig["w"], atol=1e-6) and np.all(np.isnan(imu.accel))
        assert np.allclose(log.read("mocap_vehicle").p, sig["p"], atol=1e-6)
        info = log.check_stamps()["/fmu/out/vehicle_odometry"]
        assert info.stamps is not None and info.stamps.source == "px4"
        assert info.rate_hz == pytest.approx(100.0)


def test_split_log_clock_offset_and_log_time(tmp_path: Path) -> None:
    sig = _signals(4)
    a, b = tmp_path / "part_0.bag", tmp_path / "part_1.bag"
    for path, sl in ((a, slice(0, N // 2)), (b, slice(N // 2, N))):
        with LogWriter(path, fmt="bag") as w:
            for i in range(N)[sl]:
                w.imu(int(sig["t"][i]), sig["R"][i], sig["w"][i], sig["a"][i],
                      log_ns=int(sig["t"][i]) + 7)
    cfg = TopicsConfig(clock_offsets_s=(("/imu/data", 0.25),))
    with open_log([b, a], topics=cfg) as log:
        assert log.format == "multi"
        imu = log.read("imu")
        assert np.array_equal(imu.stamp_ns, sig["t"] + 250_000_000)
        assert np.array_equal(imu.header_ns, sig["t"])
        assert np.array_equal(imu.omega, sig["w"])
        by_log = log.read("imu", stamps="log")
        assert np.array_equal(by_log.stamp_ns, sig["t"] + 7 + 250_000_000)
    # an offset may also be given per role
    with open_log([a, b], topics=TopicsConfig(clock_offsets_s=(("imu", -0.5),))) as log:
        assert np.array_equal(log.read("imu").stamp_ns, sig["t"] - 500_000_000)


def _mcap_to_db3(src: Path, dst: Path) -> None:
    """Copy the CDR messages of a ROS2 MCAP into a rosbag2 sqlite3 folder (rosbags' writer)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with src.open("rb") as fh, Writer(dst, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns: dict[int, object] = {}
        for sch, ch, msg in make_reader(fh).iter_messages(log_time_order=True):
            if ch.id not in conns:
                conns[ch.id] = w.add_connection(ch.topic, sch.name, typestore=store)
            w.write(conns[ch.id], msg.log_time, msg.data)  # type: ignore[arg-type]


def test_roundtrip_rosbag2_sqlite3(tmp_path: Path) -> None:
    sig = _signals(5)
    _write_all(tmp_path / "a.mcap", "mcap", sig)
    _mcap_to_db3(tmp_path / "a.mcap", tmp_path / "db3_bag")
    with open_log(tmp_path / "db3_bag") as log:
        assert log.format == "ros2-sqlite3"
        assert not any("QoS" in w or "promises" in w for w in log.warnings), log.warnings
        _check_all(log, sig)


def test_roundtrip_mcap_ros1_encoding(tmp_path: Path) -> None:
    """ROS1 messages in MCAP (``mcap convert`` of a .bag): ros1msg schemas, ros1 encoding."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    sig = _signals(6)
    Imu = store.types["sensor_msgs/msg/Imu"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    Q, V3 = store.types["geometry_msgs/msg/Quaternion"], store.types["geometry_msgs/msg/Vector3"]
    R_enu = so3.R_ned_frd_to_enu_flu(sig["R"])
    q = so3.matrix_to_quat_xyzw(R_enu)
    w_flu, a_flu = so3.frd_to_flu(sig["w"]), so3.frd_to_flu(sig["a"])
    text, _md5 = store.generate_msgdef("sensor_msgs/msg/Imu", ros_version=1)
    p = tmp_path / "ros1.mcap"
    with p.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1")
        sid = w.register_schema("sensor_msgs/Imu", "ros1msg", text.encode())
        cid = w.register_channel("/imu/data", "ros1", sid)
        z9 = np.zeros(9)
        for i in range(N):
            t = int(sig["t"][i])
            m = Imu(header=Header(seq=i, stamp=Time(sec=t // 10**9, nanosec=t % 10**9),
                                  frame_id="base_link"),
                    orientation=Q(x=q[i, 0], y=q[i, 1], z=q[i, 2], w=q[i, 3]),
                    orientation_covariance=z9,
                    angular_velocity=V3(x=w_flu[i, 0], y=w_flu[i, 1], z=w_flu[i, 2]),
                    angular_velocity_covariance=z9,
                    linear_acceleration=V3(x=a_flu[i, 0], y=a_flu[i, 1], z=a_flu[i, 2]),
                    linear_acceleration_covariance=z9)
            data = bytes(store.serialize_ros1(m, "sensor_msgs/msg/Imu"))
            w.add_message(cid, log_time=t, data=data, publish_time=t)
        w.finish()
    with open_log(p) as log:
        assert log.format == "mcap" and log.topics["/imu/data"].encoding == "ros1"
        imu = log.read("imu")
        assert np.array_equal(imu.stamp_ns, sig["t"])
        assert np.allclose(imu.R, sig["R"], atol=1e-12)
        assert np.allclose(imu.omega, sig["w"], atol=1e-15)
        assert np.allclose(imu.accel, sig["a"], atol=1e-15)


@pytest.mark.parametrize("fmt,compression", [("mcap", "lz4"), ("mcap", "none"),
                                             ("bag", "bz2"), ("bag", "none")])
def test_roundtrip_compressions(tmp_path: Path, fmt: str, compression: str) -> None:
    sig = _signals(7)
    p = tmp_path / f"c.{fmt}"
    _write_all(p, fmt, sig, compression=compression, chunk_size=4096)
    with open_log(p) as log:
        _check_all(log, sig)


def test_unindexed_bag_is_read_by_scanning(tmp_path: Path) -> None:
    """A bag whose recorder died before writing the index (index_pos = 0) still reads."""
    sig = _signals(8)
    p = tmp_path / "u.bag"
    _write_all(p, "bag", sig, chunk_size=4096)
    data = bytearray(p.read_bytes())
    k = data.find(b"index_pos=", 0, 4096)
    assert k > 0
    data[k + 10:k + 18] = bytes(8)
    p.write_bytes(bytes(data))
    with open_log(p) as log:
        assert any("unindexed" in w for w in log.warnings), log.warnings
        _check_all(log, sig)
        assert log.check_stamps()["/imu/data"].count == N


PX4_THRUST = """uint64 timestamp
uint64 timestamp_sample
float32[3] xyz
"""


def test_px4_bridge_thrust_setpoint_is_a_normalised_command(tmp_path: Path) -> None:
    """/fmu/out/vehicle_thrust_setpoint (normalised, FRD z up-negative) -> f [N] by the
    [vehicle] scale, torque not carried."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from quadlog.config import VehicleConfig

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(PX4_THRUST, "px4_msgs/msg/VehicleThrustSetpoint"))
    cls = store.types["px4_msgs/msg/VehicleThrustSetpoint"]
    p = tmp_path / "px4_thrust.mcap"
    with p.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema("px4_msgs/msg/VehicleThrustSetpoint", "ros2msg",
                                PX4_THRUST.encode())
        cid = w.register_channel("/fmu/out/vehicle_thrust_setpoint", "cdr", sid)
        for i in range(20):
            us = 5_000_000 + i * 10_000
            m = cls(timestamp=us, timestamp_sample=us,
                    xyz=np.array([0.0, 0.0, -0.5], np.float32))
            w.add_message(cid, log_time=T0 + i, data=bytes(store.serialize_cdr(m, cls.__msgtype__)),
                          publish_time=T0 + i)
        w.finish()
    with open_log(p, vehicle=VehicleConfig(thrust_scale_N=30.0)) as log:
        assert log.profile.name == "px4"
        assert log.roles["command"] == "/fmu/out/vehicle_thrust_setpoint"
        c = log.read("command")
        assert np.allclose(c.f, 15.0) and np.isnan(c.tau).all()
        assert log.command_convention == "normalised"
