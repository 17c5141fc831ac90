"""Replaying flights recorded in other layouts: a pose-only bag through --topic mappings (no
IMU, no images, low-rate poses with gaps), a PX4 ULog with a fixed pad, and the verdict of a
log flown by another controller."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _ulog_writer import hover_ulog

from quadlog.bagio import LogWriter
from quadlog.cli.main import run
from quadlog.geometry import so3


def _pose_only_bag(path: Path, rate_hz: float = 10.0, seconds: float = 6.0) -> Path:
    """OptiTrack poses only, in a layout of its own: the vehicle descending 2 m -> 1 m above
    the pad at 10 Hz with a slow yaw, a gap of 0.8 s in the middle; no IMU, no camera."""
    names = {"mocap_vehicle": "/optitrack/uav/pose", "mocap_target": "/optitrack/pad/pose"}
    n = int(seconds * rate_hz)
    with LogWriter(path, fmt="bag", topics=names) as w:
        for k in range(n):
            t = 10**9 + int(k * 1e9 / rate_hz)
            if 2.5e9 < t - 10**9 < 3.3e9:
                continue  # the gap
            z = -2.0 + 1.0 * k / n
            w.pose("mocap_vehicle", t, np.array([0.1, 0.0, z]),
                   so3.exp_so3(np.array([0.0, 0.0, 0.05 * k / rate_hz])))
            w.pose("mocap_target", t, np.zeros(3), np.eye(3))
    return path


def test_pose_only_bag_through_topic_flags(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    bag = _pose_only_bag(tmp_path / "poses.bag")
    out = tmp_path / "out"
    # the poses are not where the default layout puts them: nothing to replay without a map
    assert run(["replay", str(bag), "-s", "mocap", "-q", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--topic" in err
    code = run(["replay", str(bag), "-s", "mocap", "--topic", "mocap_vehicle=optitrack/uav/pose",
                "--topic", "mocap_target=/optitrack/pad/pose", "--rate", "50", "-q", "-o",
                str(out), "--no-report", "--no-overlay"])
    assert code == 0, capsys.readouterr().err
    d = json.loads((out / "summary.json").read_text())
    assert d["state_source"] == "mocap"
    # replayed at --rate over the poses' span, the steps before the first estimate aside
    assert d["n_steps"] > 0.8 * 50 * 5.9
    w = " | ".join(d["warnings"])
    assert "no IMU: attitude from the vehicle pose (/optitrack/uav/pose)" in w
    assert "mocap_vehicle (/optitrack/uav/pose, 10 Hz): 1 gaps (longest 0.8 s)" in w
    assert d["skipped"]["nan_steps"] > 0 and "no body rates across them" in w
    assert d["tracking"]["position_rmse_m"] is not None
    assert d["safety"]["min_clearance_m"] == pytest.approx(1.0 - 0.7, abs=0.05)


def test_ulog_replay_with_a_fixed_pad(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    ulg = hover_ulog(tmp_path / "hover.ulg")
    # no landing target in the log: the mocap source needs the fixed pad
    assert run(["replay", str(ulg), "-s", "mocap", "-q"]) == 2
    err = capsys.readouterr().err
    assert "target_position" in err and err.count("\n") == 1
    toml = tmp_path / "pad.toml"
    toml.write_text("[replay]\ntarget_position = [0.0, 0.0, 0.0]\n")
    out = tmp_path / "out"
    code = run(["replay", str(ulg), "-c", str(toml), "-s", "mocap", "-q", "-o", str(out),
                "--no-report", "--no-overlay"])
    assert code == 0, capsys.readouterr().err
    d = json.loads((out / "summary.json").read_text())
    assert d["log"]["format"] == "ulog"
    assert d["commands"]["convention"] == "normalised"
    assert d["commands"]["controller"].startswith("PX4's controller")
    v = d["verdicts"]["commands_match"]
    # n/a, or diverged when the replayed stack left its bounds on PX4's flight: never a fail
    assert v["status"] in ("n/a", "diverged") and v["reason"] == "different controller"
    assert d["verdicts"]["overall"]["status"] != "fail" or "commands_match" not in \
        d["verdicts"]["overall"]["detail"]
    w = " | ".join(d["warnings"])
    assert "thrust scaled by 32 N" in w and "an assumption" in w
    assert "fixed pad" in w
    # the vehicle's pose is the EKF's estimate, not motion capture, and the summary says so
    assert "vehicle_local_position, PX4's EKF estimate" in w
    assert d["commands"]["rates"]["topic"] == "vehicle_rates_setpoint"
    # hovering 1 m above the pad: s_z = -1 (z down)
    assert d["safety"]["min_clearance_m"] == pytest.approx(0.3, abs=0.01)
    # the table reads "different controller"
    assert run(["replay", str(ulg), "-c", str(toml), "-s", "mocap", "-o", str(out),
                "--no-report", "--no-overlay"]) == 0
    assert "different controller" in capsys.readouterr().out


def test_ulog_with_landing_target(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ulg = hover_ulog(tmp_path / "lt.ulg", landing_target=True)
    assert run(["replay", str(ulg), "-s", "mocap", "-j", "--no-report", "--no-overlay",
                "-o", str(tmp_path / "o")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["state_source"] == "mocap" and d["n_steps"] > 100


ATTITUDE_TARGET = """std_msgs/Header header
uint8 type_mask
geometry_msgs/Quaternion orientation
geometry_msgs/Vector3 body_rate
float32 thrust
"""


def test_mavros_attitude_target_is_a_thrust_only_command(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    """A mavros rig: /mavros/imu/data, vrpn bodies and the FCU's AttitudeTarget (normalised
    thrust, body rates): compared on the scaled thrust, verdict 'different controller'."""
    from quadlog.bagio import open_log

    path = tmp_path / "mavros.bag"
    names = {"imu": "/mavros/imu/data", "mocap_vehicle": "/vrpn_client_node/quad/pose",
             "mocap_target": "/vrpn_client_node/landing_pad/pose"}
    u = 1.5 * 9.81 / 40.0
    with LogWriter(path, fmt="bag", topics=names) as w:
        w.register_msgdef("mavros_msgs/msg/AttitudeTarget", ATTITUDE_TARGET)
        for k in range(200):
            t = 10**9 + k * 10_000_000
            w.imu(t, np.eye(3), np.zeros(3), np.array([0.0, 0.0, 9.81]))
            w.pose("mocap_vehicle", t, np.array([0.0, 0.0, -1.0]), np.eye(3))
            w.pose("mocap_target", t, np.zeros(3), np.eye(3))
            w.generic("/mavros/setpoint_raw/target_attitude", "mavros_msgs/msg/AttitudeTarget",
                      {"type_mask": 0, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                       "body_rate": {"x": 0.0, "y": 0.0, "z": 0.0}, "thrust": u}, stamp_ns=t)
    toml = tmp_path / "v.toml"
    toml.write_text("[vehicle]\nthrust_scale_N = 40.0\n")
    from quadlog.config import load_config

    cfg = load_config(toml)
    with open_log(path, vehicle=cfg.vehicle) as lg:
        assert lg.profile.name == "mavros"
        assert lg.roles["command"] == "/mavros/setpoint_raw/target_attitude"
        c = lg.read("command")
        np.testing.assert_allclose(c.f, 1.5 * 9.81, rtol=1e-6)
        assert np.isnan(c.tau).all()
    out = tmp_path / "out"
    assert run(["replay", str(path), "-c", str(toml), "-s", "mocap", "-q", "-o", str(out),
                "--no-report", "--no-overlay"]) == 0, capsys.readouterr().err
    d = json.loads((out / "summary.json").read_text())
    assert d["commands"]["n_compared"] > 150  # the thrust, though the torque is absent
    assert d["commands"]["torque"]["rmse_Nm"] == [None, None, None]
    assert d["commands"]["controller"].startswith("the autopilot's controller behind mavros")
    assert d["verdicts"]["commands_match"]["reason"] == "different controller"
    assert not any("logged commands are NaN" in w for w in d["warnings"])
    # the body rates it carries are compared with the replayed Omega_d (26)
    r = d["commands"]["rates"]
    assert r["topic"] == "/mavros/setpoint_raw/target_attitude" and r["n_compared"] > 150
    assert all(x is not None for x in r["rmse_rad_s"])
    assert any("body-rate setpoint RMSE" in x
               for x in d["verdicts"]["commands_match"]["details"])


def test_a_simulated_logs_own_config_is_no_user_override(tmp_path: Path) -> None:
    """/sim/config holds every key: none of them may count as the user's (its [camera] must
    not override the log's CameraInfo with a note, its target_position is no fixed pad)."""
    from quadlog.bagio import open_log
    from quadlog.config import Config, to_toml
    from quadlog.replay.configs import resolve_config

    p = tmp_path / "sim.mcap"
    with LogWriter(p, fmt="mcap") as w:
        w.generic("/sim/config", "std_msgs/msg/String", {"data": to_toml(Config())},
                  stamp_ns=10**9)
        w.imu(10**9, np.eye(3), np.zeros(3), np.zeros(3))
    with open_log(p) as lg:
        src: dict = {}
        cfg, notes = resolve_config(lg, p, None, sources=src)
    assert src["base"] == "flown" and notes == []
    assert cfg.user_set("camera") == {} and cfg.origin("replay", "target_position") is None


def test_logged_source_without_images_or_imu(tmp_path: Path) -> None:
    """The logged source needs no camera, and without an IMU takes the vehicle pose's
    attitude: a log of the onboard estimate and a mocap pose alone replays."""
    from quadlog.replay import replay

    p = tmp_path / "est.mcap"
    with LogWriter(p, fmt="mcap") as w:
        for k in range(300):
            t = 10**9 + k * 10_000_000
            w.relative_state(t, np.array([0.0, 0.0, -1.5 + 0.001 * k]), np.zeros(3))
            w.pose("mocap_vehicle", t, np.array([0.0, 0.0, -1.5]), np.eye(3))
    from quadlog.config import load_config

    cfg = load_config(overrides={"kalman": {"imu_aided": True}})
    r = replay(p, config=cfg, state_source="logged", rate_hz=100.0)
    d = r.summary.to_dict()
    assert d["state_source"] == "logged" and d["n_steps"] > 250
    assert any("imu_aided ignored" in w for w in d["warnings"])
    assert any(w.startswith("no IMU: attitude from the vehicle pose") for w in d["warnings"])
    assert d["tracking"]["position_rmse_m"] is not None
