"""`quadlog replay` through the CLI entry point: files written, exit codes, clear errors."""

from __future__ import annotations

import json

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.cli.main import run


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=1.0)
    d = tmp_path_factory.mktemp("cli")
    cfg_path = d / "cfg.toml"
    # the flight's config differs from the defaults (s_d): pass it as a file, as a user would
    cfg_path.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n')
    return {"flight": write_flight(d / "flight.mcap", "mcap", log, cfg, images=False),
            "cfg": cfg_path, "dir": d}


def test_replay_writes_default_folder(logs, monkeypatch, capsys):
    monkeypatch.chdir(logs["dir"])
    code = run(["replay", str(logs["flight"]), "--config", str(logs["cfg"]),
                "--state-source", "logged", "--no-report", "--no-overlay", "--quiet"])
    assert code == 0
    out = logs["dir"] / "reports" / "flight"
    d = json.loads((out / "summary.json").read_text())
    assert d["state_source"] == "logged"
    assert d["commands"]["thrust"]["rel_rmse"] <= 1e-9
    assert (out / "traces.parquet").exists()
    assert capsys.readouterr().err == ""


def test_vision_without_images_exits_2_naming_sources(logs, tmp_path, capsys):
    code = run(["replay", str(logs["flight"]), "--state-source", "vision", "--out",
                str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert "available state sources: logged, mocap" in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_fail_on_verdict_exit_code(logs, tmp_path, capsys):
    # the default config (s_d = 1 m) differs from the one that flew: commands do not match
    args = ["replay", str(logs["flight"]), "--state-source", "logged", "--out",
            str(tmp_path / "y"), "--no-report", "--no-overlay", "--quiet"]
    assert run(args) == 0  # a completed replay exits 0 even when a verdict fails
    assert run(args + ["--fail-on-verdict"]) == 1
    d = json.loads((tmp_path / "y" / "summary.json").read_text())
    assert d["verdicts"]["commands_match"]["status"] == "fail"


def test_bad_inputs_exit_2(tmp_path, capsys):
    assert run(["replay", str(tmp_path / "missing.mcap"), "--quiet"]) == 2
    assert run(["replay", str(tmp_path), "--state-source", "telepathy", "--quiet"]) == 2
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log at all")
    assert run(["replay", str(junk), "--quiet", "--out", str(tmp_path / "z")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err


def test_quadlog_simulate_then_replay_logged_matches(tmp_path):
    """The README's round trip through the two commands: exact in logged mode."""
    log = tmp_path / "sim.mcap"
    assert run(["simulate", "landing", "--out", str(log), "--duration", "1", "--images", "none",
                "--estimator", "noisy_truth", "--quiet"]) == 0
    out = tmp_path / "rep"
    assert run(["replay", str(log), "-s", "logged", "--out", str(out), "--no-report",
                "--no-overlay", "--quiet"]) == 0
    d = json.loads((out / "summary.json").read_text())
    assert d["commands"]["thrust"]["rel_rmse"] <= 1e-9
    assert max(d["commands"]["torque"]["rel_rmse"]) <= 1e-9


def test_truncated_log_fails_then_replays_with_recover(repo_root, tmp_path, capsys):
    """Nothing lost: a log cut in half fails with one line that points at --recover, and with
    --recover replays the flight before the damage and says what it kept."""
    sample = repo_root / "data_samples" / "landing_cbf_on.mcap"
    data = sample.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    args = ["replay", str(cut), "--state-source", "logged", "--out", str(tmp_path / "r"),
            "--no-report", "--no-overlay", "--quiet"]
    assert run(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cut.mcap" in err and "--recover" in err
    assert not (tmp_path / "r").exists()  # no empty output folder left behind
    assert run(args + ["--recover"]) == 0
    d = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert d["n_steps"] > 500
    assert any("recovered" in w for w in d["warnings"])
    # what was kept replays exactly, except the last few steps, whose newest IMU sample (logged
    # 2 ms after its stamp) was in the damaged part
    import numpy as np
    import pandas as pd

    t = pd.read_parquet(tmp_path / "r" / "traces.parquet")
    head = t.iloc[: len(t) - 20]
    np.testing.assert_allclose(head["f"], head["f_log"], rtol=1e-9, atol=1e-9)
