"""PX4 ULog, the fourth format (pyulog, PX4's own parser): counts against pyulog on real
flights (skipped without ../shared), synthetic ULogs for the roles, the normalised commands'
scale, mapping errors and damaged files."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from _ulog_writer import hover_ulog, write_ulog

from quadlog.bagio import open_log
from quadlog.cli.main import run
from quadlog.config import TopicsConfig, VehicleConfig
from quadlog.errors import LogReadError, MissingTopicError


@pytest.fixture(scope="module")
def real_logs(shared_dir: Path) -> Path:
    d = shared_dir / "data" / "real-logs"
    if not d.is_dir():
        pytest.skip(f"{d} not present")
    return d


@pytest.mark.parametrize("name", ["sample_log_small.ulg", "sample_px4_events.ulg"])
def test_info_counts_agree_with_pyulog(real_logs: Path, name: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from pyulog import ULog

    u = ULog(str(real_logs / name))
    inst: Counter = Counter(d.name for d in u.data_list)
    want: Counter = Counter()
    for d in u.data_list:  # a multi-instance topic is one topic per instance: name.N
        want[d.name if inst[d.name] == 1 else f"{d.name}.{d.multi_id}"] += len(
            d.data["timestamp"])
    assert run(["info", str(real_logs / name), "-j"]) == 0
    d = json.loads(capsys.readouterr().out)
    got = {t["name"]: t["count"] for t in d["topics"]}
    assert got == dict(want)
    assert d["format"] == "ulog" and d["profile"] == "px4" and d["frames"] == "ned_frd"
    assert d["roles"]["imu"] == "sensor_combined"
    if "small" in name:  # xy_valid 0 throughout: no vehicle position at all
        assert "mocap_vehicle" not in d["roles"]
        assert any("xy_valid 0 in all 636 samples" in n for n in d["notes"])
        # the data's span, not pyulog's 1174 s to a stray mission record
        assert d["duration_s"] == pytest.approx(6.5, abs=0.05)
        assert (u.last_timestamp - u.start_timestamp) * 1e-6 > 1000
    else:
        assert d["roles"]["mocap_vehicle"] == "vehicle_local_position"
        assert d["duration_s"] == pytest.approx((u.last_timestamp - u.start_timestamp) * 1e-6)
    assert d["roles"]["command"] == ("actuator_controls_0" if "small" in name
                                     else "vehicle_thrust_setpoint")
    # no landing target: the mocap source needs one (or a fixed pad)
    assert d["state_sources"]["mocap"]["ok"] is False
    assert "mocap_target or [replay] target_position" in d["state_sources"]["mocap"]["missing"]


def test_a_cut_real_ulog_says_where_its_data_stop(real_logs: Path, tmp_path: Path) -> None:
    """A real ULog cut inside a record reads as the shorter flight before the cut, with a
    warning naming the cut and the time the data stop; cut on a record boundary it is a
    valid shorter file. The intact logs carry no such warning."""
    from quadlog.bagio.ulog import cut_short_bytes

    data = (real_logs / "sample_px4_events.ulg").read_bytes()
    for name in ("sample_log_small.ulg", "sample_px4_events.ulg"):
        assert cut_short_bytes(str(real_logs / name)) == 0
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[:300_000])
    assert cut_short_bytes(str(cut)) > 0
    with open_log(cut) as lg:
        w = [x for x in lg.warnings if "cut short" in x]
        assert len(w) == 1 and "data stop at t = " in w[0]
        assert lg.duration_s < 31.0


def test_real_ulog_roles_read(real_logs: Path) -> None:
    with open_log(real_logs / "sample_px4_events.ulg") as lg:
        s = lg.read_many(["imu", "mocap_vehicle", "command"])
        # the IMU at sensor_combined's 250 Hz; the pose where xy_valid and z_valid are set
        assert len(s["imu"]) == 7783 and len(s["mocap_vehicle"]) == 215
        R = s["imu"].R
        # NaN exactly outside vehicle_attitude's span (it starts 80 ms after sensor_combined)
        from pyulog import ULog

        ta = ULog(str(real_logs / "sample_px4_events.ulg")).get_dataset(
            "vehicle_attitude").data["timestamp"].astype(np.int64) * 1000
        ok = np.isfinite(R[:, 0, 0])
        t = s["imu"].stamp_ns
        np.testing.assert_array_equal(ok, (t >= ta.min()) & (t <= ta.max()))
        R = R[ok]
        np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R),
                                   np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
        assert np.isfinite(s["imu"].omega).all() and np.isfinite(s["imu"].accel).all()
        assert len(s["command"]) == 1558 and np.all(s["command"].f >= 0)


def test_synthetic_ulog_roles(tmp_path: Path) -> None:
    p = hover_ulog(tmp_path / "hover.ulg", landing_target=True)
    with open_log(p) as lg:
        assert lg.format == "ulog" and lg.profile.name == "px4"
        assert lg.check_stamps()["sensor_combined"].count == 400
        assert lg.duration_s == pytest.approx(1.995)
        s = lg.read_many(["imu", "mocap_vehicle", "mocap_target", "command", "rate_setpoint"])
        np.testing.assert_allclose(s["rate_setpoint"].v[3], [0, 0, 0.05], atol=1e-7)
        imu = s["imu"]
        # sensor_combined's 200 Hz, not vehicle_attitude's 50 Hz
        assert len(imu) == 400 and imu.stamp_ns[0] == 1_000_000_000
        # yaw 0.05 rad/s about NED z: R = Rz(yaw), FRD body -> NED, slerped between the
        # attitude samples (index 201 lies a quarter between two of them)
        for k in (200, 201, 202):
            yaw = 0.05 * (imu.stamp_ns[k] - imu.stamp_ns[0]) * 1e-9
            np.testing.assert_allclose(imu.R[k][:2, :2], [[np.cos(yaw), -np.sin(yaw)],
                                                          [np.sin(yaw), np.cos(yaw)]],
                                       atol=1e-6)
        # beyond the last attitude sample (1.98 s) there is no attitude to interpolate
        assert np.isnan(imu.R[-1]).all() and np.isfinite(imu.R[396]).all()
        np.testing.assert_allclose(imu.omega[10], [0, 0, 0.05], atol=1e-7)
        np.testing.assert_allclose(imu.accel[10], [0, 0, -9.81], atol=1e-5)
        np.testing.assert_allclose(s["mocap_vehicle"].p[5], [0, 0, -1.0])
        np.testing.assert_allclose(s["mocap_target"].p[5], [0.1, 0, 0], atol=1e-7)
        # the normalised thrust times the default scale, 4 x 8 N: m g
        np.testing.assert_allclose(s["command"].f, 1.5 * 9.81, rtol=1e-6)
        assert lg.command_convention == "normalised"
        assert any("32 N" in n and "an assumption" in n for n in lg.notes)


def test_old_layout_and_configured_scale(tmp_path: Path) -> None:
    p = hover_ulog(tmp_path / "old.ulg", old_layout=True)
    veh = VehicleConfig(thrust_scale_N=40.0, torque_scale_Nm=(1.0, 1.0, 0.5))
    with open_log(p, vehicle=veh) as lg:
        assert lg.roles["command"] == "actuator_controls_0"
        c = lg.read("command")
        np.testing.assert_allclose(c.f, 1.5 * 9.81 / 32.0 * 40.0, rtol=1e-6)
        assert any("thrust scaled by 40 N ([vehicle] thrust_scale_N)" in n for n in lg.notes)


def test_multi_instance_topics_are_kept_apart(tmp_path: Path) -> None:
    """Two sensor_baro instances are two topics, each with its own count and stamps (merged,
    their interleaved stamps read as one topic's disorder)."""
    t = np.arange(5, dtype=np.uint64) * 1000 + 1000
    p = write_ulog(tmp_path / "multi.ulg", {"sensor_baro": (
        [("uint64_t", "timestamp"), ("float", "pressure")],
        {"timestamp": t, "pressure": np.ones(5)})}, instances={"sensor_baro": 2},
        instance_shift_us=300)
    with open_log(p) as lg:
        topics = lg.check_stamps()
        assert "sensor_baro" not in topics
        for k in (0, 1):
            info = topics[f"sensor_baro.{k}"]
            assert info.count == 5 and info.n_connections == 1
            assert info.rate_hz == pytest.approx(1000.0)


def test_ulog_mapping_errors(tmp_path: Path) -> None:
    p = hover_ulog(tmp_path / "hover.ulg")
    with pytest.raises(MissingTopicError, match="role mocap_target: topic vision_target .*"
                       "is not in the log; the log has no topic of type"):
        open_log(p, topics=TopicsConfig(mocap_target="vision_target"))
    with pytest.raises(MissingTopicError, match="role imu: topic vehicle_local_position .* has "
                       "type px4_ulog/vehicle_local_position.*in the log: sensor_combined, "
                       "vehicle_attitude"):
        open_log(p, topics=TopicsConfig(imu="/vehicle_local_position"))
    with open_log(p, topics=TopicsConfig(imu="/vehicle_attitude")) as lg:  # at its 50 Hz
        assert len(lg.read("imu")) == 100


def test_damaged_ulogs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = hover_ulog(tmp_path / "hover.ulg").read_bytes()
    bad = tmp_path / "garbage.ulg"
    bad.write_bytes(b"not a ulog at all" * 10)
    with pytest.raises(LogReadError, match="not a PX4 ULog"):
        open_log(bad)
    head = tmp_path / "head.ulg"
    head.write_bytes(good[:12])
    with pytest.raises(LogReadError, match="not a valid ULog"):
        open_log(head)
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(good[: len(good) // 2])
    with open_log(cut) as lg:  # pyulog keeps the records before the cut, and we say so
        n = sum(t.count or 0 for t in lg.check_stamps().values())
        assert 0 < n < 1220
        assert any("the file is cut short" in w for w in lg.warnings)
    with open_log(tmp_path / "hover.ulg") as lg:  # an intact file: no such warning
        assert not any("cut short" in w for w in lg.warnings)
    assert run(["info", str(bad)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
