"""The replay loop on in-memory logs: ZOH alignment, dt rule, closed-loop exactness, bad input.

An in-memory ``FakeLog`` implements the reader contract of docs/INTERFACES.md ("Logs"), so the
loop is tested independently of the file formats; tests/test_replay_files.py does the same
through real files.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from quadlog.config import load_config
from quadlog.controllers.stack import ControllerStack
from quadlog.errors import MissingTopicError
from quadlog.geometry.so3 import exp_so3
from quadlog.replay import replay
from quadlog.replay.loop import run_loop
from quadlog.replay.sources import StateAt, ZohSource


class FakeLog:
    """Minimal reader-contract log holding streams in memory."""

    format = "fake"

    def __init__(self, streams: dict[str, SimpleNamespace], duration_s: float = 0.0) -> None:
        self._s = streams
        self.roles = {k: f"/{k}" for k in streams}
        self.warnings: list[str] = []
        self.duration_s = duration_s

    def read(self, role: str, stamps: str = "header") -> SimpleNamespace:
        return self._s[role]

    def close(self) -> None:
        pass

    def iter_images(self, stamps: str = "header"):
        for t, g in self.frames:
            yield SimpleNamespace(stamp_ns=t, log_ns=t, gray=g)

    def camera_model(self, fallback):
        from quadlog.camera import CameraModel

        return CameraModel.from_config(fallback)


def _stream(stamp_ns, **arrays):
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    return SimpleNamespace(stamp_ns=stamp_ns, log_ns=stamp_ns.copy(),
                           **{k: np.asarray(v, dtype=float) for k, v in arrays.items()})


def closed_loop_log(duration_s: float = 3.0, ctrl_hz: float = 200.0, imu_hz: float = 400.0,
                    cbf: bool = True, seed: int = 0, t0_ns: int = 1_700_000_000_000_000_000,
                    frames_hz: float = 0.0):
    """A closed-loop flight written the way LOG_FORMAT.md "Time" says: each command stamped t
    was computed from the newest IMU sample with stamp <= t and the relative state logged at t.

    Plant (4a)-(4d) integrated with Euler at 1 kHz; a target moving at constant velocity with a
    sinusoidal disturbance; IMU with noise (the controller uses the noisy samples, as logged).
    With ``frames_hz`` the downward camera renders the target's tag (clean rendering) and the
    true tag pose in the camera frame is logged as the onboard detection.
    """
    rng = np.random.default_rng(seed)
    cfg = load_config().with_overrides({"controller": {"cbf": cbf, "s_d": [0.0, 0.0, -0.5]}})
    m, g = cfg.vehicle.m, cfg.vehicle.g
    J = cfg.vehicle.J_array
    stack = ControllerStack(cfg)
    plant_dt_ns = 1_000_000
    ctrl_ns = int(round(1e9 / ctrl_hz))
    imu_ns = int(round(1e9 / imu_hz))
    p = np.array([0.3, -0.2, -2.0])
    v = np.zeros(3)
    R = exp_so3(np.array([0.05, -0.03, 0.2]))
    Om = np.zeros(3)
    pt0 = np.zeros(3)
    vt = np.array([0.3, 0.1, 0.0])
    f, tau = m * g, np.zeros(3)
    imu = {"t": [], "R": [], "w": []}
    cmd = {"t": [], "f": [], "tau": []}
    rel = {"t": [], "s": [], "e_v": []}
    truth = {"t": [], "pv": [], "vv": [], "pt": [], "vt": [], "eta": [], "R": [], "w": []}
    frames: list = []
    tags = {"t": [], "t_M_C": [], "R_M_C": []}
    frame_ns = int(round(1e9 / frames_hz)) if frames_hz else 0
    if frames_hz:
        from quadlog.camera import CameraModel
        from quadlog.vision.render import RenderParams, flat_tag_pose, render_tag_frame

        cam = CameraModel.from_config(cfg.camera)
        R_C_B = np.array(cfg.camera.R_C_B)
    n = int(round(duration_s * 1e9 / plant_dt_ns))
    t_first = None
    for k in range(n + 1):
        t_ns = t0_ns + k * plant_dt_ns
        ts = k * plant_dt_ns * 1e-9
        d_f = 0.3 * np.array([math.cos(ts), math.sin(ts), 0.2 * math.sin(2 * ts)])
        if (t_ns - t0_ns) % imu_ns == 0:
            imu["t"].append(t_ns)
            imu["R"].append(R @ exp_so3(rng.normal(0, 1e-3, 3)))
            imu["w"].append(Om + rng.normal(0, 1e-2, 3))
        pt = pt0 + vt * ts
        if (t_ns - t0_ns) % ctrl_ns == 0:
            s = p - pt
            e_v = v - vt
            if t_first is None:
                t_first = t_ns
            tc = (t_ns - t_first) * 1e-9
            out = stack.step(tc, ctrl_ns * 1e-9, s, e_v, imu["R"][-1], imu["w"][-1])
            f, tau = out.f, out.tau
            cmd["t"].append(t_ns)
            cmd["f"].append(f)
            cmd["tau"].append(tau)
            rel["t"].append(t_ns)
            rel["s"].append(s)
            rel["e_v"].append(e_v)
            truth["t"].append(t_ns)
            truth["pv"].append(p.copy())
            truth["vv"].append(v.copy())
            truth["pt"].append(pt.copy())
            truth["vt"].append(vt.copy())
            truth["eta"].append(d_f)  # target velocity constant: eta_f = d_f
            truth["R"].append(R.copy())
            truth["w"].append(Om.copy())
        if frame_ns and (t_ns - t0_ns) % frame_ns == 0:
            R_W_M, p_W_M = flat_tag_pose(pt)
            R_W_C = R @ R_C_B
            fr = render_tag_frame(cam, R_W_C, p, (R_W_M, p_W_M), 0, cfg.vision.tag_size, rng,
                                  RenderParams.clean())
            frames.append((t_ns, fr.gray))
            tags["t"].append(t_ns)
            tags["t_M_C"].append(R_W_C.T @ (p_W_M - p))
            tags["R_M_C"].append(R_W_C.T @ R_W_M)
        dtp = plant_dt_ns * 1e-9
        acc = -(f / m) * R[:, 2] + g * np.array([0, 0, 1.0]) + d_f
        dOm = np.linalg.solve(J, tau - np.cross(Om, J @ Om))
        p = p + v * dtp
        v = v + acc * dtp
        R = R @ exp_so3(Om * dtp)
        Om = Om + dOm * dtp
    streams = {
        "imu": _stream(imu["t"], R=imu["R"], omega=imu["w"], accel=np.zeros((len(imu["t"]), 3))),
        "command": _stream(cmd["t"], f=cmd["f"], tau=cmd["tau"]),
        "relative_state": _stream(rel["t"], s=rel["s"], e_v=rel["e_v"]),
        "truth_vehicle": _stream(truth["t"], p=truth["pv"], v=truth["vv"], R=truth["R"],
                                 omega=truth["w"]),
        "truth_target": _stream(truth["t"], p=truth["pt"], v=truth["vt"],
                                R=[np.eye(3)] * len(truth["t"]),
                                omega=np.zeros((len(truth["t"]), 3))),
        "mocap_vehicle": _stream(truth["t"], p=truth["pv"]),
        "mocap_target": _stream(truth["t"], p=truth["pt"]),
        "truth_eta_f": _stream(truth["t"], v=truth["eta"]),
    }
    if frames_hz:
        streams["tag_pose"] = _stream(tags["t"], p=tags["t_M_C"], R=tags["R_M_C"])
        streams["image"] = SimpleNamespace()
    log = FakeLog(streams, duration_s)
    log.frames = frames
    return log, cfg


@pytest.fixture(scope="module")
def flight():
    return closed_loop_log()


def test_logged_replay_reproduces_commands_exactly(flight):
    log, cfg = flight
    r = replay("flight.mcap", config=cfg, state_source="logged", log=log)
    c = r.summary.commands
    assert c["present"] and c["n_compared"] == len(log.read("command").stamp_ns)
    assert c["thrust"]["rel_rmse"] <= 1e-9
    assert all(x <= 1e-9 for x in c["torque"]["rel_rmse"])
    assert c["thrust"]["lag_s"] == 0
    assert r.summary.verdicts["commands_match"]["status"] == "pass"
    # the time origin is the first step and dt the stamp difference
    assert r.traces["t_s"].iloc[0] == 0.0
    assert np.allclose(r.traces["dt_s"], 0.005)


def test_logged_replay_with_wrong_gain_diverges(flight):
    log, cfg = flight
    bad = cfg.with_overrides({"controller": {"kr1": 30.0}})
    r = replay("flight.mcap", config=bad, state_source="logged", log=log)
    c = r.summary.commands
    assert max(c["torque"]["rel_rmse"]) > 1e-3
    assert r.summary.verdicts["commands_match"]["status"] == "fail"
    assert any(x is not None for x in c["torque"]["first_divergence_s"])


def test_truth_figures_and_observer(flight):
    log, cfg = flight
    r = replay("flight.mcap", config=cfg, state_source="logged", log=log)
    s = r.summary
    tr = r.traces
    # logged s equals truth here, so the vision error is zero and both clearances agree
    assert s.tracking["estimate_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert s.tracking["vision_rmse_m"] is None  # the estimator that flew is not known as vision
    assert s.safety["min_clearance_true_m"] == pytest.approx(s.safety["min_clearance_m"])
    assert np.allclose(tr["clearance_m"], np.abs(tr["s_z"]) - cfg.controller.gamma)
    assert s.observer["eta_f_source"] == "truth"
    e = np.linalg.norm(tr[["eta_hat_x", "eta_hat_y", "eta_hat_z"]].to_numpy()
                       - tr[["eta_f_true_x", "eta_f_true_y", "eta_f_true_z"]].to_numpy(), axis=1)
    assert np.allclose(tr["e_eta_norm"], e)
    assert s.observer["bound_violations"] == int(np.sum(e > tr["M_b"].to_numpy()))
    assert set(s.verdicts) == {"commands_match", "safety", "observer_bound",
                               "tracking_converged", "plausibility", "overall"}


def test_mocap_source_close_to_logged(flight):
    log, cfg = flight
    r = replay("flight.mcap", config=cfg, state_source="mocap", log=log)
    # mocap s is exact here and e_v a filtered derivative: commands close, not exact
    assert r.summary.state_source == "mocap"
    tr = r.traces
    rel = np.sqrt(np.mean((tr["f"] - tr["f_log"]) ** 2)) / np.sqrt(np.mean(tr["f_log"] ** 2))
    assert rel < 0.05  # over the whole run
    # the open-loop replay's V_T (36) leaves its bound: the summary's figures stop there
    c = r.summary.commands
    if r.summary.divergence.get("diverged"):
        assert c["up_to_s"] == r.summary.divergence["t_s"] and c["thrust"]["rel_rmse"] < 0.15


def test_missing_source_names_the_available_ones(flight):
    log, cfg = flight
    with pytest.raises(MissingTopicError, match="available state sources: logged, mocap"):
        replay("flight.mcap", config=cfg, state_source="vision", log=log)


def test_log_without_commands_replays_at_a_fixed_rate(flight):
    log, cfg = flight
    streams = {k: log.read(k) for k in log.roles if k != "command"}
    r = replay("nocmd.mcap", config=cfg, state_source="logged", log=FakeLog(streams),
               rate_hz=100.0)
    assert not r.summary.commands["present"]
    assert r.summary.commands["thrust"]["rmse_N"] is None
    assert any("no commands" in w for w in r.summary.warnings)
    assert np.allclose(np.diff(r.traces["stamp_ns"]), 10_000_000)
    assert r.summary.verdicts["commands_match"]["status"] == "n/a"
    assert "f_log" not in r.traces


class _EchoStack:
    """Records the inputs the loop hands over."""

    def __init__(self, cfg=None):
        self.calls = []
        self.resets = []

    def reset(self, s, e_v, R, t=0.0):
        self.resets.append(t)

    def step(self, t, dt, s, e_v, R, Omega):
        self.calls.append((t, dt, np.array(s), np.array(Omega)))
        return SimpleNamespace(as_row=lambda: {"f": float(s[0])})


def test_zoh_rule_dt_rule_nan_and_jump():
    # grid 0, 10, 20, 30, 200, 210 ms; IMU at 0, 7, 25 ms; state at 0, 15 ms
    ms = 1_000_000
    grid = np.array([0, 10, 20, 30, 200, 210], dtype=np.int64) * ms
    imu_ns = np.array([0, 7, 25], dtype=np.int64) * ms
    imu_R = np.stack([np.eye(3)] * 3)
    imu_w = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    st_ns = np.array([0, 15, 30], dtype=np.int64) * ms
    s = np.array([[0.0, 0, -1], [1.0, 0, -1], [np.nan, 0, -1]])
    src = ZohSource("logged", st_ns, s, np.zeros((3, 3)), 0.25)
    stack = _EchoStack()
    out = run_loop(grid, imu_ns, imu_R, imu_w, src, stack, max_dt_s=0.1, default_dt_s=0.005)
    # step at 30 ms has s = NaN (newest sample at 30 ms) -> skipped; 200, 210 also (held NaN)
    assert out.skipped["nan_steps"] == 3
    t, dt, s_in, w_in = zip(*stack.calls, strict=True)
    assert np.allclose(t, [0.0, 0.01, 0.02])
    assert np.allclose(dt, [0.01, 0.01, 0.01])
    assert [x[0] for x in s_in] == [0.0, 0.0, 1.0]  # state newest <= t
    assert [x[0] for x in w_in] == [0.0, 1.0, 1.0]  # IMU newest <= t (7 ms for 10 and 20 ms)


def test_time_jump_resets_and_does_not_integrate_across():
    ms = 1_000_000
    grid = np.array([0, 10, 20, 500, 510, 520], dtype=np.int64) * ms
    imu_ns = np.array([0], dtype=np.int64)
    src = ZohSource("logged", np.array([0], dtype=np.int64), np.array([[0.0, 0, -1]]),
                    np.zeros((1, 3)), 1.0)
    stack = _EchoStack()
    out = run_loop(grid, imu_ns, np.eye(3)[None], np.zeros((1, 3)), src, stack, max_dt_s=0.1,
                   default_dt_s=0.005)
    dts = [c[1] for c in stack.calls]
    assert np.allclose(dts, [0.01, 0.01, 0.01, 0.01, 0.01, 0.01])  # 20 ms step reuses 10 ms
    assert out.skipped["time_jumps"] == 1
    assert stack.resets == pytest.approx([0.0, 0.5])  # reset at the step after the gap
    assert out.n_rows == 6


def test_failure_mid_way_keeps_partial_rows():
    class Boom(_EchoStack):
        def step(self, t, dt, s, e_v, R, Omega):
            if len(self.calls) == 3:
                raise RuntimeError("solver exploded")
            return super().step(t, dt, s, e_v, R, Omega)

    grid = np.arange(10, dtype=np.int64) * 5_000_000
    src = ZohSource("logged", np.array([0], dtype=np.int64), np.array([[0.0, 0, -1]]),
                    np.zeros((1, 3)), 1.0)
    out = run_loop(grid, np.array([0], dtype=np.int64), np.eye(3)[None], np.zeros((1, 3)), src,
                   Boom(), max_dt_s=0.1, default_dt_s=0.005)
    assert out.n_rows == 3
    assert "solver exploded" in out.error


def test_state_at_fields():
    st = StateAt(np.zeros(3), np.ones(3), 0.1, False, 2)
    assert st.n_tags == 2 and not st.stale


def test_observer_driven_by_applied_command_is_euler_13():
    """One step with observer_drive: z_1 = z_0 - alpha dt (U_applied + g e3 + z_0 + alpha e_v)."""
    cfg = load_config()
    stack = ControllerStack(cfg)
    s, e_v = np.array([0.1, -0.2, -1.5]), np.array([0.3, 0.0, 0.2])
    R = exp_so3(np.array([0.1, 0.05, 0.3]))
    f_log = np.array([12.0])
    src = ZohSource("logged", np.array([0], dtype=np.int64), s[None], e_v[None], 1.0)
    run_loop(np.array([0], dtype=np.int64), np.array([0], dtype=np.int64), R[None],
             np.zeros((1, 3)), src, stack, max_dt_s=0.1, default_dt_s=0.005,
             f_log=f_log, tau_log=np.zeros((1, 3)),
             observer_drive=(cfg.vehicle.m, cfg.controller.alpha))
    a, dt, g, m = cfg.controller.alpha, 0.005, cfg.vehicle.g, cfg.vehicle.m
    z0 = -a * e_v
    U_app = -(f_log[0] / m) * R[:, 2]
    expect = z0 - a * dt * (U_app + np.array([0, 0, g]) + z0 + a * e_v)
    assert np.allclose(stack.state.z, expect, rtol=0, atol=1e-12)


def test_open_loop_observer_drift_is_removed_by_the_applied_drive(flight):
    log, cfg = flight
    errs = {}
    for mode in ("replayed", "logged"):
        r = replay("flight.mcap", config=cfg, state_source="mocap", log=log,
                   observer_input=mode)
        errs[mode] = float(np.nanmax(r.traces["e_eta_norm"].to_numpy()[100:]))
    # open loop on inputs that differ from the onboard ones, the self-driven observer
    # integrates the command mismatch; driven by the applied thrust it stays near eta_f
    assert errs["logged"] < errs["replayed"]
    assert errs["logged"] < 5.0


def _without(log, *roles):
    return FakeLog({k: log.read(k) for k in log.roles if k not in roles})


def test_eta_f_from_mocap_when_no_sim_truth(flight):
    log, cfg = flight
    lg = _without(log, "truth_eta_f", "truth_vehicle", "truth_target")
    r = replay("flight.mcap", config=cfg, state_source="logged", log=lg)
    o = r.summary.observer
    assert o["eta_f_source"] == "mocap"
    # the reconstruction from mocap (7) recovers the simulated d_f (= eta_f here) closely
    tr = r.traces
    ref = np.stack([log.read("truth_eta_f").v[:, i] for i in range(3)], axis=1)
    rec = tr[["eta_f_true_x", "eta_f_true_y", "eta_f_true_z"]].to_numpy()
    inner = slice(60, -60)
    assert np.sqrt(np.mean(np.sum((rec[inner] - ref[inner]) ** 2, axis=1))) < 0.5


def test_nan_and_jump_reported_in_summary_and_partial_outputs(flight, tmp_path):
    log, cfg = flight
    rs = log.read("relative_state")
    s = rs.s.copy()
    s[100:105] = np.nan
    stamps = rs.stamp_ns.copy()
    streams = {k: log.read(k) for k in log.roles}
    streams["relative_state"] = SimpleNamespace(stamp_ns=stamps, log_ns=stamps, s=s, e_v=rs.e_v)
    c = log.read("command")
    keep = np.ones(len(c.stamp_ns), bool)
    keep[300:340] = False  # a 0.2 s hole in the commands: a time jump
    streams["command"] = SimpleNamespace(stamp_ns=c.stamp_ns[keep], log_ns=c.log_ns[keep],
                                         f=c.f[keep], tau=c.tau[keep])

    class Boom(ControllerStack):
        n = 0

        def step(self, *a, **k):
            Boom.n += 1
            if Boom.n == 450:
                raise RuntimeError("numerical trouble")
            return super().step(*a, **k)

    out = tmp_path / "partial"
    r = replay("flight.mcap", config=cfg, state_source="logged", log=FakeLog(streams),
               out_dir=out, report=False, overlay=False, stack_factory=Boom)
    sk = r.summary.skipped
    assert sk["nan_steps"] == 5 and sk["time_jumps"] == 1
    assert any("time jump" in w for w in r.summary.warnings)
    assert any("numerical trouble" in w for w in r.summary.warnings)
    assert r.summary.n_steps == 449
    assert (out / "summary.json").exists() and (out / "traces.parquet").exists()


def test_chunked_rows_give_the_same_traces(flight, monkeypatch):
    import quadlog.replay.loop as loop_mod

    log, cfg = flight
    a = replay("flight.mcap", config=cfg, state_source="logged", log=log).traces
    monkeypatch.setattr(loop_mod, "CHUNK_ROWS", 7)
    b = replay("flight.mcap", config=cfg, state_source="logged", log=log).traces
    assert len(a) == len(b) == 601
    pd_testing = pytest.importorskip("pandas.testing")
    pd_testing.assert_frame_equal(a, b)


def test_eta_f_from_mocap_written_in_segments_equals_in_memory(flight, tmp_path, monkeypatch):
    """The eta_f reconstruction's centred window across the sink's segments, in a real replay:
    traces.parquet written 64 rows at a time (the loop handing over 16) holds the in-memory
    replay's columns, eta_f to round-off, everything else exactly."""
    import quadlog.replay.loop as loop_mod
    import quadlog.replay.sink as sink_mod

    log, cfg = flight
    lg = _without(log, "truth_eta_f", "truth_vehicle", "truth_target")
    a = replay("flight.mcap", config=cfg, state_source="logged", log=lg)
    monkeypatch.setattr(loop_mod, "CHUNK_ROWS", 16)
    monkeypatch.setattr(sink_mod, "SEGMENT_ROWS", 64)
    b = replay("flight.mcap", config=cfg, state_source="logged", log=lg, out_dir=tmp_path / "o",
               report=False, overlay=False)
    assert b.summary.observer["eta_f_source"] == "mocap"
    ta, tb = a.traces, b.traces
    assert list(ta.columns) == list(tb.columns) and len(ta) == len(tb) == 601
    eta = ["eta_f_true_x", "eta_f_true_y", "eta_f_true_z", "e_eta_norm"]
    # (the rows within half a window of the flight's ends are NaN in both: dropped edges)
    assert np.allclose(ta[eta].to_numpy(), tb[eta].to_numpy(), rtol=0, atol=1e-9, equal_nan=True)
    assert np.isfinite(ta[eta].to_numpy()).any()
    rest = [c for c in ta.columns if c not in eta]
    pd_testing = pytest.importorskip("pandas.testing")
    pd_testing.assert_frame_equal(ta[rest], tb[rest], check_dtype=False)


def test_unwritable_out_dir_is_one_clear_error(flight, tmp_path):
    from quadlog.errors import QuadlogError

    log, cfg = flight
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(QuadlogError, match="cannot write the summary"):
        replay("flight.mcap", config=cfg, state_source="logged", log=log,
               out_dir=blocker / "out", report=False)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 8, 9, 16, 17])
def test_block_dts_are_the_whole_grids(n, monkeypatch):
    """dt per block of steps (run_loop takes its inputs a block at a time) equals the
    whole grid's: to the next stamp, the last step reusing the one before."""
    import quadlog.replay.loop as loop_mod

    monkeypatch.setattr(loop_mod, "CHUNK_ROWS", 4)
    rng = np.random.default_rng(n)
    grid = np.cumsum(rng.integers(1, 10_000_000, n)).astype(np.int64)
    want = np.empty(n)
    if n > 1:
        want[:-1] = np.diff(grid) * 1e-9
        want[-1] = want[-2]
    else:
        want[0] = 0.005
    got = [d for k in range(0, n, 4) for d in loop_mod._block_dts(grid, k, 0.005)]
    assert got == want.tolist()
