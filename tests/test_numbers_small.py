"""The smaller findings about the replay's figures and messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadlog.metrics.commands import compare_channel, compare_commands
from quadlog.metrics.verdicts import commands_verdict

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "landing_cbf_on.mcap"


def test_lag_search_says_when_it_is_clipped():
    t = np.arange(2000) * 0.002
    x = np.sin(3 * t)
    late = np.sin(3 * (t - 0.3))  # logged lags by 0.3 s, beyond the 0.1 s searched
    c = compare_channel(t, late, x, tol=0.05, max_lag_s=0.1)
    assert c.lag_s == pytest.approx(0.1) and c.lag_at_limit
    c = compare_channel(t, np.sin(3 * (t - 0.02)), x, tol=0.05, max_lag_s=0.1)
    assert c.lag_s == pytest.approx(0.02) and not c.lag_at_limit


def test_first_divergence_needs_persistence():
    t = np.arange(1000) * 0.002
    a = np.zeros(1000)
    b = a.copy()
    b[100] = 1.0           # one sample over the tolerance: not a divergence
    b[600:] = 1.0          # this is
    c = compare_channel(t, a, b, tol=0.05, max_lag_s=0.0)
    assert c.first_divergence_s == pytest.approx(1.2)


def test_command_tolerance_is_relative_to_the_command():
    """The 0.01 N m absolute tolerance was met only bit-identically or not at all: a torque
    error of 1e-3 N m on a 36 N m RMS command is 3e-5 of it, no reproduction."""
    t = np.arange(1000) * 0.002
    f = 14.7 + np.sin(t)
    tau = np.column_stack([36 * np.sin(5 * t), 36 * np.cos(5 * t), 0 * t])
    d = compare_commands(t, f, tau, f, tau + 1e-3, thrust_tol_N=0.05, torque_tol_Nm=0.01,
                         max_lag_s=0.0)
    v = commands_verdict({"present": True, **d}, 0.05, 0.01, "logged", rel_tol=1e-6)
    assert v["status"] == "fail"
    d = compare_commands(t, f, tau, f + 1e-14, tau + 1e-12, thrust_tol_N=0.05,
                         torque_tol_Nm=0.01, max_lag_s=0.0)
    assert commands_verdict({"present": True, **d}, 0.05, 0.01, "logged",
                            rel_tol=1e-6)["status"] == "pass"


def test_sign0_effect_is_explained(tmp_path):
    """Another QP path (OSQP) agrees on U_c to ~1e-11 but flips the differentiator's sign(e)
    at step 0, so the torques differ by a few % of their RMS: the verdict says why."""
    from quadlog.replay import replay
    from quadlog.sim import get_scenario, simulate_to_log

    path = tmp_path / "l.mcap"
    sc = get_scenario("landing").replace(duration_s=2.0)
    simulate_to_log(sc, path, fmt="mcap", images="none", estimator="noisy_truth")
    cfg = sc.config.with_overrides({"controller": {"qp_solver": "osqp"}})
    r = replay(path, config=cfg, state_source="logged", report=False, overlay=False)
    v = r.summary.verdicts["commands_match"]
    c = r.summary.commands
    if c["torque"]["norm_rmse_Nm"] < 1e-9:
        pytest.skip("OSQP reproduced the closed form bit for bit on this run")
    assert c["thrust"]["rmse_N"] <= 1e-6 * c["thrust"]["rms_N"]
    assert v["status"] == "fail" and any("sign(0)" in x for x in v["details"])


def test_replay_messages(tmp_path, capsys):
    from quadlog.cli.main import run
    from quadlog.errors import UsageError
    from quadlog.replay import replay

    if not SAMPLE.exists():
        pytest.skip("no bundled sample")
    assert run(["replay", str(SAMPLE), "-s", "logged", "--out", str(tmp_path / "o"),
                "--no-report", "--no-overlay"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # rich wraps lines
    wrote = out[out.index("wrote"):]
    assert "report.html" not in wrote and "replay.mcap" not in wrote
    # the first thing a new user sees: why the observer bound fails, in one line
    assert "why:" in out and "exact e_v" in out
    # the warnings do not contradict each other about /sim/config
    assert "no /sim/config" not in out
    # a bad --out is caught before the replay (exit 2, one line)
    (tmp_path / "file").write_text("x")
    assert run(["replay", str(SAMPLE), "--out", str(tmp_path / "file" / "sub")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    # replay(config={...}) takes sections; a wrong type is one clear error, not a TypeError
    res = replay(SAMPLE, config={"controller": {"s_d": [0.0, 0.0, -0.4], "gamma": 0.7}},
                 state_source="logged", report=False, overlay=False)
    assert res.summary.config["controller"]["s_d"] == [0.0, 0.0, -0.4]
    with pytest.raises(UsageError, match="config"):
        replay(SAMPLE, config=3, state_source="logged")  # type: ignore[arg-type]
    # a notebook user sees the warnings through the warnings module
    from quadlog.replay.api import ReplayWarning

    with pytest.warns(ReplayWarning):
        replay(SAMPLE, state_source="logged", report=False, overlay=False)
