"""ROS layouts of foreign rigs: the vehicle's pose from a tf tree (a frame pair of /tf), from
vicon_bridge's TransformStamped, from PoseWithCovarianceStamped or nav_msgs/Odometry; --topic for
every role (rate_setpoint, the truth roles); the roles' one list."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadlog.bagio import open_log
from quadlog.cli.main import run
from quadlog.config import TopicsConfig
from quadlog.errors import MissingTopicError
from quadlog.geometry import so3

N = 20
T0 = 10**9
DT = 10_000_000


def _pos(i: int) -> np.ndarray:
    return np.array([0.1 * i, -0.05 * i, 1.0 + 0.01 * i])


def _quat(i: int) -> np.ndarray:  # xyzw, a yaw of 0.02 i rad
    return np.array([0.0, 0.0, np.sin(0.01 * i), np.cos(0.01 * i)])


def _write(path: Path, fmt: str) -> Path:
    """A ROS1 bag (fmt "bag") or a rosbag2 folder ("ros2") of a foreign rig: /tf with three
    frame pairs per message (map>odom, world>base_link, world>pad), vicon_bridge's
    TransformStamped, a PoseWithCovarianceStamped and an Odometry of the same vehicle, and an
    Imu."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if fmt == "bag" else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # (not in rosbags' Noetic store)
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                       "tf2_msgs/msg/TFMessage"))
    M = ts.types
    Time = M["builtin_interfaces/msg/Time"]
    Header = M["std_msgs/msg/Header"]
    Vec3 = M["geometry_msgs/msg/Vector3"]
    Quat = M["geometry_msgs/msg/Quaternion"]
    Point = M["geometry_msgs/msg/Point"]
    Pose = M["geometry_msgs/msg/Pose"]

    def hdr(i: int, frame: str) -> Any:
        t = T0 + i * DT
        stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
        if fmt == "bag":
            return Header(seq=i, stamp=stamp, frame_id=frame)
        return Header(stamp=stamp, frame_id=frame)

    def tr(i: int, parent: str, child: str, p: np.ndarray, q: np.ndarray) -> Any:
        return M["geometry_msgs/msg/TransformStamped"](
            header=hdr(i, parent), child_frame_id=child,
            transform=M["geometry_msgs/msg/Transform"](
                translation=Vec3(x=p[0], y=p[1], z=p[2]),
                rotation=Quat(x=q[0], y=q[1], z=q[2], w=q[3])))

    def pose(i: int) -> Any:
        p, q = _pos(i), _quat(i)
        return Pose(position=Point(x=p[0], y=p[1], z=p[2]),
                    orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3]))

    cov = np.zeros(36)
    msgs: dict[str, tuple[str, list[Any]]] = {
        "/tf": ("tf2_msgs/msg/TFMessage", [M["tf2_msgs/msg/TFMessage"](transforms=[
            tr(i, "map", "odom", np.zeros(3), np.array([0, 0, 0, 1.0])),
            tr(i, "/world", "/base_link", _pos(i), _quat(i)),  # ROS1 style leading slashes
            tr(i, "world", "pad", np.array([2.0, 0, 0]), np.array([0, 0, 0, 1.0]))])
            for i in range(N)]),
        "/vicon/quad/quad": ("geometry_msgs/msg/TransformStamped",
                             [tr(i, "world", "quad", _pos(i), _quat(i)) for i in range(N)]),
        "/orb_slam/pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", [
            M["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=hdr(i, "map"), pose=M["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose(i), covariance=cov)) for i in range(N)]),
        "/groundtruth/odom": ("nav_msgs/msg/Odometry", [
            M["nav_msgs/msg/Odometry"](
                header=hdr(i, "world"), child_frame_id="base_link",
                pose=M["geometry_msgs/msg/PoseWithCovariance"](pose=pose(i), covariance=cov),
                twist=M["geometry_msgs/msg/TwistWithCovariance"](
                    twist=M["geometry_msgs/msg/Twist"](linear=Vec3(x=0, y=0, z=0),
                                                       angular=Vec3(x=0, y=0, z=0)),
                    covariance=cov)) for i in range(N)]),
        "/ctrl/rates": ("geometry_msgs/msg/Vector3Stamped", [
            M["geometry_msgs/msg/Vector3Stamped"](header=hdr(i, "base_link"),
                                                  vector=Vec3(x=0.1, y=0.2, z=0.3))
            for i in range(N)]),
        "/imu/data": ("sensor_msgs/msg/Imu", [
            M["sensor_msgs/msg/Imu"](
                header=hdr(i, "base_link"), orientation=Quat(x=0, y=0, z=0, w=1.0),
                orientation_covariance=np.zeros(9), angular_velocity=Vec3(x=0, y=0, z=0),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=Vec3(x=0, y=0, z=9.81),
                linear_acceleration_covariance=np.zeros(9)) for i in range(N)]),
    }
    if fmt == "bag":
        from rosbags.rosbag1 import Writer

        with Writer(path) as w:
            conns = {t: w.add_connection(t, ty, typestore=ts) for t, (ty, _) in msgs.items()}
            for i in range(N):
                for t, (ty, ms) in msgs.items():
                    w.write(conns[t], T0 + i * DT + 1000, ts.serialize_ros1(ms[i], ty))
    else:
        from rosbags.rosbag2 import Writer as Writer2

        with Writer2(path, version=8) as w2:
            conns = {t: w2.add_connection(t, ty, typestore=ts) for t, (ty, _) in msgs.items()}
            for i in range(N):
                for t, (ty, ms) in msgs.items():
                    w2.write(conns[t], T0 + i * DT + 1000, ts.serialize_cdr(ms[i], ty))
    return path


@pytest.fixture(scope="module", params=["bag", "ros2"])
def rig(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rig")
    return _write(d / ("rig.bag" if request.param == "bag" else "rig_ros2"), request.param)


def _expected_p() -> np.ndarray:  # the default profile's frames: ENU world -> NED
    return np.array([so3.enu_to_ned(_pos(i)) for i in range(N)])


@pytest.mark.parametrize("topic", ["/tf:world>base_link", "/vicon/quad/quad",
                                   "/orb_slam/pose", "/groundtruth/odom"])
def test_pose_roles_read_tf_transform_and_odometry_layouts(rig: Path, topic: str) -> None:
    with open_log(rig, topics=TopicsConfig(mocap_vehicle=topic),
                  origins={"mocap_vehicle": "--topic"}) as lg:
        s = lg.read("mocap_vehicle")
        assert len(s) == N
        np.testing.assert_allclose(s.p, _expected_p(), atol=1e-12)
        np.testing.assert_array_equal(s.stamp_ns, T0 + np.arange(N) * DT)  # the header stamps
        R0 = so3.R_enu_flu_to_ned_frd(so3.quat_xyzw_to_matrix(_quat(5)[None])[0])
        np.testing.assert_allclose(s.R[5], R0, atol=1e-12)


def test_tf_needs_its_frame_pair_and_names_the_pairs_it_holds(rig: Path) -> None:
    with pytest.raises(MissingTopicError, match=r"/tf .*is a tf tree.*/tf:PARENT>CHILD"):
        open_log(rig, topics=TopicsConfig(mocap_vehicle="/tf"), origins={"mocap_vehicle":
                                                                          "--topic"})
    with pytest.raises(MissingTopicError, match="names a tf frame pair, but /orb_slam/pose"):
        open_log(rig, topics=TopicsConfig(mocap_vehicle="/orb_slam/pose:world>base_link"))
    with open_log(rig, topics=TopicsConfig(mocap_vehicle="/tf:world>quad")) as lg, \
            pytest.raises(Exception, match=r"holds no transform world>quad \(the frame pairs it "
                                           r"holds: map>odom, world>base_link, world>pad\)"):
        lg.read("mocap_vehicle")


def test_two_roles_from_one_tf_tree(rig: Path) -> None:
    with open_log(rig, topics=TopicsConfig(mocap_vehicle="/tf:world>base_link",
                                           mocap_target="tf:world>pad")) as lg:
        got = lg.read_many(["mocap_vehicle", "mocap_target"])
        np.testing.assert_allclose(got["mocap_vehicle"].p, _expected_p(), atol=1e-12)
        np.testing.assert_allclose(got["mocap_target"].p, np.tile([0.0, 2.0, 0.0], (N, 1)),
                                   atol=1e-12)


def test_topic_flag_maps_every_role(rig: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # rate_setpoint and the truth roles were "unknown role" to --topic
    assert run(["info", str(rig), "--topic", "truth_vehicle=/groundtruth/odom",
                "--topic", "mocap_vehicle=/tf:world>base_link", "-j"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    why = {r["role"]: r["topic"] for r in d["role_details"]}
    assert why["truth_vehicle"] == "/groundtruth/odom" and why["mocap_vehicle"] == "/tf"
    with open_log(rig, topics=TopicsConfig(rate_setpoint="/ctrl/rates")) as lg:
        # another controller's body-rate setpoints, FLU -> FRD
        np.testing.assert_allclose(lg.read("rate_setpoint").v, np.tile([0.1, -0.2, -0.3],
                                                                       (N, 1)))
    from quadlog.cli.options import parse_topics

    assert parse_topics(["rate_setpoint=/x", "truth_d_f=/y", "battery=/b"]) == {
        "rate_setpoint": "/x", "truth_d_f": "/y", "battery": "/b"}


def test_the_roles_one_list() -> None:
    from dataclasses import fields

    from quadlog.bagio.profiles import ROLE_TYPES
    from quadlog.cli.options import TOPIC_ROLES
    from quadlog.roles import ROLES

    assert set(ROLE_TYPES) == set(ROLES) and TOPIC_ROLES == ROLES
    keys = {f.name for f in fields(TopicsConfig)} - {"profile", "frames", "clock_offsets_s"}
    assert keys == set(ROLES)


def test_config_hash_ignores_unset_role_overrides() -> None:
    """A role at its default is the absence of a key: adding a role to the list changes no
    hash (the hash is over quadlog.config.result_dict); a set override does change it."""
    from quadlog.config import Config, config_hash, result_dict

    c = Config()
    assert "imu" not in result_dict(c)["topics"] and "profile" in result_dict(c)["topics"]
    c2 = c.with_overrides({"topics": {"rate_setpoint": "/x"}})
    assert config_hash(c2) != config_hash(c)
    from quadlog.batch import stable_config_hash

    assert stable_config_hash(c) == config_hash(c)


def test_init_ranks_vehicle_candidates_and_stubs_the_pad(rig: Path, tmp_path: Path) -> None:
    """The rig has no target pose and four vehicle pose candidates: init suggested the
    alphabetically first, the ORB-SLAM estimate, and no pad."""
    out = tmp_path / "q.toml"
    assert run(["init", str(rig), "-o", str(out), "--force"]) == 0
    text = out.read_text()
    line = next(x for x in text.splitlines() if x.startswith("# mocap_vehicle ="))
    assert line.startswith('# mocap_vehicle = "/groundtruth/odom"'), line
    assert line.index("/vicon/quad/quad") < line.index("/orb_slam/pose")
    assert "[replay]" in text and "# target_position = [0.0, 0.0, 0.0]" in text
    from quadlog.config import load_config

    cfg = load_config(out)
    assert cfg.origin("replay", "target_position") is None  # a stub, not a setting


def test_rank_candidates() -> None:
    from quadlog.cli.cmd_init import rank_candidates

    c = ["/orb_slam/pose", "/vrpn_client_node/pad/pose", "/vrpn_client_node/quad/pose",
         "/odom", "/gazebo/groundtruth"]
    assert rank_candidates("mocap_vehicle", c) == [
        "/gazebo/groundtruth", "/vrpn_client_node/quad/pose", "/odom", "/orb_slam/pose",
        "/vrpn_client_node/pad/pose"]
    assert rank_candidates("mocap_target", c)[0] == "/vrpn_client_node/pad/pose"


def test_a_frame_pair_of_a_real_old_tf_tree(real_bags: Path) -> None:
    """rosbag.js' example bag: /tf is the old tf/tfMessage, world>turtle1 and world>turtle2
    1344 times each."""
    p = real_bags / "rosbagjs_example-lz4.bag"
    with open_log(p, topics=TopicsConfig(mocap_vehicle="/tf:world>turtle1",
                                         mocap_target="/tf:world>turtle2")) as lg:
        got = lg.read_many(["mocap_vehicle", "mocap_target"])
        assert len(got["mocap_vehicle"]) == len(got["mocap_target"]) == 1344
        assert np.isfinite(got["mocap_vehicle"].p).all()
        assert not np.allclose(got["mocap_vehicle"].p, got["mocap_target"].p)
