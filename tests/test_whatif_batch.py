"""Batch and regression of what-if runs: a ``mode = "whatif"`` variant is one closed-loop
what-if per log (keyed <log>/<variant>/whatif), and `quadlog regress` gates each candidate
against the baseline re-flight of the same log in the same run. The layering is one-way."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from quadlog.cli.main import run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("whatif_batch")
    (d / "logs").mkdir()
    assert run(["simulate", "sim_b", "--out", str(d / "logs" / "flight.mcap"), "--duration",
                "3", "--seed", "5", "--images", "none", "--estimator", "noisy_truth",
                "--quiet"]) == 0
    (d / "tol.toml").write_text('[metrics."tracking.position_rmse_m"]\n'
                                'direction = "lower_is_better"\nabs = 0.001\n'
                                '[metrics."safety.min_clearance_true_m"]\n'
                                'direction = "higher_is_better"\nabs = 0.01\n'
                                '[verdicts]\nno_new_failures = true\n')
    (d / "wi.toml").write_text('''
logs = ["logs/*.mcap"]
[outputs]
dir = "out"
keep = ["summary.json", "report.html"]
columns = ["fidelity.position_rmse_m"]
[regress]
tolerances = "tol.toml"
[variants.kp_up]
mode = "whatif"
controller = { kp = 4.5 }
[variants.kp_soft]
mode = "whatif"
estimator = "ideal"
controller = { kp = 2.0 }
''')
    assert run(["batch", str(d / "wi.toml"), "--quiet", "--workers", "2"]) == 0
    return d


def test_whatif_variants_are_rows_keyed_with_the_mode(work):
    doc = json.loads((work / "out" / "index.json").read_text())
    rows = {(r["variant"], r["state_source"]): r for r in doc["rows"]}
    assert set(rows) == {("kp_up", "whatif"), ("kp_soft", "whatif")}
    r = rows[("kp_up", "whatif")]
    assert r["status"] == "ok" and r["summary"] == "runs/flight.mcap/kp_up/whatif/whatif.json"
    assert r["report"] == "runs/flight.mcap/kp_up/whatif/report.html"
    assert r["tracking.position_rmse_m"] is not None
    assert r["fidelity.position_rmse_m"] < 0.01
    run_dir = work / "out" / "runs" / "flight.mcap" / "kp_up" / "whatif"
    wi = json.loads((run_dir / "whatif.json").read_text())
    assert wi["candidates"][0]["name"] == "kp_up"
    assert wi["candidates"][0]["changed_keys"] == ["controller.kp"]
    assert wi["baseline"]["config_hash"] != wi["candidates"][0]["config_hash"]
    assert not (run_dir / "traces").exists()  # not kept
    soft = json.loads((work / "out" / "runs" / "flight.mcap" / "kp_soft" / "whatif" /
                       "whatif.json").read_text())
    assert soft["estimator"] == "ideal"


def test_rerun_is_cached(work):
    from quadlog.batch import load_pipeline, run_batch

    res = run_batch(load_pipeline(work / "wi.toml"), workers=1)
    assert res.n_cached == 2 and res.n_failed == 0


def test_regress_gates_each_candidate_against_its_own_baseline_reflight(work, capsys):
    capsys.readouterr()
    code = run(["regress", str(work / "wi.toml"), "--junit", str(work / "r.xml"), "--quiet"])
    out = capsys.readouterr()
    assert code == 1, out.out + out.err  # no --baseline needed for what-if variants
    assert "kp_soft" in out.err and "tracking.position_rmse_m" in out.err
    from quadlog.batch.regress import compare, load_results, load_tolerances

    comp = compare({}, load_results(work / "out"), load_tolerances(work / "tol.toml"))
    by = {(c.key[1], c.metric): c for c in comp.checks}
    soft = by[("kp_soft", "tracking.position_rmse_m")]
    up = by[("kp_up", "tracking.position_rmse_m")]
    assert soft.status == "fail" and soft.candidate > soft.baseline
    assert up.status == "pass" and up.candidate < up.baseline
    # the baseline of each check is that run's own baseline re-flight
    wi = json.loads((work / "out" / "runs" / "flight.mcap" / "kp_up" / "whatif" /
                     "whatif.json").read_text())
    assert up.baseline == wi["baseline"]["tracking"]["position_rmse_m"]
    # one results folder works too
    assert run(["regress", str(work / "out"), "-t", str(work / "tol.toml"), "--quiet"]) == 1


def test_a_diverged_candidate_fails_the_gate():
    from quadlog.batch.regress import Entry, compare, parse_tolerances

    ok = {"status": "pass", "detail": ""}
    base = {"status": "ok", "safety": {"min_clearance_true_m": 0.1},
            "verdicts": {"safety": ok, "overall": ok}}
    cand = {"status": "diverged", "diverged_t_s": 1.2, "safety": {"min_clearance_true_m": 0.1},
            "verdicts": {"safety": {"status": "diverged", "detail": "diverged at t = 1.20 s"},
                         "overall": {"status": "fail", "detail": ""}}}
    doc = {"schema": "quadlog.whatif/1", "baseline": base, "candidates": [cand]}
    e = Entry(("l", "v", "whatif"), "l", "ok", None, doc)
    tol = parse_tolerances({"metrics": {"safety.min_clearance_true_m": {
        "direction": "higher_is_better", "abs": 0.01}}, "verdicts": {"no_new_failures": True}})
    comp = compare({}, {e.key: e}, tol)
    failed = {c.metric for c in comp.failures}
    assert failed == {"status", "verdicts.safety", "verdicts.overall"}


def test_shipped_gain_change_pipeline_is_closed_loop():
    from quadlog.batch import load_pipeline
    from quadlog.batch.regress import load_tolerances

    pipe = load_pipeline(ROOT / "pipelines" / "gain_change.toml")
    assert [(v.name, v.mode) for v in pipe.variants] == [("kp_up", "whatif"),
                                                         ("kp_soft", "whatif")]
    assert pipe.variants[0].overrides == {"controller": {"kp": 4.5}}
    tol = load_tolerances(pipe.tolerances)
    names = {t.metric for t in tol.metrics}
    assert {"safety.min_clearance_true_m", "tracking.settling_time_s"} <= names
    st = next(t for t in tol.metrics if t.metric == "tracking.settling_time_s")
    assert st.rel == 0.10 and st.direction == "lower_is_better"


def test_bad_mode_or_estimator_is_a_config_error(tmp_path):
    from quadlog.batch import load_pipeline
    from quadlog.errors import ConfigError

    for body, key in (('[variants.a]\nmode = "closed"\n', "variants.a.mode"),
                      ('[variants.a]\nmode = "whatif"\nestimator = "x"\n',
                       "variants.a.estimator"),
                      ('[variants.a]\nestimator = "ideal"\n', "variants.a.estimator")):
        p = tmp_path / "p.toml"
        p.write_text('logs = ["x.mcap"]\n' + body)
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load_pipeline(p)


def test_whatif_never_imports_batch():
    """One-way layering: batch may import whatif (and the shared executor), never the
    reverse; the executor imports neither."""
    def imports(path: Path) -> set[str]:
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        return out

    for f in sorted((ROOT / "quadlog" / "whatif").glob("*.py")):
        assert not any(m.startswith("quadlog.batch") for m in imports(f)), f
    ex = imports(ROOT / "quadlog" / "executor.py")
    assert not any(m.startswith(("quadlog.batch", "quadlog.whatif")) for m in ex)


def test_check_verifies_the_whatif_folders_inside_a_batch(work, tmp_path, capsys):
    """quadlog check applied the replay's rule to a what-if variant's folder (no
    summary.json: incomplete), so it called every such batch incomplete and never verified
    the what-if files' hashes."""
    import shutil

    out = tmp_path / "out"
    shutil.copytree(work / "out", out)
    capsys.readouterr()
    assert run(["check", str(out)]) == 0, capsys.readouterr().out
    rep = out / "runs" / "flight.mcap" / "kp_up" / "whatif" / "report.html"
    data = bytearray(rep.read_bytes())
    data[-20] ^= 1  # the same size, another sha256
    rep.write_bytes(bytes(data))
    capsys.readouterr()
    assert run(["check", str(out)]) == 1
    text = capsys.readouterr().out
    assert "kp_up" in text and "report.html" in text


def test_a_whatif_variant_that_could_not_write_is_partial_and_never_cached(
        work, tmp_path, monkeypatch):
    """A what-if variant ignored its write errors: its row said ok and the cache then kept the
    broken run ("1 up to date")."""
    import errno

    from quadlog.batch.executor import WhatifTask, run_whatif_task
    from quadlog.config import load_config

    def full(path, res):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("quadlog.whatif.outputs.write_report", full)
    task = WhatifTask(task_id="flight.mcap/kp_up/whatif",
                      log_path=str(work / "logs" / "flight.mcap"),
                      config=load_config().with_overrides({"controller": {"kp": 4.5}}),
                      out_dir=str(tmp_path / "w"), estimator="ideal",
                      keep=("summary.json", "report.html"))
    res = run_whatif_task(task)
    assert res.status == "partial" and "No space left" in str(res.reason)
    again = run_whatif_task(task)
    assert not again.cached and again.status == "partial"
    monkeypatch.undo()
    ok = run_whatif_task(task)
    assert ok.status == "ok" and not ok.cached
    assert run_whatif_task(task).cached
