"""Regression comparison from its definition: tolerances, directions, nulls, lists, verdicts,
unmatched and failed runs, JUnit output and baselines — on stored results built in the test."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from quadlog.batch.regress import (
    Entry,
    Tolerance,
    compare,
    compare_value,
    load_results,
    parse_tolerances,
    update_baseline,
    write_junit,
)
from quadlog.cli.main import run
from quadlog.errors import ConfigError, UsageError

K = ("log1", "paper", "logged")


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


def _entry(key, summary, status="ok", reason=None):
    return Entry(key, key[0], status, reason, summary)


@pytest.mark.parametrize(("direction", "base", "cand", "tol", "status"), [
    ("higher_is_better", 0.30, 0.29, 0.02, "pass"),   # worse, within abs
    ("higher_is_better", 0.30, 0.27, 0.02, "fail"),   # worse beyond abs
    ("higher_is_better", 0.30, 5.00, 0.0, "pass"),    # any improvement passes
    ("lower_is_better", 0.10, 0.11, 0.02, "pass"),
    ("lower_is_better", 0.10, 0.13, 0.02, "fail"),
    ("lower_is_better", 0.10, -9.0, 0.0, "pass"),
    ("both", 0.10, 0.07, 0.02, "fail"),               # two-sided: an improvement is a change
    ("both", 0.10, 0.115, 0.02, "pass"),
])
def test_directions_with_absolute_tolerance(direction, base, cand, tol, status):
    c = compare_value(K, "m", base, cand, Tolerance("m", direction, abs=tol))
    assert c.status == status
    assert c.delta == pytest.approx(cand - base)


def test_relative_tolerance_scales_with_the_baseline_and_the_larger_wins():
    t = Tolerance("m", "lower_is_better", abs=0.01, rel=0.10)
    assert compare_value(K, "m", 2.0, 2.19, t).status == "pass"   # allowed = 0.2
    assert compare_value(K, "m", 2.0, 2.21, t).status == "fail"
    assert compare_value(K, "m", 0.01, 0.019, t).status == "pass"  # allowed = abs 0.01
    assert compare_value(K, "m", -2.0, -1.81, t).status == "pass"  # |baseline| for negatives
    assert t.allowed(2.0) == pytest.approx(0.2) and t.allowed(0.0) == pytest.approx(0.01)


@given(base=st.floats(-1e6, 1e6), d=st.floats(0.0, 1e6), tol=st.floats(0.0, 1e3))
def test_one_sided_rule_property(base, d, tol):
    """An improvement never fails; a worsening fails exactly when it exceeds the allowance."""
    hib = Tolerance("m", "higher_is_better", abs=tol)
    assert compare_value(K, "m", base, base + d, hib).status == "pass"
    worse = compare_value(K, "m", base, base - d, hib)
    assert worse.status == ("fail" if (base - (base - d)) > tol else "pass")


def test_nulls_strings_and_lists():
    t = Tolerance("m", "lower_is_better", abs=0.0)
    assert compare_value(K, "m", None, None, t).status == "n/a"
    assert compare_value(K, "m", None, 1.0, t).status == "pass"
    lost = compare_value(K, "m", 1.0, None, t)
    assert lost.status == "fail" and "null in the candidate" in lost.detail
    assert compare_value(K, "m", "OSQP_SOLVED", "OSQP_SOLVED", t).status == "pass"
    assert compare_value(K, "m", "a", "b", t).status == "fail"
    assert compare_value(K, "m", True, False, t).status == "fail"
    b = {"commands": {"torque": {"rmse_Nm": [0.1, 0.2, 0.3]}}}
    c = {"commands": {"torque": {"rmse_Nm": [0.1, 0.5, 0.3]}}}
    tol = parse_tolerances({"metrics": {"commands.torque.rmse_Nm": {
        "direction": "lower_is_better", "abs": 0.01}}})
    comp = compare({K: _entry(K, b)}, {K: _entry(K, c)}, tol)
    assert [(x.metric, x.status) for x in comp.checks] == [
        ("commands.torque.rmse_Nm[0]", "pass"), ("commands.torque.rmse_Nm[1]", "fail"),
        ("commands.torque.rmse_Nm[2]", "pass")]


def test_parse_tolerances_rejects_bad_files():
    with pytest.raises(ConfigError, match="direction"):
        parse_tolerances({"metrics": {"x": {"direction": "up"}}}, "t.toml")
    with pytest.raises(ConfigError, match="abs"):
        parse_tolerances({"metrics": {"x": {"abs": -1}}}, "t.toml")
    with pytest.raises(ConfigError, match="unknown key 'tol'"):
        parse_tolerances({"metrics": {"x": {"tol": 1}}}, "t.toml")
    with pytest.raises(ConfigError, match="checks nothing"):
        parse_tolerances({}, "t.toml")
    t = parse_tolerances({"defaults": {"direction": "lower_is_better", "rel": 0.1},
                          "metrics": {"x": {}, "y": {"direction": "both"}}})
    assert t.metrics[0] == Tolerance("x", "lower_is_better", None, 0.1)
    assert t.metrics[1].direction == "both" and t.metrics[1].rel == 0.1


def test_failed_missing_and_new_runs_and_verdicts():
    tol = parse_tolerances({"metrics": {"a": {"direction": "lower_is_better"}},
                            "verdicts": {"no_new_failures": True, "names": ["safety"]}})
    good = {"a": 1.0, "verdicts": {"safety": {"status": "pass"}}}
    k2, k3, k4 = ("log2", "paper", "logged"), ("log3", "paper", "logged"), \
        ("log4", "paper", "logged")
    base = {K: _entry(K, good), k2: _entry(k2, good), k3: _entry(k3, good)}
    cand = {K: _entry(K, {"a": 1.0, "verdicts": {"safety": {"status": "fail"}}}),
            k2: _entry(k2, None, "failed", "x.mcap: truncated"),
            k4: _entry(k4, good)}
    comp = compare(base, cand, tol)
    fails = {(c.key[0], c.metric): c.detail for c in comp.failures}
    assert fails[("log1", "verdicts.safety")] == "pass -> fail"
    assert "candidate run failed: x.mcap: truncated" in fails[("log2", "a")]
    assert "missing from the candidate" in fails[("log3", "a")]
    assert ("log1", "a") not in fails
    # a candidate run no baseline row checks fails the gate (it used to pass as "not checked")
    assert "unmatched" in fails[("log4", "run")]
    comp = compare(base, cand, tol, allow_unmatched=True)
    fails = {(c.key[0], c.metric): c.detail for c in comp.failures}
    assert ("log4", "run") not in fails and ("log3", "a") not in fails
    assert any("log4" in n and "not in the baseline" in n for n in comp.notes)


def test_baseline_variant_matches_every_candidate_variant_on_the_same_log():
    tol = parse_tolerances({"metrics": {"a": {"direction": "lower_is_better", "abs": 0.0}}})
    base = {("l", "paper", "logged"): _entry(("l", "paper", "logged"), {"a": 1.0})}
    cand = {("l", "paper", "logged"): _entry(("l", "paper", "logged"), {"a": 1.0}),
            ("l", "kp_up", "logged"): _entry(("l", "kp_up", "logged"), {"a": 2.0})}
    comp = compare(base, cand, tol, baseline_variant="paper")
    assert {(c.key[1], c.status) for c in comp.checks} == {("paper", "pass"), ("kp_up", "fail")}
    with pytest.raises(UsageError):
        compare(base, cand, tol, baseline_variant="nope")


def test_junit_has_one_testcase_per_log_and_metric(tmp_path):
    tol = parse_tolerances({"metrics": {"a": {"direction": "lower_is_better"},
                                        "b": {"direction": "both"},
                                        "c": {"direction": "both"}}})
    k2 = ("log.2", "paper", "logged")
    s1, s2 = {"a": 1.0, "b": 2.0, "c": None}, {"a": 1.5, "b": 2.0, "c": None}
    comp = compare({K: _entry(K, s1), k2: _entry(k2, s1)}, {K: _entry(K, s1), k2: _entry(k2, s2)},
                   tol)
    root = ET.parse(write_junit(comp, tmp_path / "j.xml")).getroot()
    cases = root.findall(".//testcase")
    assert len(cases) == 6
    assert root.find("testsuite").get("failures") == "1"
    failed = [c for c in cases if c.find("failure") is not None]
    assert [(c.get("classname"), c.get("name")) for c in failed] == [("log_2.paper.logged", "a")]
    assert "baseline 1, candidate 1.5" in failed[0].find("failure").get("message")
    assert len([c for c in cases if c.find("skipped") is not None]) == 2


# --- on stored results folders, through the CLI -----------------------------------------------


def _results(d: Path, summaries: dict[str, dict], variant="paper", failed=()) -> Path:
    """A batch output folder as run_batch writes it (index.json + runs/.../summary.json)."""
    rows = []
    for lid, s in summaries.items():
        rel = f"runs/{lid}/{variant}/logged/summary.json"
        ok = lid not in failed
        if ok:
            (d / rel).parent.mkdir(parents=True, exist_ok=True)
            (d / rel).write_text(json.dumps(s))
        rows.append({"log": f"logs/{lid}.mcap", "log_id": lid, "variant": variant,
                     "state_source": "logged", "status": "ok" if ok else "failed",
                     "reason": None if ok else "damaged", "summary": rel if ok else None})
    (d / "index.json").write_text(json.dumps({"schema": "quadlog.batch-index/1", "title": "t",
                                              "columns": [], "rows": rows}))
    return d


def test_cli_regress_on_stored_results(tmp_path, capsys):
    tol = tmp_path / "tol.toml"
    tol.write_text('[metrics."commands.thrust.rmse_N"]\ndirection = "lower_is_better"\n'
                   'abs = 1e-6\n[metrics."safety.min_clearance_m"]\n'
                   'direction = "higher_is_better"\nabs = 0.01\n')
    s = {"commands": {"thrust": {"rmse_N": 0.0}}, "safety": {"min_clearance_m": 0.3}}
    worse = {"commands": {"thrust": {"rmse_N": 0.0}}, "safety": {"min_clearance_m": 0.2}}
    base = _results(tmp_path / "base", {"a": s, "b": s})
    same = _results(tmp_path / "same", {"a": s, "b": s})
    bad = _results(tmp_path / "bad", {"a": s, "b": worse})
    assert run(["regress", str(base), str(same), "-t", str(tol)]) == 0
    junit = tmp_path / "j.xml"
    capsys.readouterr()
    assert run(["regress", str(base), str(bad), "-t", str(tol), "--junit", str(junit)]) == 1
    out = capsys.readouterr()
    assert "safety.min_clearance_m" in out.out and "safety.min_clearance_m on b" in out.err
    assert len(ET.parse(junit).getroot().findall(".//testcase")) == 4
    # -j: the failing checks as JSON on stdout (the one-line reason still on stderr)
    assert run(["regress", str(base), str(bad), "-t", str(tol), "-j"]) == 1
    out = capsys.readouterr()
    d = json.loads(out.out)
    assert d["passed"] is False
    assert [c["metric"] for c in d["checks"] if c["status"] == "fail"] == [
        "safety.min_clearance_m"]
    # bad input: exit 2
    assert run(["regress", str(base), str(tmp_path / "nope"), "-t", str(tol)]) == 2
    assert run(["regress", str(base), str(same)]) == 0  # the documented default tolerances
    (tmp_path / "bad_tol.toml").write_text('[metrics."x"]\ndirection = "up"\n')
    assert run(["regress", str(base), str(same), "-t", str(tmp_path / "bad_tol.toml")]) == 2


def test_baseline_update_copies_summaries_and_is_explicit(tmp_path):
    s = {"commands": {"thrust": {"rmse_N": 0.5}}, "config_hash": "abc"}
    res = _results(tmp_path / "res", {"a": s, "b": s})
    bl = tmp_path / "bl"
    assert run(["baseline", "update", str(res), str(bl)]) == 0
    man = json.loads((bl / "manifest.json").read_text())
    assert man["schema"] == "quadlog.baseline/1" and len(man["entries"]) == 2
    loaded = load_results(bl)
    assert loaded[("a.mcap", "paper", "logged")].summary == s
    # rewriting an existing baseline is allowed; a foreign non-empty folder is refused
    assert run(["baseline", "update", str(res), str(bl)]) == 0
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "x.txt").write_text("mine")
    assert run(["baseline", "update", str(res), str(foreign)]) == 2
    # failed runs make it an error unless asked
    part = _results(tmp_path / "part", {"a": s, "b": s}, failed=("b",))
    assert run(["baseline", "update", str(part), str(tmp_path / "bl2")]) == 2
    with pytest.raises(UsageError, match="no result"):
        update_baseline(part, tmp_path / "bl3")
    update_baseline(part, tmp_path / "bl3", allow_failed=True)
    assert set(load_results(tmp_path / "bl3")) == {("a.mcap", "paper", "logged")}


def test_relative_change_is_not_shown_for_a_zero_baseline():
    t = Tolerance("m", "lower_is_better", abs=1e-6)
    assert compare_value(K, "m", 0.2, 0.3, t).rel_delta == pytest.approx(0.5)
    assert compare_value(K, "m", -0.2, -0.3, t).rel_delta == pytest.approx(-0.5)
    assert compare_value(K, "m", 4e-16, 41.5, t).rel_delta is None  # replay noise floor
    assert compare_value(K, "m", 0.0, 1.0, t).rel_delta is None
