"""PX4 ULog layouts read as PX4 writes them: the IMU at sensor_combined's rate with the attitude
slerped to it, the EKF's validity flags, the external pose topics before the EKF estimate (and
the EKF's note reaching the outputs), the commands' scale from the log's own hover thrust, the
log's span from its data, and pyulog's prints turned into warnings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _ulog_writer import hover_topics, hover_ulog, write_ulog

from quadlog.bagio import open_log
from quadlog.cli.main import run
from quadlog.config import TopicsConfig, VehicleConfig
from quadlog.errors import MissingTopicError

U_F = 1.5 * 9.81 / 32.0  # hover_ulog's normalised thrust


def _one(t_us: int, name: str = "x") -> tuple[list[tuple[str, str]], dict[str, np.ndarray]]:
    return ([("uint64_t", "timestamp"), ("float", name)],
            {"timestamp": np.array([t_us], dtype=np.uint64), name: np.zeros(1)})


def test_span_is_the_datas_not_a_stray_record(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A mission item stamped 1000 s later (another boot's clock), a record stamped 0 and a
    message published before logging started leave the log's span at its data's 2 s."""
    topics = hover_topics()
    topics["mission"] = _one(1_000_000_000, "count")
    topics["parameter_update"] = _one(0, "instance")
    topics["vehicle_command"] = _one(200_000, "command")  # latched: before the logging start
    p = write_ulog(tmp_path / "stray.ulg", topics)
    with open_log(p) as lg:
        assert lg.duration_s == pytest.approx(1.995)
        assert lg.start_ns == 1_000_000_000
        assert any(n.startswith("mission: 1 record(s) stamped at 1000.000 s") for n in lg.notes)
    assert run(["info", str(p), "-j"]) == 0
    assert json.loads(capsys.readouterr().out)["duration_s"] == pytest.approx(1.995)


def test_span_keeps_a_logging_gap() -> None:
    """A gap in the middle of the data is no stray record: both sides are many records."""
    from quadlog.bagio.ulog import data_span

    a = np.arange(1000) * 10_000 + 1_000_000
    b = np.arange(1000) * 10_000 + 60_000_000
    lo, hi, notes = data_span({"a": a, "b": b}, 1_000_000)  # type: ignore[misc]
    assert (lo, hi) == (1_000_000, int(b[-1])) and notes == []


def test_imu_accelerometer_at_its_own_sample_time(tmp_path: Path) -> None:
    """sensor_combined's accelerometer sample is timestamp + accelerometer_timestamp_relative:
    a ramp recorded 2 ms after each gyro stamp, read back at the gyro stamps, is the ramp."""
    topics = hover_topics()
    fields, cols = topics["sensor_combined"]
    t = cols["timestamp"].astype(float) * 1e-6
    cols["accelerometer_timestamp_relative"] = np.full(t.size, 2000, dtype=np.int32)
    acc = np.zeros((t.size, 3))
    acc[:, 0] = 3.0 * (t + 0.002)
    cols["accelerometer_m_s2"] = acc
    fields.insert(2, ("int32_t", "accelerometer_timestamp_relative"))
    p = write_ulog(tmp_path / "rel.ulg", topics)
    with open_log(p) as lg:
        imu = lg.read("imu")
        ok = np.isfinite(imu.accel[:, 0])
        np.testing.assert_allclose(imu.accel[ok, 0], 3.0 * imu.stamp_ns[ok] * 1e-9, atol=1e-5)
        assert not ok[0] and ok[1:].all()  # (the first gyro stamp precedes every accel sample)
        assert any("slerped" in n and "200 Hz" in n for n in lg.notes)


def _local_position(xy_valid: np.ndarray) -> dict:
    topics = hover_topics()
    fields, cols = topics["vehicle_local_position"]
    n = cols["timestamp"].size
    cols["xy_valid"] = np.resize(xy_valid, n).astype(bool)
    cols["z_valid"] = np.ones(n, bool)
    cols["x"] = np.where(cols["xy_valid"], 0.3, 0.0)
    fields += [("bool", "xy_valid"), ("bool", "z_valid")]
    return topics


def test_validity_flags_gate_the_position(tmp_path: Path) -> None:
    half = np.r_[np.zeros(10, bool), np.ones(10, bool)]
    p = write_ulog(tmp_path / "half.ulg", _local_position(half))
    with open_log(p) as lg:
        mv = lg.read("mocap_vehicle")
        assert len(mv) == 10 and np.all(mv.p[:, 0] == pytest.approx(0.3))
        assert any("10 of 20 samples without a valid position" in n for n in lg.notes)
    none = write_ulog(tmp_path / "none.ulg", _local_position(np.zeros(1, bool)))
    with open_log(none) as lg:  # x = y = 0 throughout is no position: the role is not offered
        assert "mocap_vehicle" not in lg.roles
        assert any("xy_valid 0 in all 20 samples" in n for n in lg.notes)
    with pytest.raises(MissingTopicError, match=r"role mocap_vehicle \(--topic\): "
                                                r"vehicle_local_position: xy_valid 0"):
        open_log(none, topics=TopicsConfig(mocap_vehicle="vehicle_local_position"),
                 origins={"mocap_vehicle": "--topic"})


def test_external_pose_before_the_ekf_and_the_ekfs_note(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    ekf = hover_ulog(tmp_path / "ekf.ulg")
    note = "vehicle_local_position, PX4's EKF estimate"
    with open_log(ekf) as lg:
        assert lg.roles["mocap_vehicle"] == "vehicle_local_position"
        assert any(note in w for w in lg.warnings)
    assert run(["info", str(ekf), "-j"]) == 0
    assert any(note in w for w in json.loads(capsys.readouterr().out)["warnings"])
    topics = hover_topics()
    t = topics["vehicle_local_position"][1]["timestamp"]
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    topics["vehicle_visual_odometry"] = (
        [("uint64_t", "timestamp"), ("float[3]", "position"), ("float[4]", "q"),
         ("uint8_t", "pose_frame")],
        {"timestamp": t, "position": np.tile([0.5, 0.0, -1.2], (t.size, 1)), "q": q,
         "pose_frame": np.ones(t.size, np.uint8)})
    vio = write_ulog(tmp_path / "vio.ulg", topics)
    with open_log(vio) as lg:
        assert lg.roles["mocap_vehicle"] == "vehicle_visual_odometry"
        assert not any("EKF" in w for w in lg.warnings)
        mv = lg.read("mocap_vehicle")
        np.testing.assert_allclose(mv.p, np.tile([0.5, 0.0, -1.2], (t.size, 1)), atol=1e-6)
        np.testing.assert_allclose(mv.R, np.broadcast_to(np.eye(3), mv.R.shape), atol=1e-6)


def test_whatif_carries_the_readers_warnings(tmp_path: Path) -> None:
    """The EKF's note and a cut file's data loss reach whatif.json's warnings (and its
    data_loss: the DataLoss lines among them)."""
    from quadlog.bagio.ulog import cut_short_bytes
    from quadlog.errors import data_loss
    from quadlog.whatif.api import _reconstruct

    good = hover_ulog(tmp_path / "lt.ulg", seconds=1.0, landing_target=True).read_bytes()
    p = tmp_path / "cut.ulg"
    n = int(len(good) * 0.9)
    p.write_bytes(good[:n])
    while not cut_short_bytes(str(p)):
        n += 1
        p.write_bytes(good[:n])
    notes = _reconstruct(str(p), p, None, "auto", {"path": str(p)}, [], None,
                         config_base="defaults")[3]
    assert any("PX4's EKF estimate" in n for n in notes)
    assert any("the file is cut short" in n for n in data_loss(notes))


def test_command_scale_from_the_logs_hover_thrust(tmp_path: Path) -> None:
    """MPC_THR_HOVER = 0.46: a normalised thrust of 0.46 is m g, so the scale is m g / 0.46
    (the default 4 x 8 N motor model was an assumption); [vehicle] thrust_scale_N wins."""
    p = hover_ulog(tmp_path / "param.ulg", params={"MPC_THR_HOVER": 0.46, "MPC_USE_HTE": 0})
    mg = 1.5 * 9.81
    with open_log(p) as lg:
        c = lg.read("command")
        np.testing.assert_allclose(c.f, U_F * mg / np.float32(0.46), rtol=1e-6)
        assert "MPC_THR_HOVER" in lg.command_note and "an assumption" not in \
            lg.command_note.split("torque")[0]
        assert "m = 1.5 kg from [vehicle] m" in lg.command_note
    with open_log(p, vehicle=VehicleConfig(thrust_scale_N=40.0)) as lg:
        np.testing.assert_allclose(lg.read("command").f, U_F * 40.0, rtol=1e-6)
    # the in-flight hover thrust estimate, where the controller uses it (MPC_USE_HTE)
    topics = hover_topics()
    t = topics["vehicle_attitude"][1]["timestamp"]
    topics["hover_thrust_estimate"] = (
        [("uint64_t", "timestamp"), ("float", "hover_thrust"), ("bool", "valid")],
        {"timestamp": t, "hover_thrust": np.where(np.arange(t.size) < 10, 0.9, 0.5),
         "valid": np.arange(t.size) >= 10})
    hte = write_ulog(tmp_path / "hte.ulg", topics, params={"MPC_THR_HOVER": 0.46})
    with open_log(hte) as lg:
        np.testing.assert_allclose(lg.read("command").f, U_F * mg / 0.5, rtol=1e-6)
        assert "hover_thrust_estimate" in lg.command_note


def test_multi_instance_stamps_are_diagnosed_apart(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """Three sensor_accel instances sampled 1 ms apart: merged, their stamps interleave (3
    records per 1 ms step, a false picture of the sensor's rate); apart, each is a clean
    100 Hz stream."""
    t = (np.arange(50) * 10_000 + 1_000_000).astype(np.uint64)
    topics = hover_topics()
    topics["sensor_accel"] = ([("uint64_t", "timestamp"), ("float[3]", "xyz")],
                              {"timestamp": t, "xyz": np.zeros((50, 3))})
    p = write_ulog(tmp_path / "accel.ulg", topics, instances={"sensor_accel": 3},
                   instance_shift_us=1000)
    assert run(["info", str(p), "-j"]) == 0
    d = json.loads(capsys.readouterr().out)
    acc = {x["name"]: x for x in d["topics"] if x["name"].startswith("sensor_accel")}
    assert sorted(acc) == ["sensor_accel.0", "sensor_accel.1", "sensor_accel.2"]
    for x in acc.values():
        assert x["count"] == 50 and x["rate_hz"] == pytest.approx(100.0)
        assert not x["stamps"]["duplicates"] and not x["stamps"]["out_of_order"]


def _flag_bits_second(good: bytes) -> bytes:
    """The ULog with its flag-bits message moved after the first format message (pyulog
    prints "Error: FLAGS_BITS message must be first message" and reads on)."""
    b_len = 3 + int.from_bytes(good[16:18], "little")
    b = good[16:16 + b_len]
    f_at = 16 + b_len
    f_len = 3 + int.from_bytes(good[f_at:f_at + 2], "little")
    return good[:16] + good[f_at:f_at + f_len] + b + good[f_at + f_len:]


def test_pyulogs_prints_become_warnings(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    good = hover_ulog(tmp_path / "hover.ulg").read_bytes()
    odd = tmp_path / "odd.ulg"
    odd.write_bytes(_flag_bits_second(good))
    assert run(["info", str(odd), "-j"]) == 0
    out = capsys.readouterr()
    d = json.loads(out.out)  # stdout is only quadlog's JSON
    assert any(w.startswith("pyulog: Error: FLAGS_BITS message must be first") for w in
               d["warnings"])
    assert "FLAGS_BITS" not in out.err


def test_a_real_ulog_cut_in_its_definitions(shared_dir: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    src = shared_dir / "data" / "real-logs" / "sample_px4_events.ulg"
    if not src.is_file():
        pytest.skip(f"{src} not present")
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(src.read_bytes()[:1000])
    run(["info", str(cut), "-j"])
    out = capsys.readouterr().out
    d = json.loads(out)
    assert any("pyulog: File corruption detected" in w for w in d["warnings"])


def test_real_small_log(shared_dir: Path) -> None:
    src = shared_dir / "data" / "real-logs" / "sample_log_small.ulg"
    if not src.is_file():
        pytest.skip(f"{src} not present")
    with open_log(src) as lg:
        assert lg.duration_s == pytest.approx(6.5, abs=0.05)
        assert [t for t in lg.topics if t.startswith("sensor_accel")] == [
            "sensor_accel.0", "sensor_accel.1", "sensor_accel.2"]
        imu = lg.read("imu")
        assert len(imu) == 1298  # sensor_combined's records (vehicle_attitude also 1298 here)
        assert "MPC_THR_HOVER" in lg.command_note
