"""Batch replays over many logs x config variants x state sources, locally or on Dask.

```python
from quadlog.batch import load_pipeline, run_batch
res = run_batch(load_pipeline("pipelines/paper.toml"), workers=2)
res.index_paths["html"], res.n_failed
```

Layout of an output folder::

    OUT/index.json, index.csv, index.html   deterministic (compare them across executors)
    OUT/batch-run.json                      timings and cache hits of the last run
    OUT/runs/<run id>/<variant>/<state_source>/summary.json, report.html, traces.parquet,
                                           replay.mcap, .quadlog-run.json (cache stamp)
    OUT/runs/<log>/<variant>/whatif/whatif.json, report.html, traces/, whatif.mcap
                                           (a ``mode = "whatif"`` variant, quadlog.whatif)
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quadlog.batch.executor import (
    GroupResult,
    ReplayTask,
    SimulateTask,
    TaskResult,
    WhatifTask,
    default_workers,
    group_whatif_tasks,
    run_replay_task,  # noqa: F401 - re-exported
    run_simulate_task,
    run_task,
    run_tasks,
)
from quadlog.batch.index import DEFAULT_METRICS, columns_for, make_row, write_index
from quadlog.batch.pipeline import Pipeline, adhoc_pipeline, load_pipeline
from quadlog.config import Config
from quadlog.errors import UsageError

__all__ = ["BatchResult", "Pipeline", "ReplayTask", "TaskResult", "adhoc_pipeline",
           "load_pipeline", "plan_tasks", "run_batch"]


@dataclass
class BatchResult:
    """The outcome of a batch: per-task results (task order) and the index files."""

    out_dir: Path
    tasks: list[Any]
    results: list[TaskResult]
    rows: list[dict[str, Any]]
    index_paths: dict[str, Path]
    elapsed_s: float
    sim_results: list[TaskResult] = field(default_factory=list)

    @property
    def n_failed(self) -> int:
        return sum(1 for r in self.results if r.status != "ok")

    @property
    def n_unexpected(self) -> int:
        """Completed runs whose verdicts contradict their expected outcomes (an expected fail
        that failed is not counted: it is what the pipeline asked for)."""
        return sum(1 for r in self.rows if r.get("status") == "ok"
                   and str(r.get("outcome") or "").startswith("unexpected"))

    @property
    def n_cached(self) -> int:
        return sum(1 for r in self.results if r.cached)


def log_ids(logs: Sequence[Path]) -> list[str]:
    """The run ids (folder names under runs/) of a batch's logs: quadlog.batch.ids's rule."""
    from quadlog.batch.ids import run_ids

    return run_ids(list(logs))


def _label(p: Path, base: Path) -> str:
    """The log as shown in the index: relative to the pipeline folder (portable between machines
    and executors), unless that climbs more than two folders up."""
    rel = Path(os.path.relpath(p.resolve(), base.resolve()))
    if rel.parts[:3] == ("..", "..", ".."):
        return p.resolve().as_posix()
    return rel.as_posix()


def _relpath(p: Path, start: Path) -> str:
    return os.path.relpath(p, start).replace(os.sep, "/")


def stable_config_hash(cfg: Any) -> str:
    """Hash of the result-relevant config: quadlog.config.config_hash (the summary's)."""
    from quadlog.config import config_hash

    return config_hash(cfg)


def _verified(task: ReplayTask | WhatifTask, res: TaskResult) -> TaskResult:
    """The index is rewritten from what is complete: a run reported ok whose folder is not
    complete (a file missing or of another size than its summary.json says) is failed."""
    from dataclasses import replace

    from quadlog.replay.outputs import check_run_dir

    if res.status not in ("ok", "partial") or not res.out_dir:
        return res
    if isinstance(task, WhatifTask):  # whatif.json, written last, lists the other files
        from quadlog.whatif.outputs import check_whatif_dir

        wst, wwhy = check_whatif_dir(Path(res.out_dir), hashes=False)
        if wst == "incomplete":
            if not (Path(res.out_dir) / "whatif.json").is_file():
                wwhy = ["no whatif.json: the run did not finish"]
            return replace(res, status="failed", summary=None,
                           reason=f"incomplete outputs: {wwhy[0]}")
        if wst == "partial" and res.status == "ok":
            return replace(res, status="partial", reason="; ".join(wwhy))
        return res
    st, why = check_run_dir(Path(res.out_dir), hashes=False)
    if st != "incomplete" or "lists no files" in why[0]:
        return res  # (no file list: a summary by another replay function, or an older quadlog)
    return replace(res, status="failed", summary=None, reason=f"incomplete outputs: {why[0]}")


def plan_tasks(pipeline: Pipeline, *, force: bool = False,
               variants: Sequence[str] | None = None,
               logs: Sequence[Path] | None = None,
               log_configs: Mapping[str, Config] | None = None) -> list[Any]:
    """One ReplayTask per log x variant x state source, in a deterministic order; a
    ``mode = "whatif"`` variant gives one WhatifTask per log instead (``<log>/<variant>/whatif``).

    ``log_configs`` (normalised log path -> Config) replaces the base config for those logs (the
    simulated ones: their scenario's config); the variant's overrides apply on top.
    """
    logs = list(logs if logs is not None else pipeline.resolve_logs())
    if not logs:
        raise UsageError("no logs matched "
                         + ", ".join(pipeline.log_patterns or ("the pipeline",)))
    chosen = list(pipeline.variants)
    if variants:
        names = {v.name for v in chosen}
        for v in variants:
            if v not in names:
                raise UsageError(f"no variant {v!r} in the pipeline (variants: "
                                 f"{', '.join(sorted(names))})")
        chosen = [v for v in chosen if v.name in set(variants)]
    ids = log_ids(logs)
    tasks: list[Any] = []
    from quadlog.config_overlay import overlay

    files = [pipeline.base_config_path] if pipeline.base_config_path is not None else []
    for log, lid in zip(logs, ids, strict=True):
        # the base: the log's flown config (its scenario's, else its /sim/config), as
        # `quadlog replay LOG -c FILE` takes it; the defaults without one or with
        # config_base = "defaults"
        own = ((log_configs or {}).get(os.path.normpath(str(log)))
               if pipeline.config_base == "flown" else None)
        if own is not None:  # the flown config, as the simulated log carries it
            from quadlog.config_overlay import as_flown

            own = as_flown(own)
        own_src = "scenario"
        if own is None and chosen and pipeline.config_base == "flown":
            own, own_src = _log_config(log, pipeline)
        base = own if own is not None else Config()
        for flag, ov in pipeline.flag_overrides:
            base = base.with_overrides(ov, source=flag)
        for var in chosen:
            cfg = overlay(base, files)
            if var.overrides:
                cfg = cfg.with_overrides(var.overrides, source=f"[variants.{var.name}]")
            src_label = own_src if own is not None else "defaults"
            if pipeline.base_config_path is not None:
                src_label += f" + {pipeline.base_config_path.name}"
            if var.overrides:
                src_label += f" + [variants.{var.name}]"
            if var.mode == "whatif":
                # one closed-loop what-if per log, keyed with the mode in place of the state
                # source; the baseline is the flown config (None: the what-if resolves it from
                # the log, and fails when it has none unless config_base = "defaults"), the
                # candidate that config with the pipeline's config and the variant's keys
                tasks.append(WhatifTask(
                    task_id=f"{lid}/{var.name}/whatif", log_path=str(log), config=cfg,
                    out_dir=str(pipeline.out_dir / "runs" / lid / var.name / "whatif"),
                    baseline_config=base if own is not None
                    or pipeline.config_base == "defaults" else None,
                    estimator=var.estimator, profile=pipeline.profile, keep=pipeline.keep,
                    force=force, config_base=pipeline.config_base))
                continue
            for src in pipeline.state_sources:
                tid = f"{lid}/{var.name}/{src}"
                tasks.append(ReplayTask(
                    task_id=tid, log_path=str(log), config=cfg, state_source=src,
                    out_dir=str(pipeline.out_dir / "runs" / lid / var.name / src),
                    profile=pipeline.profile, rate_hz=pipeline.rate_hz, keep=pipeline.keep,
                    force=force, config_source=src_label, config_base=pipeline.config_base,
                    window=pipeline.window))
    return tasks


def _log_config(log: Path, pipeline: Pipeline) -> tuple[Config | None, str]:
    """The config ``quadlog replay LOG [--config BASE]`` would run, by the same resolution
    (:func:`quadlog.replay.configs.flown_config`): the flown config the log carries, the base
    the pipeline's config and the variants are applied on. ``(None, "")`` when it has none,
    or when the log cannot be opened (the replay then fails with the reason)."""
    from quadlog.bagio import open_log
    from quadlog.replay.configs import CONFIG_TOPIC, flown_config

    base = Config()
    for flag, ov in pipeline.flag_overrides:  # --topic: the log's roles as the replay sees them
        base = base.with_overrides(ov, source=flag)
    try:
        with open_log(str(log), profile=pipeline.profile, topics=base.topics,
                      origins=base.user_set("topics")) as lg:
            cfg, _left = flown_config(lg, log)
    except Exception:  # noqa: BLE001 - the replay task reports an unreadable log
        return None, ""
    return (cfg, CONFIG_TOPIC) if cfg is not None else (None, "")


def _simulate(pipeline: Pipeline, *, force: bool, workers: int, scheduler: str | None,
              progress: bool, security: Any = None
              ) -> tuple[list[TaskResult], dict[str, Config]]:
    """Run the [simulate] step; returns its results and the config each log's scenario flew."""
    from quadlog.config import read_toml
    from quadlog.sim.scenario import get_scenario, resolve_scenario

    sim = pipeline.simulate
    assert sim is not None
    args: list[str] = ["--format", sim.format]
    if sim.duration_s is not None:
        args += ["--duration", repr(sim.duration_s)]
    if sim.seed is not None:
        args += ["--seed", str(sim.seed)]
    if sim.images:
        args += ["--images", sim.images]
    if sim.estimator:
        args += ["--estimator", sim.estimator]
    if sim.config is not None:
        args += ["--config", str(sim.config)]
    extra = read_toml(sim.config) if sim.config is not None else None
    tasks, configs = [], {}
    for sc in sim.scenarios:
        # a bare name with a copy in scenarios/ beside the pipeline means that copy (pipeline
        # paths are relative to the pipeline, not to the cwd); else the simulator's lookup
        local = pipeline.base_dir / "scenarios" / f"{sc}.toml"
        path = local if not sc.endswith(".toml") and local.is_file() else resolve_scenario(sc)
        out_path = sim.log_path(sc)
        if sim.replay_config == "scenario":
            cfg = get_scenario(path).config
            configs[os.path.normpath(str(out_path))] = (
                cfg.with_overrides(extra, source=str(sim.config)) if extra else cfg)
        h = hashlib.sha256()
        for f in [*_scenario_chain(Path(path)), *([sim.config] if sim.config else [])]:
            h.update(f.read_bytes())
        digest = h.hexdigest()
        tasks.append(SimulateTask(task_id=f"simulate/{Path(sc).stem}", scenario=str(path),
                                  out_path=str(out_path), args=tuple(args), force=force,
                                  scenario_digest=digest))
    results = run_tasks(tasks, run_simulate_task, workers=workers, scheduler=scheduler,
                        progress=progress, label="simulate", security=security)
    return results, configs


def _scenario_chain(path: Path) -> list[Path]:
    """A scenario file and the files it ``extends`` (the simulator's rule: a name beside the
    file first, then the simulator's lookup), so that editing a base re-simulates its variants."""
    from quadlog.config import read_toml
    from quadlog.sim.scenario import resolve_scenario

    chain = [path]
    while len(chain) < 32:
        ref = read_toml(chain[-1]).get("extends")
        if not isinstance(ref, str) or not ref:
            break
        local = chain[-1].parent / f"{ref}.toml"
        nxt = local if local.is_file() else resolve_scenario(ref)
        if any(nxt.resolve() == c.resolve() for c in chain):
            break  # a cycle: the simulator reports it
        chain.append(nxt)
    return chain


def run_batch(pipeline: Pipeline, *, force: bool = False, workers: int | None = None,
              scheduler: str | None = None, progress: bool = False,
              variants: Sequence[str] | None = None,
              task_fn: Callable[[ReplayTask], TaskResult] | None = None,
              out_dir: str | Path | None = None, security: Any = None,
              pipeline_scheduler: bool = False) -> BatchResult:
    """Run a pipeline (simulate step first, when it has one) and write the index.

    ``workers``/``scheduler`` override the pipeline's [executor]; ``task_fn`` replaces the replay
    task (tests). One failing log never stops the others: it is a failed row of the index.

    A Dask cluster is a trust boundary (docs/batch.md "Trust"): the pipeline's
    ``[executor] scheduler`` is used only with ``pipeline_scheduler=True``
    (``--pipeline-scheduler``); ``security`` (a distributed.Security or its TLS arguments as a
    dict) authenticates the connection. The output folder is made absolute here, on the
    client: a relative one was resolved in each worker's working directory.
    """
    from dataclasses import replace

    t0 = time.perf_counter()
    if out_dir is not None:
        pipeline = replace(pipeline, out_dir=Path(out_dir))
    pipeline = replace(pipeline, out_dir=Path(os.path.abspath(pipeline.out_dir)))
    n_workers = pipeline.workers if workers is None else workers
    sched = scheduler
    if sched is None and pipeline.scheduler:
        if not pipeline_scheduler:
            raise UsageError(
                f"the pipeline names a Dask scheduler ({pipeline.scheduler}): tasks and their "
                "results cross that connection, so it is used only when you say so: pass "
                "--pipeline-scheduler, or --scheduler ADDRESS (docs/batch.md \"Trust\")",
                path=pipeline.path)
        sched = pipeline.scheduler
    sim_results: list[TaskResult] = []
    sim_fail: dict[str, str] = {}
    log_configs: dict[str, Config] = {}
    if pipeline.simulate is not None:
        sim_results, log_configs = _simulate(pipeline, force=force, workers=n_workers,
                                             scheduler=sched, progress=progress,
                                             security=security)
        for r in sim_results:
            if r.status != "ok" and r.out_dir:
                sim_fail[os.path.normpath(r.out_dir)] = r.reason or "simulation failed"
    logs = pipeline.resolve_logs()
    tasks = plan_tasks(pipeline, force=force, variants=variants, logs=logs,
                       log_configs=log_configs)
    from quadlog.batch.index import clear_index

    clear_index(pipeline.out_dir)  # a killed batch leaves no index (quadlog check)
    parallel = 1 if sched else (n_workers or default_workers())
    if len(tasks) > 1 and (sched or parallel > 1):
        tasks = [replace(t, vision_workers=1) for t in tasks]
    fn = task_fn or run_task
    to_run = [t for t in tasks if os.path.normpath(t.log_path) not in sim_fail]
    if task_fn is None:  # the what-if variants of a log that share its baseline: one task
        to_run = group_whatif_tasks(to_run)
    ran: dict[str, TaskResult] = {}
    for r in run_tasks(to_run, fn, workers=n_workers, scheduler=sched, progress=progress,
                       label="replay", security=security):
        for one in (r.results if isinstance(r, GroupResult) else (r,)):
            ran[one.task_id] = one
    results = [ran.get(t.task_id) or t.failed(sim_fail[os.path.normpath(t.log_path)])
               for t in tasks]
    results = [_verified(t, r) for t, r in zip(tasks, results, strict=True)]

    out = pipeline.out_dir
    metrics = list(dict.fromkeys([*DEFAULT_METRICS, *pipeline.columns]))
    rows = []
    for t, r in zip(tasks, results, strict=True):
        lid, var, src = t.task_id.split("/")
        rep = Path(t.out_dir) / "report.html"
        kept = r.status in ("ok", "partial")  # partial: flagged results, still shown
        link = _relpath(rep, out) if kept and rep.exists() else None
        sname = "whatif.json" if isinstance(t, WhatifTask) else "summary.json"
        summ = _relpath(Path(t.out_dir) / sname, out) if kept else None
        rows.append(make_row(log=_label(Path(t.log_path), pipeline.base_dir), variant=var,
                             state_source=src, status=r.status, reason=r.reason,
                             summary=r.summary, report=link,
                             config_hash=stable_config_hash(t.config), metrics=metrics,
                             log_id=lid, summary_path=summ,
                             expect=pipeline.expect_for(t.log_path),
                             config_source=getattr(t, "config_source", "")))
    paths = write_index(out, rows, columns_for(metrics, rows), pipeline.title)
    elapsed = time.perf_counter() - t0
    run_info = {
        "elapsed_s": elapsed, "executor": sched or f"local processes x{min(parallel, len(tasks))}",
        "tasks": [{"task_id": r.task_id, "status": r.status, "cached": r.cached,
                   "elapsed_s": r.elapsed_s} for r in results],
        "simulate": [{"task_id": r.task_id, "status": r.status, "cached": r.cached,
                      "elapsed_s": r.elapsed_s, "reason": r.reason} for r in sim_results],
    }
    from quadlog.batch.index import _atomic_write

    _atomic_write(out / "batch-run.json", json.dumps(run_info, indent=1) + "\n")  # no link followed
    return BatchResult(out_dir=out, tasks=tasks, results=results, rows=rows, index_paths=paths,
                       elapsed_s=elapsed, sim_results=sim_results)
