"""The closed loop and its log: the replay contract of LOG_FORMAT.md "Time", determinism,
truth topics, the sensors' physics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadlog.controllers.stack import ControllerStack
from quadlog.sim import get_scenario, simulate
from quadlog.sim.runner import simulate_to_log
from quadlog.sim.scenario import Recording
from quadlog.sim.sensors import ImuModel, NoisyTruthEstimator, StampModel


def _short(name: str = "sim_b", **over: object):
    sc = get_scenario(name)
    return sc.with_overrides({"duration_s": 2.0, **over})


def _replay_logged(path: Path, cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An independent replay by the rule: a command stamped t was computed from the newest
    relative_state and imu sample with stamp <= t."""
    from quadlog.bagio import open_log

    with open_log(path) as log:
        cmd = log.read("command")
        rel = log.read("relative_state")
        imu = log.read("imu")
    stack = ControllerStack(cfg)
    n = len(cmd.stamp_ns)
    f = np.empty(n)
    tau = np.empty((n, 3))
    t0 = int(cmd.stamp_ns[0])
    for k in range(n):
        st = int(cmd.stamp_ns[k])
        i = int(np.searchsorted(rel.stamp_ns, st, side="right")) - 1
        j = int(np.searchsorted(imu.stamp_ns, st, side="right")) - 1
        assert i >= 0 and j >= 0
        nxt = int(cmd.stamp_ns[k + 1]) if k + 1 < n else st + (st - int(cmd.stamp_ns[k - 1]))
        out = stack.step((st - t0) * 1e-9, (nxt - st) * 1e-9, rel.s[i], rel.e_v[i], imu.R[j],
                         imu.omega[j])
        f[k] = out.f
        tau[k] = out.tau
    return cmd.f, cmd.tau, f, tau


@pytest.mark.parametrize("fmt,ext", [("mcap", ".mcap"), ("bag", ".bag"), ("ros2", "")])
def test_logged_inputs_reproduce_the_commands(tmp_path: Path, fmt: str, ext: str) -> None:
    # sensor-topic imperfections on: IMU jitter and drops must not break the rule
    sc = _short(recording={"jitter_s": 0.0008, "drop_prob": 0.05, "clock_offset_s": 0.01})
    out = tmp_path / f"log_{fmt}{ext}"
    res, stats = simulate_to_log(sc, out, fmt=fmt, images="none", seed=3)
    f_log, tau_log, f_re, tau_re = _replay_logged(out, sc.config)
    assert len(f_log) == len(res.f) > 900
    assert f_log == pytest.approx(res.f, rel=0, abs=0)  # the writer keeps float64
    rel = np.sqrt(np.mean((f_re - f_log) ** 2)) / np.sqrt(np.mean(f_log**2))
    assert rel < 1e-9
    rel_t = np.sqrt(np.mean((tau_re - tau_log) ** 2)) / np.sqrt(np.mean(tau_log**2))
    assert rel_t < 1e-9
    assert stats.total > 0


def test_log_has_every_role_and_truth(tmp_path: Path) -> None:
    from quadlog.bagio import open_log

    sc = get_scenario("landing").with_overrides({"duration_s": 0.6})
    out = tmp_path / "l.mcap"
    res, _ = simulate_to_log(sc, out, fmt="mcap", images="jpeg", seed=1)
    with open_log(out) as log:
        roles = set(log.roles)
        for r in ("image_compressed", "camera_info", "imu", "mocap_vehicle", "mocap_target",
                  "command", "relative_state", "tag_pose", "relative_velocity", "truth_vehicle",
                  "truth_target", "truth_d_f", "truth_d_tau", "truth_eta_f"):
            assert r in roles, r
        frames = list(log.iter_images())
        tv = log.read("truth_vehicle")
        tt = log.read("truth_target")
        eta = log.read("truth_eta_f")
        imu = log.read("imu")
    assert len(frames) >= 10 and frames[0].gray.shape == (480, 640)
    assert res.counts["fixes"] >= 10  # the real pipeline found the tag in the loop
    # eq. (6) fixes and the onboard Kalman estimate are close to the truth (cm level)
    assert np.sqrt(np.mean(res.vision_errors_m**2)) < 0.03
    assert np.sqrt(np.mean((res.s - res.s_true) ** 2)) < 0.03
    # truth: s = p - p_t at the truth stamps agrees with the runner's own record
    s_truth = tv.p - tt.p
    # (a truth sample after the controller started: with the camera's stamp jitter the first
    # frame can be stamped before any IMU sample, so the first fix may come one frame later)
    j = 10
    k = np.searchsorted(res.stamp_ns, tv.stamp_ns[j])
    assert res.stamp_ns[k] == tv.stamp_ns[j]
    assert s_truth[j] == pytest.approx(res.s_true[k], abs=1e-12)
    assert eta.v[j] == pytest.approx(res.eta_f_true[k], abs=1e-12)
    # the IMU measures specific force: about -(f/m) e3 in the body (z down), |a| ~ f/m
    assert np.median(imu.accel[:, 2]) < -5.0


def test_log_carries_the_effective_config(tmp_path: Path) -> None:
    import tomllib

    from quadlog.bagio import open_log
    from quadlog.config import config_from_dict
    from quadlog.sim.runner import CONFIG_TOPIC

    sc = get_scenario("landing_cbf_off").with_overrides({"duration_s": 0.2})
    out = tmp_path / "c.mcap"
    simulate_to_log(sc, out, images="none", estimator="noisy_truth")
    with open_log(out) as log:
        (stamp, msg), = list(log.iter_messages(CONFIG_TOPIC))
    assert "landing_cbf_off" in msg.data.splitlines()[0]
    assert config_from_dict(tomllib.loads(msg.data)) == sc.config
    assert stamp == int(sc.recording.start_time_s * 1e9)


def test_writing_a_log_does_not_change_the_flight(tmp_path: Path) -> None:
    sc = _short("sim_b", recording={"jitter_s": 0.0005, "drop_prob": 0.05})
    a = simulate(sc, seed=4)
    b, _ = simulate_to_log(sc, tmp_path / "x.mcap", images="jpeg", seed=4)
    assert np.array_equal(a.f, b.f) and np.array_equal(a.tau, b.tau)


def test_actuator_limits_log_the_applied_wrench(tmp_path: Path) -> None:
    from quadlog.bagio import open_log
    from quadlog.sim.runner import APPLIED_TOPIC

    sc = _short("sim_b", actuators={"limits": True}, duration_s=0.05)
    res, _ = simulate_to_log(sc, tmp_path / "w.mcap", images="none")
    assert res.saturated.any()  # Table I's first torques exceed a 0.5 m quad's authority
    with open_log(tmp_path / "w.mcap") as log:
        msgs = list(log.iter_messages(APPLIED_TOPIC))
    assert len(msgs) == len(res.f)
    fz = np.array([m.wrench.force.z for _, m in msgs])
    assert fz == pytest.approx(res.f_applied) and np.all(fz >= 0)
    tx = np.array([m.wrench.torque.x for _, m in msgs])
    assert tx == pytest.approx(res.tau_applied[:, 0])
    # read by its role (bulk decoding), in paper frames: f along -z_b, tau FRD
    for fmt in ("mcap", "bag"):
        p = tmp_path / f"w2.{fmt}"
        simulate_to_log(sc, p, fmt=fmt, images="none")
        with open_log(p) as log:
            ap = log.read("truth_applied")
            assert "/sim/actuator/wrench" not in (log.roles.get("command"),)
        np.testing.assert_array_equal(ap.f, res.f_applied)
        np.testing.assert_allclose(ap.tau, res.tau_applied, rtol=0, atol=1e-12)


def test_deterministic_per_seed() -> None:
    sc = _short("sim_a")
    a = simulate(sc, seed=7)
    b = simulate(sc, seed=7)
    c = simulate(sc, seed=8)
    assert np.array_equal(a.f, b.f) and np.array_equal(a.tau, b.tau)
    assert np.array_equal(a.s, b.s) and np.array_equal(a.stamp_ns, b.stamp_ns)
    assert not np.array_equal(a.f, c.f)


def test_control_period_is_whole_ns_and_stamps_start_at_the_epoch() -> None:
    sc = _short("sim_a")
    r = simulate(sc)
    d = np.diff(r.stamp_ns)
    assert np.all(d == 2_000_000)
    assert r.stamp_ns[0] == int(sc.recording.start_time_s * 1e9)


def test_imu_model_at_hover() -> None:
    from quadlog.sim.scenario import ImuSensor

    imu = ImuModel(ImuSensor(gyro_noise=0.0, gyro_bias=0.0, accel_noise=0.0, accel_bias=0.0,
                             attitude_noise=0.0), np.random.default_rng(0))
    R, om, acc = imu.measure((1.0, 0.0, 0.0, 0.0), [0.1, 0.2, 0.3], [0.0, 0.0, -9.81])
    assert np.array_equal(R, np.eye(3)) and om == pytest.approx([0.1, 0.2, 0.3])
    assert acc == pytest.approx([0, 0, -9.81])
    noisy = ImuModel(ImuSensor(), np.random.default_rng(0))
    rates = np.array([noisy.measure((1.0, 0, 0, 0), [0, 0, 0], [0, 0, -9.81])[1]
                      for _ in range(4000)])
    assert rates.mean(0) == pytest.approx(noisy.gyro_bias, abs=4 * 0.003 / np.sqrt(4000))
    assert rates.std(0) == pytest.approx([0.003] * 3, rel=0.1)


def test_noisy_truth_noise_is_smooth_with_the_stated_std() -> None:
    from quadlog.sim.scenario import NoisyTruth

    est = NoisyTruthEstimator(NoisyTruth(position_noise=0.01, velocity_noise=0.02,
                                         correlation_s=0.3), np.random.default_rng(0), 0.002)
    e = np.array([np.concatenate(est.estimate([0, 0, 0], [0, 0, 0])) for _ in range(60000)])
    assert e[:, :3].std() == pytest.approx(0.01, rel=0.25)
    assert e[:, 3:].std() == pytest.approx(0.02, rel=0.25)
    # smooth: second differences are tiny compared with the std (no steps)
    assert np.abs(np.diff(e[:, 3], 2)).max() < 5e-3 * 0.02  # white noise: ~4 std


def test_stamp_model_jitter_is_latency_like_and_drops() -> None:
    sm = StampModel(Recording(start_time_s=10.0, jitter_s=0.001, drop_prob=0.2,
                              clock_offset_s=0.5, receive_latency_s=0.003),
                    np.random.default_rng(0))
    out = [sm.stamps(1_000_000 * k, offset=False) for k in range(2000)]
    kept = [o for o in out if o is not None]
    assert 0.75 < len(kept) / len(out) < 0.85
    for k, o in enumerate(out):
        if o is not None:
            assert o[0] >= 10_000_000_000 + 1_000_000 * k  # never earlier than the truth
            assert o[1] == o[0] + 3_000_000
    st, _ = StampModel(Recording(start_time_s=10.0, clock_offset_s=0.5),
                       np.random.default_rng(0)).stamps(0, offset=True)
    assert st == 10_500_000_000


def test_no_io_library_is_imported_by_sim() -> None:
    import ast

    for f in (Path(__file__).resolve().parents[1] / "quadlog" / "sim").glob("*.py"):
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for n in names:
                assert n.split(".")[0] not in {"cv2", "mcap", "rosbags", "typer"}, (f, n)
