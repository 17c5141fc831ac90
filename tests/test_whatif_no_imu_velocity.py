"""d_f of (4b) without an accelerometer: from the pose topic's logged velocity differentiated
once where it has one (nav_msgs/Odometry twist, PX4 vehicle_local_position vx, vy, vz), else the
positions twice, with a Savitzky-Golay window chosen from the track's rate and noise (the least
estimated error), stated in whatif.json. The fixed 0.5 s window on 50 Hz positions kept 13 % of
a 3 Hz force."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio.streams import CommandStream, PoseStream
from quadlog.config import Config
from quadlog.whatif.filters import lowpass, savgol
from quadlog.whatif.reconstruct import reconstruct

F_MPS2, F_HZ = 2.0, 3.0  # the sinusoidal force on x, a fast axis
POSE_HZ, CMD_HZ, T_S = 50.0, 100.0, 8.0


def _stream(cls, ns, **kw):
    return cls(stamp_ns=ns, log_ns=ns.copy(), header_ns=ns.copy(), **kw)


def _streams(velocity: str = "world", seed: int = 0, yaw: float = 0.0) -> tuple[dict, Config]:
    """A level hover (R = I, f = m g, tau = 0) pushed along x by d_f = F sin(w t): by (4b),
    dv/dt = g e3 - (f/m) R e3 + d_f = d_f, so x = -F/w^2 sin(w t), v_x = -F/w cos(w t).
    Mocap 0.5 mm, velocity 5 mm/s of white noise. ``velocity``: "world", "none", "body" (the
    twist in a body frame yawed by ``yaw``, read as a world one)."""
    cfg = Config()
    rng = np.random.default_rng(seed)
    w = 2 * math.pi * F_HZ
    base = 1_000_000_000
    tc = np.arange(0.0, T_S, 1 / CMD_HZ)
    c_ns = base + np.round(tc * 1e9).astype(np.int64)
    m, g = cfg.vehicle.m, cfg.vehicle.g
    cmd = _stream(CommandStream, c_ns, topic="/controller/command", role="command",
                  f=np.full(tc.size, m * g), tau=np.zeros((tc.size, 3)))
    tp = np.arange(0.0, T_S, 1 / POSE_HZ)
    p_ns = base + np.round(tp * 1e9).astype(np.int64)
    p = np.zeros((tp.size, 3))
    p[:, 0] = -F_MPS2 / w**2 * np.sin(w * tp)
    p[:, 2] = -1.5
    v = np.zeros((tp.size, 3))
    v[:, 0] = -F_MPS2 / w * np.cos(w * tp)
    R = np.repeat(np.eye(3)[None], tp.size, 0)
    p_meas = p + rng.normal(0, 5e-4, p.shape)
    v_meas = v + rng.normal(0, 5e-3, v.shape)
    if velocity == "body":
        c, s = math.cos(yaw), math.sin(yaw)
        v_meas = v_meas @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    kw = {} if velocity == "none" else {"v": v_meas}
    veh = _stream(PoseStream, p_ns, topic="/mocap/quadrotor/odom", role="mocap_vehicle",
                  p=p_meas, R=R, **kw)
    tgt = _stream(PoseStream, p_ns, topic="/mocap/target/pose", role="mocap_target",
                  p=np.zeros((tp.size, 3)), R=R.copy())
    return {"command": cmd, "mocap_vehicle": veh, "mocap_target": tgt}, cfg


def _amplitude(t: np.ndarray, x: np.ndarray) -> float:
    """The amplitude of x's component at F_HZ (least squares on sin and cos)."""
    w = 2 * math.pi * F_HZ
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    c, *_ = np.linalg.lstsq(A, x, rcond=None)
    return float(math.hypot(c[0], c[1]))


def _truth_amplitude(rec) -> float:
    t = rec.t_s
    truth = np.zeros((t.size, 3))
    truth[:, 0] = F_MPS2 * np.sin(2 * math.pi * F_HZ * (t + 0.0))
    lp = lowpass(t, truth, rec.bandwidth_hz)  # the definition of the low-passed d_f
    inner = (t > 1.0) & (t < t[-1] - 1.0)
    return _amplitude(t[inner], lp[inner, 0])


def _rec_amplitude(rec) -> float:
    inner = (rec.t_s > 1.0) & (rec.t_s < rec.t_s[-1] - 1.0)
    return _amplitude(rec.t_s[inner], rec.d_f[inner, 0])


def test_logged_velocity_keeps_a_fast_force_and_the_fixed_window_loses_it() -> None:
    streams, cfg = _streams("world")
    rec = reconstruct(streams, cfg)
    truth = _truth_amplitude(rec)
    got = _rec_amplitude(rec)
    sm = rec.d_f_smoothing
    assert sm["velocity_source"] == "logged /mocap/quadrotor/odom"
    assert "differentiated once" in rec.sources["d_f"]
    assert abs(got / truth - 1.0) < 0.05, (got, truth, sm)  # within 5 % of the truth
    assert sm["window_s"] < 0.5 and sm["rate_hz"] == pytest.approx(POSE_HZ)
    # the fixed 0.5 s window on the 50 Hz positions, differentiated twice, as before: most of
    # the force is lost
    tp = (streams["mocap_vehicle"].stamp_ns - streams["command"].stamp_ns[0]) * 1e-9
    old = savgol(tp, streams["mocap_vehicle"].p, 0.5, 3, "old")
    a_old = lowpass(old.t, old.a, rec.bandwidth_hz, rec.t_s)
    inner = (rec.t_s > 1.0) & (rec.t_s < rec.t_s[-1] - 1.0)
    assert _amplitude(rec.t_s[inner], a_old[inner, 0]) < 0.5 * truth


def test_without_a_velocity_the_positions_are_differentiated_twice_on_an_adapted_window(
        ) -> None:
    streams, cfg = _streams("none")
    rec = reconstruct(streams, cfg)
    sm = rec.d_f_smoothing
    assert sm["velocity_source"] == "differentiated"
    assert "differentiated twice" in rec.sources["d_f"]
    assert sm["window_s"] < 0.5  # the 3 Hz content beats the noise: a short window
    assert abs(_rec_amplitude(rec) / _truth_amplitude(rec) - 1.0) < 0.15


def test_a_velocity_in_another_frame_is_refused_and_said() -> None:
    streams, cfg = _streams("body", yaw=math.pi / 2)
    rec = reconstruct(streams, cfg)
    assert rec.d_f_smoothing["velocity_source"] == "differentiated"
    assert any("differs from the derivative of its positions" in a for a in rec.assumptions)


def test_whatif_json_states_the_d_f_velocity_and_window(tmp_path: Path) -> None:
    import json

    from quadlog.whatif import whatif
    from quadlog.whatif.load import read_streams  # noqa: F401 - the reader's roles

    streams, cfg = _streams("world")
    rec = reconstruct(streams, cfg)
    whatif("x.mcap", [], baseline_config=cfg, reconstruction=rec, out_dir=tmp_path,
           reconstruct_only=True, report=False, overlay=False)
    doc = json.loads((tmp_path / "whatif.json").read_text())
    sm = doc["reconstruction"]["d_f_smoothing"]
    assert sm["velocity_source"] == "logged /mocap/quadrotor/odom"
    assert 0 < sm["window_s"] < 0.5 and sm["rate_hz"] == pytest.approx(POSE_HZ)


def test_the_odometry_twist_and_px4_local_velocity_reach_the_pose_stream() -> None:
    """nav_msgs/Odometry as the vehicle's pose: twist.linear is its world velocity (converted
    to the paper's frames with the position); a PoseStamped has none (NaN)."""
    from quadlog.bagio.reader import Log

    V = np.zeros((2, 13))
    V[:, 0:3] = [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]
    V[:, 6] = 1.0  # qw
    V[:, 7:10] = [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]]
    lg = Log.__new__(Log)
    lg.frames = "enu_flu"
    f = Log._fields(lg, "mocap_vehicle", "/odom", "odom", V)
    assert np.allclose(f["v"], [[0.2, 0.1, -0.3]] * 2)  # ENU -> NED
    assert np.allclose(f["p"], [[2.0, 1.0, -3.0]] * 2)
    ns = np.array([1, 2], dtype=np.int64)
    ps = PoseStream(stamp_ns=ns, log_ns=ns, header_ns=ns, p=np.zeros((2, 3)),
                    R=np.repeat(np.eye(3)[None], 2, 0))
    assert ps.v.shape == (2, 3) and np.isnan(ps.v).all() and not ps.has_velocity
    assert ps.take(np.array([True, False])).v.shape == (1, 3)


def test_px4_vehicle_local_position_velocity_is_gated_by_its_valid_flags() -> None:
    from quadlog.bagio.ulog_roles import _velocity

    d = {"vx": np.array([1.0, 2.0, 3.0]), "vy": np.array([0.5, 0.5, 0.5]),
         "vz": np.array([-1.0, -1.0, -1.0]), "v_xy_valid": np.array([1, 0, 1]),
         "v_z_valid": np.array([1, 1, 0])}
    ok = np.array([True, True, True])
    v = _velocity("vehicle_local_position", d, ok, np.repeat(np.eye(3)[None], 3, 0))
    assert np.allclose(v[0], [1.0, 0.5, -1.0])
    assert np.isnan(v[1, :2]).all() and v[1, 2] == -1.0
    assert np.isnan(v[2, 2]) and np.allclose(v[2, :2], [3.0, 0.5])
    # VehicleOdometry in the body frame (velocity_frame 3) is rotated into the world
    yaw90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    d2 = {"velocity[0]": np.array([1.0]), "velocity[1]": np.array([0.0]),
          "velocity[2]": np.array([0.0]), "velocity_frame": np.array([3])}
    v2 = _velocity("vehicle_odometry", d2, np.array([True]), yaw90[None])
    assert np.allclose(v2, [[0.0, 1.0, 0.0]])


def test_a_real_px4_log_exposes_vehicle_local_positions_velocity(shared_dir: Path) -> None:
    """sample_px4_events.ulg: the vehicle's pose is vehicle_local_position, whose vx, vy, vz
    reach the stream; its accelerometer gives d_f (no differentiation: said so), and without
    the IMU the reconstruction differentiates the logged velocity once."""
    log = shared_dir / "data" / "real-logs" / "sample_px4_events.ulg"
    if not log.is_file():
        pytest.skip(f"{log}: not there")
    from quadlog.bagio import open_log
    from quadlog.whatif.api import _reconstruct

    cfg = Config().with_overrides({"replay": {"target_position": [0.0, 0.0, 0.0]}})
    with open_log(str(log)) as lg:
        mv = lg.read("mocap_vehicle")
    assert mv.topic == "vehicle_local_position" and mv.has_velocity
    rec, *_ = _reconstruct(str(log), log, cfg, "auto", {"path": str(log)}, (), None)
    assert rec.d_f_smoothing["velocity_source"].startswith("none: the accelerometer")
    assert rec.d_f_smoothing["logged_velocity"].startswith("vehicle_local_position (not needed")
    from quadlog.whatif.load import read_streams

    with open_log(str(log)) as lg:
        streams = read_streams(lg)
        from quadlog.replay.inputs import pad_position
        from quadlog.whatif.load import pad_target

        streams["mocap_target"] = pad_target(streams["mocap_vehicle"], pad_position(lg, cfg))
    no_imu = {k: v for k, v in streams.items() if k != "imu"}
    r1 = reconstruct(no_imu, cfg)
    assert r1.d_f_smoothing["velocity_source"] == "logged vehicle_local_position"
    assert "logged velocity differentiated once" in r1.sources["d_f"]
