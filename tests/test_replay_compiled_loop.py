"""The replay's step loop runs compiled (quadlog.replay.kloop) for the compiled ControllerStack,
with the same rows as the Python loop that steps other stacks (the OSQP variant, a subclass):
same ZOH choice, dt rule, skips, resets after time jumps, --resync, observer drive (13).

Finding: the per-step loop in Python, calling the compiled stack once per step, made a 60 s
logged replay at 200 Hz spend 2.8 s of its 4.9 s (profiled) in the loop: the stack call, the
source's per-step searchsorted and the per-row Python lists. Compiled, the loop is 0.09 s.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import quadlog.replay.loop as loop_mod
from quadlog.controllers.stack import ControllerStack
from quadlog.replay import replay

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def _sample(name: str) -> Path:
    p = SAMPLES / name
    if not p.exists() or p.stat().st_size < 1000:  # (a checkout without the sample logs)
        pytest.skip(f"{name} is not in data_samples")
    return p


def _both(monkeypatch: pytest.MonkeyPatch, log: Path, **kw):  # noqa: ANN202
    kw = {"report": False, "overlay": False, **kw}
    a = replay(log, **kw)
    with monkeypatch.context() as m:
        m.setattr(loop_mod, "_compiled", lambda stack: False)
        b = replay(log, **kw)
    return a, b


def _summary_json(r) -> str:  # noqa: ANN001
    d = r.summary.to_dict()
    d.pop("created_utc", None)
    return json.dumps(d, sort_keys=True, default=str)


def test_the_default_stack_is_never_stepped_from_python(monkeypatch, tmp_path):
    """replay() with the compiled stack makes no per-step call into the stack from Python."""
    log = _sample("landing_flyable_cbf_on.mcap")
    calls = {"n": 0}
    orig = ControllerStack._call

    def counting(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls["n"] += 1
        return orig(self, *a, **k)

    monkeypatch.setattr(ControllerStack, "_call", counting)
    r = replay(log, state_source="logged", report=False, overlay=False)
    assert r.summary.n_steps > 900
    assert calls["n"] == 0


@pytest.mark.parametrize(("name", "source"), [
    ("landing_flyable_cbf_on.mcap", "logged"),
    ("landing_flyable_cbf_off.bag", "logged"),
    ("landing_flyable_cbf_on.mcap", "mocap"),  # observer driven by the applied command (13)
    ("landing_flyable_cbf_off.bag", "detections"),  # the onboard estimator, asked per step
])
def test_compiled_rows_and_summary_equal_the_python_loops(monkeypatch, name, source):
    a, b = _both(monkeypatch, _sample(name), state_source=source)
    pd.testing.assert_frame_equal(a.traces, b.traces)
    assert _summary_json(a) == _summary_json(b)
    if source != "mocap":  # the onboard inputs: the logged commands to round-off
        assert a.summary.verdicts["commands_match"]["status"] == "pass"
    else:
        assert a.summary.observer["observer_input"] == "logged"


def test_every_sample_reproduces_its_commands_within_the_tolerance():
    """The data_samples' logged replays (compiled) reproduce the logged commands to within
    replay.command_rel_tol of their RMS (data_samples/README.md's table)."""
    for name in ("landing_cbf_on.mcap", "landing_cbf_off.bag", "landing_flyable_cbf_on.mcap",
                 "landing_flyable_cbf_off.bag"):
        r = replay(_sample(name), state_source="logged", report=False, overlay=False)
        c = r.summary.commands
        tol = r.summary.to_dict()["config"]["replay"]["command_rel_tol"]
        assert c["thrust"]["rel_rmse"] <= tol, name
        assert max(c["torque"]["rel_rmse"]) <= tol, name
        assert r.summary.verdicts["commands_match"]["status"] == "pass", name


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    from quadlog.sim import get_scenario, simulate_to_log

    path = tmp_path_factory.mktemp("kloop") / "sim_b.mcap"
    simulate_to_log(get_scenario("sim_b").replace(duration_s=2.0), path, fmt="mcap",
                    images="none")
    return path


@pytest.mark.parametrize("source", ["logged", "detections"])
def test_resync_schedule_compiled_equals_python(monkeypatch, sim_log, source):
    a, b = _both(monkeypatch, sim_log, state_source=source, resync_s=0.1)
    assert a.summary.commands["resync"] == b.summary.commands["resync"]
    assert a.summary.commands["resync"]["n"] == pytest.approx(20, abs=1)
    pd.testing.assert_frame_equal(a.traces, b.traces)


def test_time_jumps_nan_steps_and_skips_compiled_equal_python():
    """The loop's rules on made-up streams: ZOH choice, NaN skips, a time jump (reset after it,
    the previous dt reused), before the first IMU / state sample."""
    from quadlog.replay.sources import ZohSource

    ms = 1_000_000
    grid = np.array([0, 5, 10, 20, 30, 40, 200, 210, 215, 220, 230], dtype=np.int64) * ms
    imu_ns = np.array([3, 7, 25], dtype=np.int64) * ms
    R = np.stack([np.eye(3)] * 3)
    w = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    st_ns = np.array([8, 15, 30, 32, 205, 212, 218], dtype=np.int64) * ms
    s = np.array([[0.1, 0, -1.2], [0.2, 0, -1.1], [np.nan, 0, -1], [0.1, 0.1, -1.0],
                  [0.1, 0.2, -0.9], [0.1, 0.2, -0.9], [0.1, 0.2, -0.8]])
    e_v = np.full((7, 3), 0.05)
    e_v[5, 1] = np.inf
    f_log = np.linspace(14.0, 15.0, grid.size)
    tau_log = np.zeros((grid.size, 3))
    from quadlog.config import load_config

    cfg = load_config()
    outs = []
    orig = loop_mod._compiled
    for compiled in (True, False):
        if not compiled:
            loop_mod._compiled = lambda st: False
        try:
            src = ZohSource("logged", st_ns, s, e_v, 0.004)
            out = loop_mod.run_loop(grid, imu_ns, R, w, src, ControllerStack(cfg), max_dt_s=0.1,
                                    default_dt_s=0.005, f_log=f_log, tau_log=tau_log,
                                    observer_drive=(cfg.vehicle.m, cfg.controller.alpha))
        finally:
            loop_mod._compiled = orig
        outs.append(out)
    a, b = outs
    assert a.skipped == b.skipped
    assert a.skipped["no_imu_yet"] == 1 and a.skipped["no_state_yet"] == 1
    assert a.skipped["nan_steps"] == 2 and a.skipped["time_jumps"] == 1  # 30 ms, 215 ms
    assert a.warnings == b.warnings and a.t0_ns == b.t0_ns == 10 * ms
    pd.testing.assert_frame_equal(a.frame(), b.frame())
    assert a.frame()["vision_stale"].any()


def test_a_source_failing_mid_way_keeps_the_rows_before_it(sim_log, monkeypatch):
    """The compiled loop asks a Python source per step; when it raises, the rows computed
    before it are kept and the error says where the loop stopped."""
    from quadlog.replay.sources import OnboardSource

    orig = OnboardSource.at
    calls = {"n": 0}

    def at(self, t_ns, dt_s):  # noqa: ANN001, ANN202
        calls["n"] += 1
        if calls["n"] == 300:
            raise ValueError("estimator exploded")
        return orig(self, t_ns, dt_s)

    monkeypatch.setattr(OnboardSource, "at", at)
    r = replay(sim_log, state_source="detections", report=False, overlay=False)
    assert any("estimator exploded" in w and "replay stopped at step 299" in w
               for w in r.summary.warnings)
    assert 0 < r.summary.n_steps < 300
