"""One baseline re-flight per log in a batch: the what-if variants of a log with the same
baseline config, config base, estimator and profile are one task that reads and reconstructs
the log once and flies the baseline once (it flew and reconstructed it once per variant), each
variant's folder, cache entry and row its own and the same as that variant run alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadlog.cli.main import run

VARIANTS = {"kp_up": 4.5, "kp_soft": 2.0, "kv_up": None}


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("shared_baseline")
    p = d / "flight.mcap"
    assert run(["simulate", "sim_b", "--out", str(p), "--duration", "3", "--seed", "5",
                "--images", "none", "--estimator", "noisy_truth", "--quiet"]) == 0
    return p


def _pipeline(d: Path, log: Path, keep: str = '"summary.json", "traces.parquet"') -> Path:
    body = [f'logs = ["{log.as_posix()}"]', "[outputs]", 'dir = "out"', f"keep = [{keep}]"]
    for name, kp in VARIANTS.items():
        body += [f"[variants.{name}]", 'mode = "whatif"', 'estimator = "ideal"',
                 f"controller = {{ kp = {kp} }}" if kp else "controller = { kv = 6.5 }"]
    p = d / "wi.toml"
    p.write_text("\n".join(body) + "\n")
    return p


def _counting(monkeypatch) -> dict[str, int]:
    """Counts the re-flights of each run name and the reconstructions (in this process)."""
    import quadlog.whatif.api as api
    import quadlog.whatif.reconstruct as recm

    n: dict[str, int] = {"reconstruct": 0}
    fly, rec = api.run_reflight_task, recm.reconstruct

    def counted_fly(task):
        n[task.task_id] = n.get(task.task_id, 0) + 1
        return fly(task)

    def counted_rec(*a, **k):
        n["reconstruct"] += 1
        return rec(*a, **k)

    monkeypatch.setattr(api, "run_reflight_task", counted_fly)
    monkeypatch.setattr(recm, "reconstruct", counted_rec)
    return n


def _doc(folder: Path) -> dict:
    doc = json.loads((folder / "whatif.json").read_text())
    doc.pop("created_utc")
    return doc


def test_three_variants_fly_one_baseline_and_match_each_alone(log, tmp_path, monkeypatch):
    from quadlog.batch import load_pipeline, plan_tasks
    from quadlog.batch.executor import (
        WhatifGroupTask,
        group_whatif_tasks,
        run_whatif_group,
        run_whatif_task,
    )

    pipe = load_pipeline(_pipeline(tmp_path, log))
    tasks = plan_tasks(pipe)
    units = group_whatif_tasks(tasks)
    assert len(units) == 1 and isinstance(units[0], WhatifGroupTask)
    assert [t.task_id for t in units[0].tasks] == [t.task_id for t in tasks]

    n = _counting(monkeypatch)
    res = run_whatif_group(units[0])
    assert [r.status for r in res.results] == ["ok"] * 3, res
    assert n == {"reconstruct": 1, "baseline": 1, "kp_up": 1, "kp_soft": 1, "kv_up": 1}

    # each variant alone, in another folder: the same whatif.json and traces
    from dataclasses import replace

    for t in tasks:
        alone = replace(t, out_dir=str(tmp_path / "alone" / t.task_id))
        assert run_whatif_task(alone).status == "ok"
        a, b = Path(alone.out_dir), Path(t.out_dir)
        da, db = _doc(a), _doc(b)
        assert da == db, t.task_id
        for f in ("traces/baseline.parquet", f"traces/{t.task_id.split('/')[1]}.parquet"):
            assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert n["baseline"] == 4 and n["reconstruct"] == 4  # 1 shared + 3 alone


def test_cache_skips_up_to_date_variants_individually(log, tmp_path, monkeypatch):
    from quadlog.batch import load_pipeline, plan_tasks
    from quadlog.batch.executor import group_whatif_tasks, run_whatif_group

    pipe = load_pipeline(_pipeline(tmp_path, log))
    (group,) = group_whatif_tasks(plan_tasks(pipe))
    assert [r.status for r in run_whatif_group(group).results] == ["ok"] * 3
    n = _counting(monkeypatch)
    again = run_whatif_group(group)
    assert all(r.cached for r in again.results) and n == {"reconstruct": 0}
    # one variant changed: it alone re-runs (one reconstruction, one baseline)
    pipe.out_dir.joinpath("runs", "flight.mcap", "kp_soft", "whatif",
                          ".quadlog-run.json").unlink()
    third = run_whatif_group(group)
    assert [r.cached for r in third.results] == [True, False, True]
    assert n == {"reconstruct": 1, "baseline": 1, "kp_soft": 1}


def test_one_variants_failure_never_marks_the_others(log, tmp_path, monkeypatch):
    import errno

    from quadlog.batch import load_pipeline, plan_tasks
    from quadlog.batch.executor import group_whatif_tasks, run_whatif_group
    from quadlog.whatif import outputs

    put = outputs.write_outputs

    def full_for_kp_soft(res, out, **k):
        if "kp_soft" in str(out):
            raise OSError(errno.ENOSPC, "No space left on device")
        return put(res, out, **k)

    monkeypatch.setattr(outputs, "write_outputs", full_for_kp_soft)
    pipe = load_pipeline(_pipeline(tmp_path, log))
    (group,) = group_whatif_tasks(plan_tasks(pipe))
    res = run_whatif_group(group)
    assert [r.status for r in res.results] == ["ok", "failed", "ok"], res
    assert "No space left" in str(res.results[1].reason)
    assert res.status == "failed"


def test_an_unreadable_log_fails_every_variant_with_its_reason(tmp_path):
    from quadlog.batch import load_pipeline, plan_tasks
    from quadlog.batch.executor import group_whatif_tasks, run_whatif_group

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    pipe = load_pipeline(_pipeline(tmp_path, bad))
    (group,) = group_whatif_tasks(plan_tasks(pipe))
    res = run_whatif_group(group)
    assert [r.status for r in res.results] == ["failed"] * 3
    assert len({r.reason for r in res.results}) == 1 and "bad.mcap" in str(res.results[0].reason)


def test_batch_rows_are_per_variant(log, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from quadlog.batch import load_pipeline, run_batch

    res = run_batch(load_pipeline(_pipeline(tmp_path, log)), workers=1)
    assert [(r["variant"], r["status"]) for r in res.rows] == [
        ("kp_up", "ok"), ("kp_soft", "ok"), ("kv_up", "ok")]
    assert len({r["tracking.position_rmse_m"] for r in res.rows}) == 3
    assert run(["check", str(tmp_path / "out")]) == 0
    again = run_batch(load_pipeline(_pipeline(tmp_path, log)), workers=1)
    assert again.n_cached == 3


def test_different_estimators_or_baselines_are_separate_groups(tmp_path):
    from dataclasses import replace

    from quadlog.batch.executor import WhatifTask, group_whatif_tasks
    from quadlog.config import Config

    a = WhatifTask("l/a/whatif", "l.mcap", Config(), "o/a", estimator="ideal")
    b = replace(a, task_id="l/b/whatif", out_dir="o/b")
    c = replace(a, task_id="l/c/whatif", out_dir="o/c", estimator="replayed-error")
    d = replace(a, task_id="l/d/whatif", out_dir="o/d",
                baseline_config=Config().with_overrides({"controller": {"kp": 4.0}}))
    e = replace(a, task_id="m/a/whatif", log_path="m.mcap", out_dir="o/e")
    units = group_whatif_tasks([a, b, c, d, e])
    assert [getattr(u, "tasks", (u,)) for u in units] == [(a, b), (c,), (d,), (e,)]


def test_a_group_result_from_a_worker_is_checked_member_by_member():
    """What a Dask worker returns for a group is validated against each of its tasks, as a
    single task's result is."""
    from quadlog.batch.executor import (
        GroupResult,
        TaskResult,
        WhatifGroupTask,
        WhatifTask,
        validate_result,
    )
    from quadlog.config import Config

    a = WhatifTask("l/a/whatif", "l.mcap", Config(), "o/a")
    b = WhatifTask("l/b/whatif", "l.mcap", Config(), "o/b")
    g = WhatifGroupTask("l/a/whatif (+1 sharing its baseline)", (a, b))
    good = GroupResult(g.task_id, "ok", (TaskResult(a.task_id, "ok", out_dir="o/a"),
                                         TaskResult(b.task_id, "ok", out_dir="o/b")))
    assert validate_result(good, g) == good
    swapped = GroupResult(g.task_id, "ok", (good.results[1], good.results[0]))
    checked = validate_result(swapped, g)
    assert [r.status for r in checked.results] == ["failed", "failed"]
    assert "another task" in str(checked.results[0].reason)
    short = validate_result(GroupResult(g.task_id, "ok", good.results[:1]), g)
    assert [r.status for r in short.results] == ["failed", "failed"]
    assert [r.task_id for r in short.results] == [a.task_id, b.task_id]
