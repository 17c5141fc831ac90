"""regress: documented default tolerances, diverged/partial verdicts and unmatched rows fail.

Findings: ``quadlog regress R R`` without ``-t`` exited 2 ("no tolerances") although the README
shows ``-t`` as optional; a verdict that passed in the baseline and became "diverged" or
"n/a (partial)" counted as a pass; candidates without a matching baseline row were "not
checked" and the run exited 0.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from quadlog.batch.regress import Entry, compare, default_tolerances, parse_tolerances

K = ("log1", "paper", "logged")


def _entry(key, summary):
    return Entry(key, key[0], "ok", None, summary)


def _summ(th=1e-16, tq=1e-14, clear=0.02, status="pass"):
    return {"state_source": "logged",
            "commands": {"thrust": {"rmse_N": th, "rms_N": 15.0},
                         "torque": {"norm_rmse_Nm": tq, "rms_norm_Nm": 36.0}},
            "safety": {"min_clearance_m": clear, "min_clearance_true_m": clear,
                       "time_below_gamma_s": 0.0},
            "tracking": {"position_rmse_m": 0.3, "steady_position_rmse_m": 0.01,
                         "settling_time_s": 1.4},
            "verdicts": {"commands_match": {"status": status}, "overall": {"status": "pass"}}}


def test_default_tolerances_pass_a_rerun_and_catch_a_command_change():
    tol = default_tolerances()
    assert tol.no_new_failures
    same = compare({K: _entry(K, _summ())}, {K: _entry(K, _summ(th=2e-16))}, tol)
    assert same.passed
    # 1e-6 of the thrust's RMS (15 N) is 1.5e-5 N: a 1e-4 N thrust error is a regression
    worse = compare({K: _entry(K, _summ())}, {K: _entry(K, _summ(th=1e-4))}, tol)
    assert [c.metric for c in worse.failures] == ["commands.thrust.rmse_N"]
    assert worse.failures[0].allowed == pytest.approx(1.5e-5)
    tq = compare({K: _entry(K, _summ())}, {K: _entry(K, _summ(tq=1e-3))}, tol)
    assert [c.metric for c in tq.failures] == ["commands.torque.norm_rmse_Nm"]
    # the command gate is for logged replays only
    kv = ("log1", "paper", "vision")
    sv = {**_summ(th=1.0), "state_source": "vision"}
    assert compare({kv: _entry(kv, {**_summ(), "state_source": "vision"})},
                   {kv: _entry(kv, sv)}, tol).passed
    safety = compare({K: _entry(K, _summ())}, {K: _entry(K, _summ(clear=0.01))}, tol)
    assert {c.metric for c in safety.failures} == {"safety.min_clearance_m",
                                                   "safety.min_clearance_true_m"}


@pytest.mark.parametrize("status", ["diverged", "partial", "fail"])
def test_diverged_and_partial_after_a_pass_are_failures(status):
    tol = parse_tolerances({"verdicts": {"no_new_failures": True,
                                         "names": ["commands_match"]}})
    comp = compare({K: _entry(K, _summ())}, {K: _entry(K, _summ(status=status))}, tol)
    assert [c.metric for c in comp.failures] == ["verdicts.commands_match"]


def _folder(tmp_path: Path, name: str, logs: list[str]) -> Path:
    import json

    d = tmp_path / name
    rows = []
    for lg in logs:
        rel = Path("runs", lg, "paper", "logged", "summary.json")
        (d / rel).parent.mkdir(parents=True)
        (d / rel).write_text(json.dumps(_summ()))
        rows.append({"log": lg, "log_id": lg, "variant": "paper", "state_source": "logged",
                     "status": "ok", "reason": None, "summary": rel.as_posix()})
    (d / "index.json").write_text(json.dumps({"schema": "quadlog.batch-index/1", "rows": rows,
                                              "columns": []}))
    return d


def test_unmatched_rows_fail_the_two_folder_form(tmp_path, capsys):
    from quadlog.cli.main import run

    base = _folder(tmp_path, "base", ["a"])
    cand = _folder(tmp_path, "cand", ["a", "b"])
    assert run(["regress", str(base), str(cand)]) == 1
    assert "unmatched" in capsys.readouterr().out
    assert run(["regress", str(base), str(cand), "--allow-unmatched"]) == 0
    assert "unmatched" in capsys.readouterr().out
    assert run(["regress", str(cand), str(base)]) == 1  # missing from the candidate
    assert "unmatched" in capsys.readouterr().out


@pytest.mark.slow
def test_regress_of_a_batch_against_its_rerun_passes_with_defaults(tmp_path, capsys):
    from quadlog.cli.main import run

    sample = Path(__file__).resolve().parents[1] / "data_samples" / "landing_cbf_on.mcap"
    if not sample.exists():
        pytest.skip("no bundled sample")
    log = tmp_path / "landing_cbf_on.mcap"
    shutil.copy(sample, log)
    for out in ("R", "R2"):
        assert run(["batch", str(log), "-s", "logged", "--out", str(tmp_path / out), "-w",
                    "1", "--force"]) == 0
    capsys.readouterr()
    for a, b in (("R", "R"), ("R", "R2")):
        assert run(["regress", str(tmp_path / a), str(tmp_path / b)]) == 0
        assert "default tolerances" in capsys.readouterr().out
