"""Counts that match the verdicts: batch, regress and whatif summary lines count verdicts;
``auto`` picks the estimator the flight ran; regress on one non-what-if batch is a usage error;
regress compares two replay folders.

Findings: ``quadlog batch pipelines/paper.toml`` printed "14 ok, 0 failed" while all 14 runs
were overall FAIL; the default replay of a fresh sim_b_flyable failed commands_match because
``auto`` picked vision when frames existed although the flight ran the noisy_truth estimator;
``regress reports/paper`` (one batch, no what-if) reported 14 regressions instead of a usage
error; two replay folders were refused by regress.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadlog.cli.main import run
from quadlog.metrics.verdicts import count_line


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """1 s of a landing flown on noisy_truth with camera frames; 2 s of a CBF-off landing that
    enters gamma (safety fails)."""
    from quadlog.sim import get_scenario, simulate_to_log

    d = tmp_path_factory.mktemp("counts")
    frames = d / "frames.mcap"
    simulate_to_log(get_scenario("landing").replace(duration_s=1.0), frames, fmt="mcap",
                    images="jpeg", estimator="noisy_truth")
    off = d / "off.mcap"
    sc = get_scenario("landing").replace(duration_s=2.0).with_overrides(
        {"config": {"controller": {"cbf": False, "s_d": [0.0, 0.0, -0.3]}}})
    simulate_to_log(sc, off, fmt="mcap", images="none", estimator="noisy_truth")
    return frames, off


def test_count_line_counts_verdicts():
    runs = [{"overall": "fail", "plausibility": "fail", "safety": "pass"}] * 14
    assert count_line(runs) == "14 runs: 0 pass, 14 fail (plausibility 14), 0 errors"
    mixed = [{"overall": "pass", "observer_bound": "pass-assumed"}, None,
             {"overall": "partial"}, {"safety": "fail", "commands_match": "pass"}]
    assert count_line(mixed) == ("4 runs: 1 pass (1 on assumed constants), 1 fail (safety 1), "
                                 "1 partial, 1 error")


def test_auto_picks_the_estimator_the_flight_ran(logs, tmp_path):
    from quadlog.replay.inputs import choose_source

    frames, _off = logs
    roles = {"imu": "/imu", "image": "/cam", "relative_state": "/rs"}
    assert choose_source("auto", roles, "x") == "vision"
    assert choose_source("auto", roles, "x", flown="noisy_truth") == "logged"
    assert choose_source("auto", roles, "x", flown="vision") == "vision"
    out = tmp_path / "r"
    assert run(["replay", str(frames), "-o", str(out), "-q", "--no-report",
                "--no-overlay"]) == 0
    d = json.loads((out / "summary.json").read_text())
    assert d["state_source"] == "logged"
    assert d["verdicts"]["commands_match"]["status"] == "pass"


def test_batch_counts_a_fail_in_its_summary_line(logs, tmp_path, capsys):
    _frames, off = logs
    capsys.readouterr()
    assert run(["batch", str(off), "-s", "logged", "-o", str(tmp_path / "b"), "-w", "1",
                "-q"]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("batch:"))
    assert "1 runs: 0 pass, 1 fail (" in line and "safety 1" in line and "0 errors" in line
    # one batch of replays, no what-if: nothing to compare with, a usage error
    capsys.readouterr()
    assert run(["regress", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "no what-if runs" in err and err.count("\n") == 1


def test_regress_compares_two_replay_folders(logs, tmp_path, capsys):
    _frames, off = logs
    a, b = tmp_path / "a", tmp_path / "b"
    for o in (a, b):
        assert run(["replay", str(off), "-s", "logged", "-o", str(o), "-q", "--no-report",
                    "--no-overlay"]) == 0
    capsys.readouterr()
    assert run(["regress", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "regress: pass" in out and "0 regressions; candidate 1 runs: 0 pass, 1 fail" in out


def test_the_paper_pipeline_declares_its_expected_outcomes(repo_root):
    """Every run of pipelines/paper.toml fails plausibility (Table I's gains against four 8 N
    motors), Sim A fails safety, the experiments observer_bound: declared, so that the batch
    reads "as expected" rather than as a wall of red."""
    from quadlog.batch.index import outcome
    from quadlog.batch.pipeline import load_pipeline

    p = load_pipeline(repo_root / "pipelines" / "paper.toml")
    assert len(p.expect) == 7
    assert all(e.get("plausibility") == "fail" for e in p.expect.values())
    sim_a = next(e for k, e in p.expect.items() if k.endswith("sim_a.mcap"))
    assert sim_a["safety"] == "fail"
    row = {"status": "ok", "safety": "fail", "plausibility": "fail",
           "observer_bound": "pass-assumed"}
    assert outcome(row, sim_a) == "as expected"


def test_a_symlink_planted_at_a_run_folder_is_removed_not_followed(logs, tmp_path):
    """batch used to replace the files in the target of a link planted at a run folder."""
    from quadlog.batch import adhoc_pipeline, plan_tasks
    from quadlog.batch.executor import run_replay_task

    _frames, off = logs
    (task,) = plan_tasks(adhoc_pipeline([off], out_dir=tmp_path / "b",
                                        state_sources=["logged"]))
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "summary.json").write_text("mine")
    run_dir = tmp_path / "b" / "runs"
    link = Path(task.out_dir)
    link.parent.mkdir(parents=True)
    link.symlink_to(victim, target_is_directory=True)
    assert run_dir.is_dir()
    res = run_replay_task(task)
    assert res.status == "ok", res.reason
    assert (victim / "summary.json").read_text() == "mine"  # untouched
    assert not link.is_symlink() and (link / "summary.json").is_file()
