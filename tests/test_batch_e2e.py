"""End to end with the real replay on simulated logs through local processes: a two-log batch,
its cache, and missing/damaged logs as failed rows (Dask: test_batch_dask.py; the [simulate]
step: test_batch_simulate.py).

Logs are short Sim B flights (1.5 s, no images, noisy-truth onboard estimate) made once per
session with ``quadlog simulate``; runs use state source ``logged`` so that they are fast and the
replay must reproduce the flown commands (commands_match = pass with the scenario's config).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadlog.batch import load_pipeline, run_batch
from quadlog.cli.main import run
from quadlog.replay import SCHEMA

SCENARIO = "sim_b"
DURATION_S = 1.5


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


def simulate(out: Path, seed: int, duration_s: float = DURATION_S) -> Path:
    code = run(["simulate", SCENARIO, "--out", str(out), "--format", "mcap", "--seed", str(seed),
                "--duration", str(duration_s), "--images", "none",
                "--estimator", "noisy_truth"])
    assert code == 0, f"quadlog simulate failed with exit code {code}"
    return out


@pytest.fixture(scope="session")
def sim_logs(tmp_path_factory) -> Path:
    """Two short simulated logs (logs/flight_1.mcap, logs/flight_2.mcap) and a damaged copy."""
    d = tmp_path_factory.mktemp("batch_e2e")
    logs = d / "logs"
    logs.mkdir()
    for i in (1, 2):
        simulate(logs / f"flight_{i}.mcap", seed=i)
    bad = d / "damaged"
    bad.mkdir()
    data = (logs / "flight_1.mcap").read_bytes()
    (bad / "truncated.mcap").write_bytes(data[: len(data) // 3])
    (bad / "garbage.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x07" * 4000)
    return d


def write_pipeline(d: Path, name: str, body: str) -> Path:
    p = d / f"{name}.toml"
    p.write_text(body)
    return p


def flight_config(d: Path) -> Path:
    """The config the flights flew (the scenario's), as a base config file."""
    from quadlog.config import to_toml
    from quadlog.sim.scenario import get_scenario

    p = d / "flown.toml"
    if not p.exists():
        p.write_text(to_toml(get_scenario(SCENARIO).config, comments=False))
    return p


@pytest.fixture(scope="session")
def local_batch(sim_logs):
    flight_config(sim_logs)
    pipe = load_pipeline(write_pipeline(sim_logs, "two", """
title = "two flights"
logs = ["logs/*.mcap"]
config = "flown.toml"
state_sources = ["logged"]
[outputs]
dir = "out_local"
keep = ["summary.json", "report.html"]
"""))
    return pipe, run_batch(pipe, workers=2, force=True)


@pytest.mark.slow
def test_two_log_batch_local_processes(local_batch):
    _, res = local_batch
    assert res.n_failed == 0, [r.reason for r in res.results]
    assert [r["log"] for r in res.rows] == ["logs/flight_1.mcap", "logs/flight_2.mcap"]
    for row in res.rows:
        assert row["status"] == "ok" and row["reason"] is None
        # logged replay with the flown config reproduces the flown commands
        assert row["commands_match"] == "pass"
        assert row["commands.thrust.rmse_N"] is not None
        assert row["commands.thrust.rmse_N"] <= 1e-6
        assert (res.out_dir / row["report"]).is_file()
        summ = json.loads((res.out_dir / row["summary"]).read_text())
        assert summ["schema"] == SCHEMA and summ["state_source"] == "logged"
        assert row["n_steps"] == summ["n_steps"] > 0


def test_rerun_is_cached_and_index_unchanged(local_batch):
    pipe, res = local_batch
    before = (res.out_dir / "index.json").read_bytes()
    again = run_batch(pipe, workers=2)
    assert again.n_cached == 2
    assert (again.out_dir / "index.json").read_bytes() == before


@pytest.mark.slow
def test_missing_and_damaged_logs_are_failed_rows(sim_logs, capsys):
    flight_config(sim_logs)
    p = write_pipeline(sim_logs, "with_bad", """
logs = ["logs/flight_2.mcap", "damaged/*.mcap", "logs/not_flown.mcap"]
config = "flown.toml"
state_sources = ["logged"]
[outputs]
dir = "out_bad"
keep = ["summary.json"]
""")
    code = run(["batch", str(p), "--workers", "2", "--quiet"])
    assert code == 2  # some runs failed: bad input; the batch still finished
    err = capsys.readouterr().err
    assert "3 of 4 runs failed or are partial" in err
    doc = json.loads((sim_logs / "out_bad" / "index.json").read_text())
    rows = {r["log"]: r for r in doc["rows"]}
    assert rows["logs/flight_2.mcap"]["status"] == "ok"
    for name in ("damaged/truncated.mcap", "damaged/garbage.mcap", "logs/not_flown.mcap"):
        assert rows[name]["status"] == "failed", name
        reason = rows[name]["reason"]
        assert reason and "\n" not in reason and "Traceback" not in reason
        assert not reason.startswith("internal error"), reason
        assert rows[name]["overall"] == "error" and rows[name]["report"] is None
    assert "no such file" in rows["logs/not_flown.mcap"]["reason"]
    assert doc["n_failed"] == 3
    html = (sim_logs / "out_bad" / "index.html").read_text()
    assert "truncated.mcap" in html and "not_flown.mcap" in html
