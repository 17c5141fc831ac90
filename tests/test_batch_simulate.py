"""The pipeline's [simulate] step: `quadlog simulate` makes the logs, they are replayed with
their scenario's own config, and both steps are cached (a changed seed redoes both)."""

from __future__ import annotations

import shutil

import pytest
from test_batch_e2e import SCENARIO, write_pipeline

from quadlog.batch import load_pipeline, run_batch


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


@pytest.mark.slow
def test_simulate_step_then_replay_and_its_cache(tmp_path):
    p = write_pipeline(tmp_path, "simpipe", f"""
state_sources = ["logged"]
[simulate]
scenarios = ["{SCENARIO}"]
out = "logs"
duration_s = 1.0
seed = 3
images = "none"
estimator = "noisy_truth"
[outputs]
dir = "out"
keep = ["summary.json"]
""")
    pipe = load_pipeline(p)
    r1 = run_batch(pipe, workers=1)
    assert [s.status for s in r1.sim_results] == ["ok"], r1.sim_results
    assert (tmp_path / "logs" / f"{SCENARIO}.mcap").is_file()
    # replayed with the scenario's own config: the flown commands are reproduced
    assert r1.n_failed == 0 and r1.rows[0]["commands_match"] == "pass"
    r2 = run_batch(pipe, workers=1)
    assert r2.sim_results[0].cached and r2.n_cached == 1
    # a different seed re-simulates, and the replay reruns because the log changed
    p.write_text(p.read_text().replace("seed = 3", "seed = 4"))
    r3 = run_batch(load_pipeline(p), workers=1)
    assert not r3.sim_results[0].cached and r3.n_cached == 0
    shutil.rmtree(tmp_path / "out")
