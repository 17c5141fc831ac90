"""Batch machinery with an injected replay function: failures, crashes, cache, index layout.

The replay function is injected (the executor takes the task callable as a parameter) so that
these tests exercise what the batch itself guarantees — one failing or crashing log never stops
the others, up-to-date runs are skipped, the index is deterministic — independently of replay.
The end-to-end tests with the real replay on simulated logs are in test_batch_e2e.py.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import pytest

from quadlog.batch import load_pipeline, run_batch
from quadlog.batch.cache import STAMP_FILE, hash_log, run_key
from quadlog.batch.executor import ReplayTask, run_replay_task
from quadlog.config import Config
from quadlog.errors import LogReadError


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


def fake_replay(log_path, config=None, state_source="auto", out_dir=None, profile="auto",
                rate_hz=None, progress=False):
    """Stand-in with replay's signature: figures are functions of the log bytes and the gains,
    so a gain change changes them and identical inputs reproduce them exactly."""
    data = Path(log_path).read_bytes()
    if data.startswith(b"DAMAGED"):
        raise LogReadError("truncated chunk at byte 7", path=log_path, recovered=3)
    if data.startswith(b"CRASH"):
        os._exit(17)  # a segfault in a C extension, as far as the pool can tell
    n = len(data)
    kp = config.controller.kp
    summary = {
        "schema": "quadlog.summary/1",
        "log": {"path": str(log_path), "name": Path(log_path).name, "size_bytes": n},
        "n_steps": n,
        "state_source": state_source,
        "commands": {"present": True, "thrust": {"rmse_N": abs(kp - 3.0) * n / 1000.0,
                                                 "rel_rmse": None}},
        "safety": {"min_clearance_m": 0.3 - 0.01 * (kp - 3.0)},
        "verdicts": {"commands_match": {"status": "pass" if kp == 3.0 else "fail", "detail": ""},
                     "overall": {"status": "pass" if kp == 3.0 else "fail", "detail": ""}},
    }
    out = Path(out_dir)
    (out / "summary.json").write_text(json.dumps(summary))
    (out / "report.html").write_text("<html></html>")
    (out / "traces.parquet").write_bytes(b"x")


TASK = functools.partial(run_replay_task, replay_fn=fake_replay)


@pytest.fixture()
def logs(tmp_path: Path) -> Path:
    d = tmp_path / "logs"
    d.mkdir()
    (d / "a.mcap").write_bytes(b"a" * 1000)
    (d / "b.mcap").write_bytes(b"b" * 2000)
    (d / "bad.mcap").write_bytes(b"DAMAGED" + b"\0" * 10)
    return d


def _pipeline(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "pipe.toml"
    p.write_text(body)
    return p


def test_failures_are_rows_and_the_batch_finishes(tmp_path, logs):
    pipe = load_pipeline(_pipeline(tmp_path, """
logs = ["logs/*.mcap", "logs/missing.mcap"]
state_sources = ["logged"]
[outputs]
dir = "out"
keep = ["summary.json", "report.html"]
"""))
    res = run_batch(pipe, workers=2, task_fn=TASK)
    by = {r["log"]: r for r in res.rows}
    assert set(by) == {"logs/a.mcap", "logs/b.mcap", "logs/bad.mcap", "logs/missing.mcap"}
    assert by["logs/a.mcap"]["status"] == "ok" and by["logs/b.mcap"]["status"] == "ok"
    assert by["logs/bad.mcap"]["status"] == "failed"
    assert "truncated chunk" in by["logs/bad.mcap"]["reason"]
    assert "3 messages recovered" in by["logs/bad.mcap"]["reason"]
    assert by["logs/missing.mcap"]["status"] == "failed"
    assert "no such file" in by["logs/missing.mcap"]["reason"]
    assert by["logs/bad.mcap"]["report"] is None
    # outputs not in keep were removed; the report link resolves from the index folder
    run_a = res.out_dir / "runs" / "a" / "base" / "logged"
    assert not (run_a / "traces.parquet").exists()
    assert (res.out_dir / by["logs/a.mcap"]["report"]).is_file()
    assert by["logs/b.mcap"]["n_steps"] == 2000
    doc = json.loads((res.out_dir / "index.json").read_text())
    assert doc["n_failed"] == 2 and doc["n_rows"] == 4
    csv_text = (res.out_dir / "index.csv").read_text()
    assert csv_text.splitlines()[0].startswith("log,variant,state_source,status")
    assert len(csv_text.splitlines()) == 5


def test_a_crashing_worker_fails_only_its_task(tmp_path, logs):
    (logs / "crash.mcap").write_bytes(b"CRASH")
    pipe = load_pipeline(_pipeline(tmp_path, 'logs = ["logs/*.mcap"]\n'
                                             'state_sources = ["logged"]\n'))
    res = run_batch(pipe, workers=2, task_fn=TASK)
    st = {r["log"]: (r["status"], r["reason"]) for r in res.rows}
    assert st["logs/crash.mcap"][0] == "failed"
    assert "worker process died" in st["logs/crash.mcap"][1]
    assert st["logs/a.mcap"] == ("ok", None) and st["logs/b.mcap"] == ("ok", None)


def test_variants_state_sources_and_cache(tmp_path, logs):
    (logs / "bad.mcap").unlink()
    path = _pipeline(tmp_path, """
logs = ["logs/*.mcap"]
state_sources = ["logged", "mocap"]
[variants.paper]
[variants.kp_up]
controller = { kp = 4.0 }
""")
    pipe = load_pipeline(path)
    r1 = run_batch(pipe, workers=2, task_fn=TASK)
    assert len(r1.rows) == 2 * 2 * 2 and r1.n_failed == 0 and r1.n_cached == 0
    # rows: logs sorted, then variants in file order, then state sources in order
    assert [(r["log"], r["variant"], r["state_source"]) for r in r1.rows][:4] == [
        ("logs/a.mcap", "paper", "logged"), ("logs/a.mcap", "paper", "mocap"),
        ("logs/a.mcap", "kp_up", "logged"), ("logs/a.mcap", "kp_up", "mocap")]
    kp_up = [r for r in r1.rows if r["variant"] == "kp_up" and r["log"] == "logs/b.mcap"][0]
    assert kp_up["commands.thrust.rmse_N"] == pytest.approx(2.0)
    assert kp_up["overall"] == "fail" and kp_up["commands_match"] == "fail"
    idx1 = (r1.out_dir / "index.json").read_bytes()

    r2 = run_batch(pipe, workers=2, task_fn=TASK)
    assert r2.n_cached == 8
    assert (r2.out_dir / "index.json").read_bytes() == idx1  # cache hits do not change it

    # changing the log's content invalidates exactly that log's runs
    (logs / "a.mcap").write_bytes(b"a" * 1500)
    r3 = run_batch(pipe, workers=2, task_fn=TASK)
    rerun = {r.task_id for r in r3.results if not r.cached}
    assert rerun == {f"a.mcap/{v}/{s}" for v in ("paper", "kp_up") for s in ("logged", "mocap")}
    assert run_batch(pipe, workers=1, task_fn=TASK, force=True).n_cached == 0

    # a changed gain in one variant reruns that variant only
    path.write_text(path.read_text().replace("kp = 4.0", "kp = 4.5"))
    r4 = run_batch(load_pipeline(path), workers=2, task_fn=TASK)
    assert {r.task_id for r in r4.results if not r.cached} == {
        f"{lg}.mcap/kp_up/{s}" for lg in ("a", "b") for s in ("logged", "mocap")}


def test_cache_key_covers_log_config_source_and_version(tmp_path, monkeypatch):
    log = tmp_path / "x.mcap"
    log.write_bytes(b"123")
    sha = hash_log(log)
    cfg = Config()
    k = run_key(sha, cfg, state_source="logged", profile="auto", rate_hz=None, keep=("a",))
    assert k == run_key(sha, cfg, state_source="logged", profile="auto", rate_hz=None,
                        keep=("a",))
    others = {
        run_key("0" * 64, cfg, state_source="logged", profile="auto", rate_hz=None, keep=("a",)),
        run_key(sha, cfg.with_overrides({"controller": {"kp": 3.5}}), state_source="logged",
                profile="auto", rate_hz=None, keep=("a",)),
        run_key(sha, cfg, state_source="mocap", profile="auto", rate_hz=None, keep=("a",)),
        run_key(sha, cfg, state_source="logged", profile="px4", rate_hz=None, keep=("a",)),
        run_key(sha, cfg, state_source="logged", profile="auto", rate_hz=100.0, keep=("a",)),
    }
    assert k not in others and len(others) == 5
    # detector processes change speed, not results: same key
    assert k == run_key(sha, cfg.with_overrides({"vision": {"workers": 1}}),
                        state_source="logged", profile="auto", rate_hz=None, keep=("a",))
    import quadlog.batch.cache as cache_mod

    monkeypatch.setattr(cache_mod, "__version__", "99.0")
    assert k != run_key(sha, cfg, state_source="logged", profile="auto", rate_hz=None,
                        keep=("a",))


def test_failed_rerun_does_not_keep_the_old_report(tmp_path):
    log = tmp_path / "x.mcap"
    log.write_bytes(b"good")
    out = tmp_path / "run"
    task = ReplayTask("x/base/logged", str(log), Config(), "logged", str(out))
    assert TASK(task).status == "ok" and (out / "report.html").exists()
    assert json.loads((out / STAMP_FILE).read_text())["status"] == "ok"
    log.write_bytes(b"DAMAGED now")
    res = TASK(task)
    assert res.status == "failed" and "truncated" in res.reason
    assert not (out / "report.html").exists() and not (out / "summary.json").exists()
    assert json.loads((out / STAMP_FILE).read_text())["status"] == "failed"


def test_ros2_folder_logs_hash_their_files(tmp_path):
    d = tmp_path / "bag"
    d.mkdir()
    (d / "metadata.yaml").write_text("a")
    (d / "bag_0.mcap").write_bytes(b"1")
    h1 = hash_log(d)
    (d / "bag_0.mcap").write_bytes(b"2")
    assert hash_log(d) != h1
