"""The shared onboard estimator (quadlog.estimation.onboard): event order, IMU rules, and the
end-to-end property it exists for: a vision (or detections) replay of a simulated log
reproduces the logged onboard estimate and commands to round-off."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import loaded_in_fresh_python

from quadlog.config import KalmanConfig
from quadlog.estimation.kalman import RelativeKalman
from quadlog.estimation.onboard import ImuHistory, OnboardEstimator, choose_target
from quadlog.geometry.so3 import exp_so3


@dataclass
class Det:
    tag_id: int
    decision_margin: float | None
    t_M_C: np.ndarray


@dataclass
class Pose:
    t_M_C: np.ndarray
    R_M_C: np.ndarray


def fake_pose(d: Det) -> Pose | None:
    return None if d.t_M_C is None else Pose(d.t_M_C, np.eye(3))


def _imu(n: int = 200, period_ns: int = 2_500_000, seed: int = 0) -> tuple:
    rng = np.random.default_rng(seed)
    ns = np.arange(n, dtype=np.int64) * period_ns + 1_000
    R = np.stack([exp_so3(rng.normal(0, 0.2, 3)) for _ in range(n)])
    acc = rng.normal(0, 1.0, (n, 3)) + np.array([0.0, 0.0, -9.81])
    return ns, R, acc


def _rel(t_M_C: np.ndarray, R: np.ndarray, R_C_B: np.ndarray, t_C_B: np.ndarray) -> np.ndarray:
    return -R @ (R_C_B @ t_M_C + t_C_B)  # eq. (6) with the mounting offset, written out


def test_choose_target_by_id_and_margin() -> None:
    a = Det(3, 10.0, np.zeros(3))
    b = Det(0, 5.0, np.zeros(3))
    c = Det(0, 40.0, np.zeros(3))
    d = Det(0, None, np.zeros(3))
    assert choose_target([a, b, c, d], 0) is c
    assert choose_target([a, b, c], -1) is c
    assert choose_target([a], 0) is None
    assert choose_target([d, b], 0) is b  # no margin counts as 0


def test_imu_history_zoh_and_out_of_order_appends() -> None:
    ns, R, acc = _imu(20)
    h = ImuHistory()
    order = [1, 0, 2, 3, 5, 4] + list(range(6, 20))  # jittered arrival order
    for i in order:
        h.append(int(ns[i]), R[i], acc[i])
    h2 = ImuHistory.from_arrays(ns[order], R[order], acc[order])
    assert h.at(int(ns[0]) - 1) is None and h2.at(int(ns[0]) - 1) is None
    for q in [int(ns[0]), int(ns[3]) + 7, int(ns[4]) - 1, int(ns[19]) + 10**9]:
        i = int(np.searchsorted(ns, q, side="right") - 1)  # newest sample with stamp <= q
        assert np.array_equal(h.at(q)[0], R[i]) and np.array_equal(h2.at(q)[1], acc[i])


def test_replay_estimator_state_does_not_grow_per_frame() -> None:
    """Replay memory must not grow with the log: without ``keep_fixes`` no per-frame
    record is kept, and a history built from arrays holds no per-sample Python objects (and
    answers like the list-backed one, also after an append)."""
    ns, R, acc = _imu(50)
    h = ImuHistory.from_arrays(ns, R, acc)
    assert h._items == [] and h._ns == [] and len(h) == 50
    est = OnboardEstimator(KalmanConfig(), h, pose=fake_pose, keep_fixes=False)
    for k in range(40):
        est.add_frame(int(ns[5]) + k * 1000, [Det(0, 1.0, np.array([0.0, 0.1, 1.0]))])
        est.estimate(int(ns[5]) + k * 1000)
    assert est.n_fixes == 40 and est.fixes == [] and est.pending == 0
    h.append(int(ns[10]) + 1, R[0], acc[0])  # array-backed -> lists, same look-ups
    assert len(h) == 51 and np.array_equal(h.at(int(ns[10]) + 1)[0], R[0])
    assert np.array_equal(h.at(int(ns[10]))[0], R[10])


def test_event_order_matches_a_hand_written_sequence() -> None:
    """Frames and flow queued out of order are applied in stamp order (frame before flow at
    equal stamps), each predicted-to then updated, then predicted to the control step; with
    imu_aided every prediction to tau uses the newest IMU sample with stamp <= tau; the
    attitude of eq. (6) is the newest IMU sample with stamp <= the frame's stamp."""
    ns, R, acc = _imu()
    imu = ImuHistory.from_arrays(ns, R, acc)
    cfg = KalmanConfig(imu_aided=True, velocity_noise=0.05)
    R_C_B = exp_so3(np.array([0.0, 0.0, 0.3]))
    t_C_B = np.array([0.05, 0.0, 0.02])
    est = OnboardEstimator(cfg, imu, target_id=0, R_C_B=R_C_B, t_C_B=t_C_B, g=9.81,
                           pose=fake_pose)
    rng = np.random.default_rng(5)
    tm = [np.array([0.1, -0.2, 1.0]) + rng.normal(0, 0.01, 3) for _ in range(3)]
    ev = [rng.normal(0, 0.1, 3) for _ in range(3)]
    # stamps [ns]: a flow sample before any fix (dropped), then frames/flows, added unordered
    f1, f2, f3 = 20_000_000, 50_000_000, 50_000_000 + 1
    est.add_flow(10_000_000, ev[0])  # before the first fix: dropped
    est.add_flow(f2, ev[1])  # same stamp as frame 2: applied after it
    est.add_frame(f2, [Det(0, 3.0, tm[1]), Det(7, 99.0, np.ones(3))])
    est.add_frame(f1, [Det(0, 5.0, tm[0])])
    est.add_frame(f3, [Det(0, 1.0, tm[2])])
    est.add_flow(52_000_000 + 5, ev[2])  # after the control step below
    assert est.estimate(5_000_000) is None  # nothing <= t yet: untouched
    assert est.pending == 6
    t_ctrl = 52_000_000
    s, e_v = est.estimate(t_ctrl)
    assert est.pending == 1  # the flow stamped after t_ctrl waits

    # the same by hand
    def u(t: int) -> np.ndarray:
        i = int(np.searchsorted(ns, t, side="right") - 1)
        return R[i] @ acc[i] + np.array([0.0, 0.0, 9.81])

    def att(t: int) -> np.ndarray:
        return R[int(np.searchsorted(ns, t, side="right") - 1)]

    kf = RelativeKalman(cfg)
    kf.update_position(_rel(tm[0], att(f1), R_C_B, t_C_B), 0.0)
    kf.predict((f2 - f1) * 1e-9, u(f2))
    kf.update_position(_rel(tm[1], att(f2), R_C_B, t_C_B), (f2 - f1) * 1e-9)
    kf.update_velocity(ev[1], (f2 - f1) * 1e-9)
    kf.predict((f3 - f2) * 1e-9, u(f3))
    kf.update_position(_rel(tm[2], att(f3), R_C_B, t_C_B), (f3 - f1) * 1e-9)
    kf.predict((t_ctrl - f3) * 1e-9, u(t_ctrl))
    s_ref, ev_ref = kf.x
    # (eq. (6) written out here rounds differently from relative_position's einsum: 1 ulp)
    np.testing.assert_allclose(s, s_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(e_v, ev_ref, rtol=0, atol=1e-14)
    # (position and velocity updates at one stamp commute up to round-off in a linear
    # Kalman filter; the tie rule makes the round-off identical in the sim and the replay)
    # the flow sample before the first fix was dropped: fusing it changes the estimate
    kf2 = RelativeKalman(cfg)
    kf2.update_velocity(ev[0], 0.0)
    kf2.update_position(_rel(tm[0], att(f1), R_C_B, t_C_B), 0.0)
    assert not np.allclose(kf2.x[1], 0.0)
    assert est.n_frames == 3 and est.n_fixes == 3 and est.out_of_order == 0
    assert est.age_s(t_ctrl) == pytest.approx((t_ctrl - f3) * 1e-9)
    # a late frame (stamp before the filter's time) is applied without prediction, counted
    est.add_frame(t_ctrl - 1_000_000, [Det(0, 1.0, tm[0])])
    est.estimate(t_ctrl + 2_000_000)
    assert est.out_of_order == 1


def test_estimate_before_first_fix_leaves_filter_untouched() -> None:
    """Calling estimate at every control step before the first fix, or only from the first
    command on (what a replay does), gives the same filter."""
    ns, R, acc = _imu()
    cfg = KalmanConfig(imu_aided=True)

    def run(poll: bool) -> tuple[np.ndarray, np.ndarray]:
        est = OnboardEstimator(cfg, ImuHistory.from_arrays(ns, R, acc), target_id=0,
                               pose=fake_pose)
        est.add_flow(3_000_000, np.array([0.1, 0.0, 0.0]))
        est.add_frame(4_000_000, [])  # no tag
        est.add_frame(30_000_000, [Det(0, 1.0, np.array([0.0, 0.0, 1.2]))])
        est.add_flow(30_000_000, np.array([0.2, 0.0, 0.0]))
        if poll:
            for t in range(2_000_000, 30_000_000, 2_000_000):
                assert est.estimate(t) is None
        return est.estimate(30_000_000 + 1_000_000)

    a, b = run(True), run(False)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_no_imu_before_frame_gives_no_fix_and_plain_remark1() -> None:
    ns, R, acc = _imu()
    est = OnboardEstimator(KalmanConfig(), ImuHistory.from_arrays(ns, R, acc), pose=fake_pose)
    est.add_frame(int(ns[0]) - 1, [Det(0, 1.0, np.array([0.0, 0.0, 1.0]))])
    assert est.estimate(int(ns[0]) + 10) is None and est.n_frames == 1 and est.n_fixes == 0
    # imu_aided off: predictions are Remark 1's constant velocity (no input)
    est.add_frame(int(ns[2]), [Det(0, 1.0, np.array([0.0, 0.0, 1.0]))])
    s0, _ = est.estimate(int(ns[2]))
    s1, ev1 = est.estimate(int(ns[2]) + 100_000_000)
    np.testing.assert_array_equal(s0, s1)
    np.testing.assert_array_equal(ev1, np.zeros(3))


def test_onboard_module_does_not_import_cv2() -> None:
    assert loaded_in_fresh_python(("quadlog.estimation.onboard",),
                                  ("cv2", "mcap", "rosbags", "typer")) == []


# ---------------------------------------------------------------------------------------------
# end to end: simulate (vision estimator, JPEG frames, no recording jitter) -> replay


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from quadlog.sim import get_scenario, simulate_to_log

    sc = get_scenario("landing").with_overrides(
        {"duration_s": 2.5, "recording": {"jitter_s": 0.0, "drop_prob": 0.0}})
    out = tmp_path_factory.mktemp("onboard") / "l.mcap"
    res, _ = simulate_to_log(sc, out, fmt="mcap", images="jpeg", seed=3, jpeg_quality=30)
    assert res.estimator == "vision" and sc.config.kalman.imu_aided
    assert res.counts["fixes"] >= 40
    return out


def _rel_rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / max(np.sqrt(np.mean(b**2)), 1e-12))


@pytest.mark.slow
@pytest.mark.parametrize("source", ["vision", "detections"])
def test_replay_reproduces_onboard_estimate_and_commands(sim_log: Path, source: str) -> None:
    from quadlog.bagio import open_log
    from quadlog.replay import replay

    r = replay(sim_log, state_source=source, report=False, overlay=False)
    assert r.summary.observer["observer_input"] == "replayed"  # auto: simulated log
    tr = r.traces
    with open_log(sim_log) as log:
        rs = log.read("relative_state")
        cmd = log.read("command")
    assert len(tr) == len(cmd.stamp_ns)  # every logged command replayed
    np.testing.assert_array_equal(tr["stamp_ns"].to_numpy(), rs.stamp_ns)
    s = tr[["s_x", "s_y", "s_z"]].to_numpy()
    e_v = tr[["e_v_x", "e_v_y", "e_v_z"]].to_numpy()
    for i in range(3):
        assert _rel_rmse(s[:, i], rs.s[:, i]) <= 1e-9
        assert _rel_rmse(e_v[:, i], rs.e_v[:, i]) <= 1e-9
    assert _rel_rmse(tr["f"].to_numpy(), cmd.f) <= 1e-9
    for i, a in enumerate("xyz"):
        assert _rel_rmse(tr[f"tau_{a}"].to_numpy(), cmd.tau[:, i]) <= 1e-9
    c = r.summary.commands
    assert c["thrust"]["rel_rmse"] <= 1e-9 and max(c["torque"]["rel_rmse"]) <= 1e-9


@pytest.mark.slow
def test_replay_with_paper_filter_differs(sim_log: Path) -> None:
    """The check is not vacuous: replaying with Remark 1's plain filter (imu_aided off, as the
    replay did before) does not reproduce the IMU-aided onboard estimate."""
    import dataclasses

    from quadlog.bagio import open_log
    from quadlog.replay import replay
    from quadlog.replay.api import _embedded_config

    with open_log(sim_log) as log:
        cfg = _embedded_config(log, str(sim_log), [])
        rs = log.read("relative_state")
    cfg = dataclasses.replace(cfg, kalman=dataclasses.replace(cfg.kalman, imu_aided=False))
    r = replay(sim_log, config=cfg, state_source="detections", report=False, overlay=False,
               observer_input="replayed")
    e_v = r.traces[["e_v_x", "e_v_y", "e_v_z"]].to_numpy()
    assert _rel_rmse(e_v[:, 0], rs.e_v[:, 0]) > 1e-3


@pytest.mark.slow
def test_detections_replay_exact_with_stamp_jitter(tmp_path: Path) -> None:
    """With the recording's (latency-like) stamp jitter the estimator uses the jittered, logged
    stamps on both sides: frames stamped after a control step wait for the next one, in the
    simulator as in the replay."""
    from quadlog.bagio import open_log
    from quadlog.replay import replay
    from quadlog.sim import get_scenario, simulate_to_log

    sc = get_scenario("landing").with_overrides(
        {"duration_s": 1.5, "recording": {"jitter_s": 0.002, "drop_prob": 0.0}})
    out = tmp_path / "j.mcap"
    simulate_to_log(sc, out, fmt="mcap", images="none", seed=4)
    with open_log(out) as log:
        rs = log.read("relative_state")
        tp = log.read("tag_pose")
    assert np.any(tp.stamp_ns % 1_000_000 != tp.stamp_ns[0] % 1_000_000)  # jittered stamps
    r = replay(out, state_source="detections", report=False, overlay=False)
    s = r.traces[["s_x", "s_y", "s_z"]].to_numpy()
    e_v = r.traces[["e_v_x", "e_v_y", "e_v_z"]].to_numpy()
    for i in range(3):
        assert _rel_rmse(s[:, i], rs.s[:, i]) <= 1e-9
        assert _rel_rmse(e_v[:, i], rs.e_v[:, i]) <= 1e-9
    c = r.summary.commands
    assert c["thrust"]["rel_rmse"] <= 1e-9 and max(c["torque"]["rel_rmse"]) <= 1e-9
