"""Run ids (docs/batch.md "Run ids"): unique and stable, so that no log's results are lost and
baselines match the same log on every machine.

Finding: ``quadlog batch x.mcap x.bag`` gave both rows the id ``x`` and both showed x.bag's
figures (x.mcap's results were silently lost); a log named ``...mcap`` had its run folder outside
``runs/``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.batch import log_ids
from quadlog.batch.ids import RUN_ID_RULE, migrate_rows, run_id, run_ids
from quadlog.cli.main import run
from quadlog.errors import QuadlogError


def test_same_stem_different_format_get_different_ids():
    assert run_ids([Path("d/x.mcap"), Path("d/x.bag")]) == ["x.mcap", "x.bag"]
    assert log_ids([Path("d/a.mcap"), Path("d/b.bag")]) == ["a.mcap", "b.bag"]
    assert run_ids([Path("d/rosbag2_folder")]) == ["rosbag2_folder"]


def test_same_name_gets_a_content_hash_that_does_not_depend_on_the_folder(tmp_path):
    for d, body in (("day1", b"one"), ("day2", b"two")):
        (tmp_path / d).mkdir()
        (tmp_path / d / "run.mcap").write_bytes(body)
    ids = run_ids([tmp_path / "day1/run.mcap", tmp_path / "day2/run.mcap"])
    assert len(set(ids)) == 2 and all(i.startswith("run.mcap-") and len(i) == 17 for i in ids)
    # stable across clones: the same content elsewhere gives the same id
    other = tmp_path / "clone"
    for d, body in (("a", b"one"), ("b", b"two")):
        (other / d).mkdir(parents=True)
        (other / d / "run.mcap").write_bytes(body)
    assert run_ids([other / "a/run.mcap", other / "b/run.mcap"]) == ids
    # a log whose name is unique keeps its plain id
    assert run_id(tmp_path / "day1/run.mcap", [tmp_path / "day1/run.mcap"]) == "run.mcap"
    # byte-identical copies still differ
    (tmp_path / "day2/run.mcap").write_bytes(b"one")
    ids = run_ids([tmp_path / "day1/run.mcap", tmp_path / "day2/run.mcap"])
    assert len(set(ids)) == 2


@pytest.mark.parametrize("name", ["...mcap", "..", ".", "a/.."])
def test_ids_stay_one_component_inside_runs(name, tmp_path):
    rid = run_ids([Path(name)])[0]
    assert rid not in ("", ".", "..") and "/" not in rid
    root = tmp_path / "runs"
    assert (root / rid).resolve().parent == root.resolve()


def test_old_baselines_are_migrated_or_rejected(tmp_path):
    old = {"schema": "quadlog.baseline/1"}
    rows = [{"log": "logs/a.mcap", "log_id": "a", "variant": "v", "state_source": "logged"}]
    assert migrate_rows(old, rows, tmp_path)[0]["log_id"] == "a.mcap"
    # the old rule put x.mcap and x.bag in one folder: such a baseline is not to be trusted
    lost = [{"log": "x.mcap", "log_id": "x", "variant": "v", "state_source": "logged"},
            {"log": "x.bag", "log_id": "x", "variant": "v", "state_source": "logged"}]
    with pytest.raises(QuadlogError, match="shared a run folder"):
        migrate_rows(old, lost, tmp_path)
    # names that need a content hash under the new rule cannot be migrated from paths alone
    clash = [{"log": "d1/r.mcap", "log_id": "d1__r", "variant": "v", "state_source": "logged"},
             {"log": "d2/r.mcap", "log_id": "d2__r", "variant": "v", "state_source": "logged"}]
    with pytest.raises(QuadlogError, match="cannot be migrated"):
        migrate_rows(old, clash, tmp_path)
    new = {"run_ids": RUN_ID_RULE}
    assert migrate_rows(new, clash, tmp_path) == clash


@pytest.fixture(scope="module")
def two_formats(tmp_path_factory):
    d = tmp_path_factory.mktemp("ids")
    log1, cfg = closed_loop_log(duration_s=1.0)
    log2, _ = closed_loop_log(duration_s=0.6, seed=3)
    write_flight(d / "x.mcap", "mcap", log1, cfg, images=False)
    write_flight(d / "x.bag", "bag", log2, cfg, images=False)
    return d


def test_batch_of_same_stem_logs_keeps_both_results(two_formats, tmp_path):
    out = tmp_path / "O"
    code = run(["batch", str(two_formats / "x.mcap"), str(two_formats / "x.bag"), "-s",
                "logged", "--out", str(out), "-w", "1", "-q"])
    assert code == 0
    idx = json.loads((out / "index.json").read_text())
    rows = {r["log_id"]: r for r in idx["rows"]}
    assert set(rows) == {"x.mcap", "x.bag"} and idx["run_ids"] == RUN_ID_RULE
    # each row shows its own log's figures (1.0 s and 0.6 s flights at 200 Hz)
    assert rows["x.mcap"]["n_steps"] != rows["x.bag"]["n_steps"]
    for lid, r in rows.items():
        s = json.loads((out / r["summary"]).read_text())
        assert s["log"]["path"].endswith(lid)
