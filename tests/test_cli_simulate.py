"""`quadlog simulate`: list, write a log, compare, bad input -> exit 2 with one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadlog.cli.main import run


def test_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["simulate", "--list"]) == 0
    out = capsys.readouterr().out
    for n in ("sim_a", "sim_b", "sim_c", "exp_stationary", "landing"):
        assert n in out


def test_simulate_writes_a_readable_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    from quadlog.bagio import open_log

    out = tmp_path / "a.mcap"
    assert run(["simulate", "sim_b", "--out", str(out), "--duration", "0.5", "--seed", "2",
                "--images", "none", "--quiet"]) == 0
    assert "sim_b" in capsys.readouterr().out
    with open_log(out) as log:
        assert log.read("command").f.shape[0] == 251
    # exists -> error unless --force; deterministic per seed
    assert run(["simulate", "sim_b", "--out", str(out), "--duration", "0.5", "-q"]) == 2
    out2 = tmp_path / "b.mcap"
    assert run(["simulate", "sim_b", "--out", str(out2), "--duration", "0.5", "--seed", "2",
                "--images", "none", "-q"]) == 0
    with open_log(out) as a, open_log(out2) as b:
        assert (a.read("command").tau == b.read("command").tau).all()


def test_config_file_overrides_the_scenario(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\ngamma = 0.6\n")
    from quadlog.cli.cmd_simulate import _load

    sc = _load("sim_b", cfg)
    assert sc.config.controller.gamma == 0.6 and sc.config.controller.cbf  # scenario kept
    # kept through later scenario overrides (what compare does)
    assert sc.with_overrides({"duration_s": 1.0}).config.controller.gamma == 0.6
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\ngama = 0.6\n")
    assert run(["simulate", "sim_b", "--out", str(tmp_path / "x.mcap"), "--config", str(bad),
                "-q"]) == 2


@pytest.mark.parametrize("args,needle", [
    (["simulate", "nope", "--out", "x.mcap"], "unknown scenario"),
    (["simulate", "sim_a", "--out", "x.mcap", "--format", "zip"], "--format"),
    (["simulate", "sim_a", "--out", "x.mcap", "--images", "gif"], "--images"),
    (["simulate", "sim_a"], "--out"),
    (["simulate"], "SCENARIO"),
    (["simulate", "sim_a", "--out", "x.mcap", "--estimator", "oracle"], "--estimator"),
])
def test_bad_input_is_one_line_exit_2(args: list[str], needle: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str],
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert run(args) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_bad_scenario_file_names_file_and_key(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "mine.toml"
    p.write_text('extends = "sim_a"\n[sensors]\nestimater = "vision"\n')
    assert run(["simulate", str(p), "--out", str(tmp_path / "o.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and "sensors.estimater" in err


def test_compare_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["simulate", "compare", "--duration", "3", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["scenario"] == "sim_c" and d["duration_s"] == 3.0
    for k in ("min_clearance_m", "jerk_rms_m_s3", "thrust_energy_N2s"):
        assert k in d["cbf"] and k in d["apf"]
    assert len(d["findings"]) == 4  # RMS jerk, peak jerk, energy, clearance
    assert set(d["claims"]) == {"smoother_rms_jerk", "smoother_peak_jerk", "lower_energy"}


def test_compare_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["simulate", "compare", "--duration", "2", "-q"]) == 0
    out = capsys.readouterr().out
    assert "CBF-QP" in out and "APF" in out and "paper's claim" in out
