"""Pipeline files, planning, the fallback index page and the Dask executor's error paths."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadlog.batch import log_ids, plan_tasks, run_batch
from quadlog.batch.index import fallback_html, get_dotted
from quadlog.batch.pipeline import load_pipeline
from quadlog.cli.main import run
from quadlog.errors import ConfigError, UsageError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


def _p(tmp_path: Path, body: str, name: str = "p.toml") -> Path:
    p = tmp_path / name
    p.write_text(body)
    return p


def test_paths_are_relative_to_the_pipeline_file(tmp_path, monkeypatch):
    (tmp_path / "sub" / "logs").mkdir(parents=True)
    for n in ("b.mcap", "a.mcap"):
        (tmp_path / "sub" / "logs" / n).write_bytes(b"x")
    (tmp_path / "sub" / "logs" / "notes.json").write_text("{}")
    (tmp_path / "sub" / "base.toml").write_text("[controller]\nkp = 2.5\n")
    p = _p(tmp_path / "sub", 'logs = ["logs/*"]\nconfig = "base.toml"\n'
                             '[variants.a]\n[variants.b]\ncontroller = { kv = 6.0 }\n')
    monkeypatch.chdir(tmp_path)  # somewhere else: paths must not depend on the cwd
    pipe = load_pipeline(p)
    assert [x.name for x in pipe.resolve_logs()] == ["a.mcap", "b.mcap"]  # sorted, json skipped
    assert pipe.out_dir == tmp_path / "reports" / "p"  # default, like replay's: under the cwd
    va, vb = pipe.variants
    assert va.config.controller.kp == 2.5 and va.config.controller.kv == 5.0
    assert vb.config.controller.kp == 2.5 and vb.config.controller.kv == 6.0
    tasks = plan_tasks(pipe)
    assert [t.task_id for t in tasks] == ["a.mcap/a/auto", "a.mcap/b/auto", "b.mcap/a/auto",
                                        "b.mcap/b/auto"]


@pytest.mark.parametrize(("body", "match"), [
    ('logs = ["x"]\nlgos = 1\n', "unknown key 'lgos'"),
    ('logs = ["x"]\n[variants.v]\ncontroller = { kpp = 1.0 }\n', r"controller\.kpp"),
    ('logs = ["x"]\n[variants.v]\ncontroller = { kp = -1.0 }\n', "out of range"),
    ('logs = ["x"]\nstate_sources = ["camera"]\n', "state_sources"),
    ("title = 'nothing'\n", "names no logs"),
    ('logs = ["x"]\n[executor]\nworkers = -1\n', "executor.workers"),
    ('logs = ["x"]\n[outputs]\nkeep = ["video.mp4"]\n', "outputs.keep"),
    ('logs = ["x"]\nconfig = "nope.toml"\n', "does not exist"),
    ('[simulate]\nscenarios = ["a"]\nformat = "avi"\n', "simulate.format"),
    ('logs = ["x"]\n[regress]\nbaseline_variant = "zz"\n', "not a variant"),
    ('logs = ["x"\n', "not valid TOML"),
])
def test_bad_pipelines_are_one_line_config_errors(tmp_path, body, match):
    with pytest.raises(ConfigError, match=match) as ei:
        load_pipeline(_p(tmp_path, body))
    assert "p.toml" in str(ei.value) and "\n" not in str(ei.value)


def test_bad_pipeline_exits_2_through_the_cli(tmp_path, capsys):
    p = _p(tmp_path, 'logs = ["x"]\n[variants.v]\ncontroller = { kpp = 1.0 }\n')
    assert run(["batch", str(p)]) == 2
    err = capsys.readouterr().err
    assert "controller.kpp" in err and "Traceback" not in err
    # a pattern that matches nothing is a failed row, "not found" (it never vanishes)
    assert run(["batch", str(tmp_path / "none_*.mcap"), "--out", str(tmp_path / "o")]) == 2
    assert "not found" in capsys.readouterr().err


def test_variant_subset_and_unknown_variant(tmp_path):
    (tmp_path / "a.mcap").write_bytes(b"x")
    pipe = load_pipeline(_p(tmp_path, 'logs = ["a.mcap"]\n[variants.v1]\n[variants.v2]\n'))
    assert [t.task_id for t in plan_tasks(pipe, variants=["v2"])] == ["a.mcap/v2/auto"]
    with pytest.raises(UsageError, match="no variant 'v3'"):
        plan_tasks(pipe, variants=["v3"])


def test_log_ids_are_unique_folder_names():
    # the rule itself: test_batch_ids.py
    assert log_ids([Path("d/a.mcap"), Path("d/b.bag")]) == ["a.mcap", "b.bag"]
    ids = log_ids([Path("x/day1/run.mcap"), Path("x/day2/run.mcap")])
    assert len(set(ids)) == 2 and all(i.startswith("run.mcap-") for i in ids)
    assert log_ids([Path("d/rosbag2_folder")]) == ["rosbag2_folder"]


def test_get_dotted():
    d = {"a": {"b": [1, 2, {"c": 3}]}, "x": None}
    assert get_dotted(d, "a.b[1]") == 2 and get_dotted(d, "a.b[2].c") == 3
    assert get_dotted(d, "a.b[5]") is None and get_dotted(d, "a.z") is None
    assert get_dotted(d, "x.y") is None and get_dotted(d, "a.b") == [1, 2, {"c": 3}]


def test_fallback_index_page_is_self_contained_and_sortable():
    rows = [{"log": "a<b>.mcap", "status": "ok", "overall": "pass", "m": 1.5,
             "report": "runs/a/report.html", "reason": None},
            {"log": "c.mcap", "status": "failed", "overall": "error", "m": None,
             "report": None, "reason": "c.mcap: damaged"}]
    html = fallback_html(rows, ["log", "status", "overall", "m", "reason", "report"], "T & t")
    assert "a&lt;b&gt;.mcap" in html and "T &amp; t" in html  # escaped
    assert 'href="runs/a/report.html"' in html and "c.mcap: damaged" in html
    assert "addEventListener('click'" in html  # sortable by clicking headers
    assert "http://" not in html and "https://" not in html  # works offline
    assert html.count("<tr>") == 3


def test_dask_missing_scheduler_is_bad_input(tmp_path, monkeypatch, capsys):
    pytest.importorskip("dask.distributed")
    import quadlog.executor as ex

    monkeypatch.setattr(ex, "DASK_CONNECT_TIMEOUT_S", 1.0)
    (tmp_path / "a.mcap").write_bytes(b"x")
    code = run(["batch", str(tmp_path / "a.mcap"), "--out", str(tmp_path / "o"),
                "--scheduler", "tcp://127.0.0.1:9", "--quiet"])
    assert code == 2
    assert "cannot connect to the Dask scheduler tcp://127.0.0.1:9" in capsys.readouterr().err


def test_dask_path_with_an_injected_task(tmp_path):
    """The Dask executor runs the same task function; failures are rows, like local ones."""
    distributed = pytest.importorskip("dask.distributed")
    from test_batch_executor import TASK

    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "a.mcap").write_bytes(b"a" * 10)
    (tmp_path / "logs" / "b.mcap").write_bytes(b"DAMAGED")
    pipe = load_pipeline(_p(tmp_path, 'logs = ["logs/*.mcap"]\n[outputs]\ndir = "o1"\n'))
    local = run_batch(pipe, workers=2, task_fn=TASK)
    with distributed.LocalCluster(n_workers=2, processes=False, host="127.0.0.1",
                                  protocol="tcp", dashboard_address=None) as cluster:
        dask = run_batch(pipe, scheduler=cluster.scheduler_address, task_fn=TASK,
                         out_dir=tmp_path / "o2", force=True)
    assert [r.status for r in dask.results] == ["ok", "failed"]
    assert (tmp_path / "o1" / "index.json").read_bytes() == \
        (tmp_path / "o2" / "index.json").read_bytes()
    assert json.loads((tmp_path / "o2" / "index.json").read_text())["n_failed"] == 1
    assert local.rows == dask.rows


def test_shipped_pipelines_parse():
    for name in ("paper.toml", "gain_change.toml", "refactor.toml"):
        p = ROOT / "pipelines" / name
        if p.exists():
            pipe = load_pipeline(p)
            assert pipe.simulate is not None and pipe.simulate.scenarios


def test_scenario_digest_follows_extends(tmp_path):
    """Editing the scenario a simulated log extends must re-simulate it: the chain is hashed."""
    from quadlog.batch import _scenario_chain

    (tmp_path / "base.toml").write_text('name = "base"\n')
    (tmp_path / "mid.toml").write_text('extends = "base"\n')
    (tmp_path / "leaf.toml").write_text('extends = "mid"\n')
    chain = _scenario_chain(tmp_path / "leaf.toml")
    assert [p.name for p in chain] == ["leaf.toml", "mid.toml", "base.toml"]
    (tmp_path / "a.toml").write_text('extends = "b"\n')
    (tmp_path / "b.toml").write_text('extends = "a"\n')
    assert [p.name for p in _scenario_chain(tmp_path / "a.toml")] == ["a.toml", "b.toml"]


def test_expected_outcomes_beside_plain_entries(tmp_path):
    """A log or scenario entry may be {name, expect}: plain strings still work, the
    expectation follows the log (globs too), and bad ones are one-line config errors."""
    from quadlog.errors import ConfigError

    pipe = load_pipeline(_p(tmp_path, (
        'logs = ["a.mcap", {name = "gust/*.mcap", expect = {safety = "fail"}}]\n'
        '[simulate]\nscenarios = [{name = "sim_a", expect = {safety = "fail", '
        'overall = "fail"}}, "sim_b"]\nout = "logs"\n')))
    assert pipe.log_patterns == ("a.mcap", "gust/*.mcap")
    assert pipe.simulate.scenarios == ("sim_a", "sim_b")
    assert pipe.expect_for(pipe.simulate.log_path("sim_a")) == {"safety": "fail",
                                                                "overall": "fail"}
    assert pipe.expect_for(pipe.simulate.log_path("sim_b")) == {}
    assert pipe.expect_for(tmp_path / "gust" / "x.mcap") == {"safety": "fail"}
    assert pipe.expect_for(tmp_path / "a.mcap") == {}
    for body, match in (
            ('logs = [{name = "a", expect = {safty = "fail"}}]', "not a verdict"),
            ('logs = [{name = "a", expect = {safety = "bad"}}]', "not an outcome"),
            ('logs = [{expect = {safety = "fail"}}]', "needs name"),
            ('logs = [{name = "a", expected = {}}]', "expected"),
            ('logs = [3]', "string or a")):
        with pytest.raises(ConfigError, match=match):
            load_pipeline(_p(tmp_path, body))
