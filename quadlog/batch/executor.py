"""The batch's tasks: replay one log (:class:`ReplayTask`) or simulate one scenario
(:class:`SimulateTask`), each a picklable spec with a top-level function that turns it into a
result and never raises for a bad log: every failure becomes a result with a one-line reason.

They run through the one executor of quadlog, :mod:`quadlog.executor` (local processes or an
existing Dask cluster; shared with the what-if replay's candidates), re-exported here.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadlog import executor as _executor
from quadlog.batch import cache
from quadlog.config import Config
from quadlog.errors import QuadlogError
from quadlog.executor import (  # noqa: F401 - re-exported (the batch's executor)
    DASK_CONNECT_TIMEOUT_S,
    MP_CONTEXT,
    connect_dask,
    default_workers,
    error_reason,
    one_line,
)

#: modules the forkserver imports once for the batch's workers
PRELOAD = ("quadlog.batch.executor", "quadlog.replay", "quadlog.report", "quadlog.bagio")


def run_tasks(tasks: Sequence[Any], task_fn: Callable[[Any], TaskResult], *,
              workers: int = 0, scheduler: str | None = None, progress: bool = False,
              label: str = "tasks", security: Any = None) -> list[TaskResult]:
    """:func:`quadlog.executor.run_tasks` with the batch's forkserver preload; what a Dask
    worker returns is checked by :func:`validate_result` before it is used."""
    return _executor.run_tasks(tasks, task_fn, workers=workers, scheduler=scheduler,
                               progress=progress, label=label, preload=PRELOAD,
                               security=security, validate=validate_result)


@dataclass(frozen=True)
class TaskResult:
    """What a task returns. ``status`` is "ok", "partial" (the replay stopped before the end
    of the log, or a file could not be written: the summary is kept, flagged) or "failed";
    ``reason`` is one line when not ok."""

    task_id: str
    status: str
    reason: str | None = None
    cached: bool = False
    elapsed_s: float = 0.0
    out_dir: str | None = None
    summary: dict[str, Any] | None = None


@dataclass(frozen=True)
class ReplayTask:
    """Replay one log with one config and one state source into ``out_dir``."""

    task_id: str
    log_path: str
    config: Config
    state_source: str
    out_dir: str
    profile: str = "auto"
    rate_hz: float | None = None
    keep: tuple[str, ...] = ("summary.json", "report.html", "traces.parquet", "replay.mcap")
    force: bool = False
    #: detection processes per task (None: the config's own); set to 1 when tasks run in
    #: parallel so that N batch workers do not each start one detector per core.
    vision_workers: int | None = None
    #: where ``config`` comes from (shown in the index): "/sim/config" (the config the flight
    #: ran, as ``quadlog replay`` resolves it), "scenario", "base <file>", "defaults"; with a
    #: variant's overrides on top when it has any
    config_source: str = ""
    #: the base ``config`` was resolved on ("flown" / "defaults"), as replay's config_base
    config_base: str = "flown"
    #: the analysis window (--from, --to, --whole-log); the default: the airborne window
    window: tuple[str | None, str | None, bool] = (None, None, False)

    def failed(self, reason: str, elapsed_s: float = 0.0) -> TaskResult:
        return TaskResult(self.task_id, "failed", one_line(reason), out_dir=self.out_dir,
                          elapsed_s=elapsed_s)


@dataclass(frozen=True)
class SimulateTask:
    """Run ``quadlog simulate`` for one scenario (skipped when the log is up to date)."""

    task_id: str
    scenario: str
    out_path: str
    args: tuple[str, ...] = ()
    force: bool = False
    scenario_digest: str = ""

    def failed(self, reason: str, elapsed_s: float = 0.0) -> TaskResult:
        return TaskResult(self.task_id, "failed", one_line(reason), out_dir=self.out_path,
                          elapsed_s=elapsed_s)



# ---------------------------------------------------------------------------------------------
# the task functions (run in the workers)


def _load_summary(out_dir: Path) -> dict[str, Any]:
    import json

    p = out_dir / "summary.json"
    try:
        with p.open() as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise QuadlogError("replay finished without writing summary.json", path=out_dir) from None
    except ValueError as err:
        raise QuadlogError(f"summary.json is not valid JSON: {err}", path=p) from None
    if not isinstance(data, dict):
        raise QuadlogError("summary.json is not a JSON object", path=p)
    return data


def unlink_planted(out_dir: Path) -> None:
    """A symlink planted at a run folder (or at one of its parents under the batch's runs/) is
    removed, never followed: batch used to replace the files in the link's target."""
    p = Path(out_dir)
    for q in (p, *p.parents[:2]):
        if q.is_symlink():
            q.unlink()


def _clear_outputs(out_dir: Path, names: Sequence[str]) -> None:
    for n in names:
        q = out_dir / n
        if q.is_dir():
            shutil.rmtree(q, ignore_errors=True)
        elif q.exists():
            q.unlink()


def run_replay_task(task: ReplayTask, replay_fn: Callable[..., Any] | None = None) -> TaskResult:
    """Replay ``task.log_path`` unless its outputs are up to date. Never raises for bad input.

    ``replay_fn`` defaults to :func:`quadlog.replay.replay` (the contract of docs/INTERFACES.md
    "Replay"); tests may pass another callable with the same signature.
    """
    from quadlog.batch.pipeline import OUTPUT_FILES

    t0 = time.perf_counter()
    out = Path(task.out_dir)
    try:
        unlink_planted(out)  # before the cache is read: a link is nobody's run folder
        try:
            log_sha = cache.hash_log(task.log_path)
        except FileNotFoundError:
            raise QuadlogError("not found (no such file or folder, and no log matches it as "
                               "a pattern)", path=task.log_path) from None
        except OSError as err:
            raise QuadlogError(f"cannot read: {err.strerror or err}", path=task.log_path) from None
        win = tuple(task.window) != (None, None, False)
        key = cache.run_key(log_sha, task.config,
                            state_source=(f"{task.state_source} window {list(task.window)}"
                                          if win else task.state_source),
                            profile=task.profile, rate_hz=task.rate_hz, keep=task.keep)
        if not task.force and cache.is_up_to_date(out, key):
            return TaskResult(task.task_id, "ok", cached=True, out_dir=str(out),
                              summary=_load_summary(out),
                              elapsed_s=time.perf_counter() - t0)
        cache.invalidate(out)
        _clear_outputs(out, OUTPUT_FILES)  # a failed rerun must not leave the old report behind
        out.mkdir(parents=True, exist_ok=True)
        cfg = task.config
        if task.vision_workers is not None:
            cfg = cfg.with_overrides({"vision": {"workers": task.vision_workers}})
        if replay_fn is None:
            from quadlog.replay import replay

            replay_fn = replay
        try:
            import warnings

            from quadlog.replay.api import ReplayWarning

            with warnings.catch_warnings():  # they are in each run's summary and report
                warnings.simplefilter("ignore", ReplayWarning)
                extra: dict[str, Any] = {} if task.config_base == "flown" else {
                    "config_base": task.config_base}
                if win:
                    extra.update(from_=task.window[0], to=task.window[1],
                                 whole_log=task.window[2])
                rr = replay_fn(task.log_path, config=cfg, state_source=task.state_source,
                               out_dir=out, profile=task.profile, rate_hz=task.rate_hz,
                               progress=False, **extra)
        except BaseException as err:
            if not isinstance(err, Exception):
                raise
            cache.write_stamp(out, key, status="failed", reason=error_reason(err))
            raise
        from quadlog.replay.outputs import drop_outputs

        drop_outputs(out, [n for n in OUTPUT_FILES if n not in task.keep])
        summary = _load_summary(out)
        written = [n for n in task.keep if (out / n).exists()]
        # a replay that stopped before the end of the log (or could not write a file), or of a
        # log read only in part (data lost to damage or a cut: the summary's data_loss), or
        # whose streams cover less than [replay] partial_share of the flight (coverage.partial),
        # kept partial results: the row keeps them, flagged (never cached), and the batch exits 2
        bad = (getattr(rr, "write_error", None) or getattr(rr, "stopped", None)
               or ((summary or {}).get("coverage") or {}).get("partial")
               or _loss_reason(summary))
        status = "partial" if bad else "ok"
        cache.write_stamp(out, key, status=status, reason=one_line(bad) if bad else None,
                          extra={"log_sha256": log_sha, "files": written})
        return TaskResult(task.task_id, status,
                          reason=one_line(f"partial results: {bad}") if bad else None,
                          out_dir=str(out), summary=summary,
                          elapsed_s=time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001 - every failure becomes a row of the index
        return task.failed(error_reason(err), elapsed_s=time.perf_counter() - t0)


def _loss_reason(summary: Any) -> str | None:
    """"data loss: ..." from a summary that lists data lost to damage or a cut (its
    ``data_loss``, quadlog.errors.DataLoss), else None: such a row is partial, never ok."""
    lost = list((summary or {}).get("data_loss") or []) if isinstance(summary, dict) else []
    if not lost:
        return None
    more = f" (and {len(lost) - 1} more)" if len(lost) > 1 else ""
    return f"data loss: {lost[0]}{more}"


@dataclass(frozen=True)
class WhatifTask:
    """One closed-loop what-if of one log (a ``mode = "whatif"`` variant): ``config`` is the
    candidate, ``baseline_config`` the flown config (None: the log's /sim/config; without one
    the what-if fails unless ``config_base`` is "defaults"). Keyed ``<log>/<variant>/whatif``."""

    task_id: str
    log_path: str
    config: Config
    out_dir: str
    baseline_config: Config | None = None
    estimator: str = "replayed-error"
    profile: str = "auto"
    keep: tuple[str, ...] = ("summary.json", "report.html", "traces.parquet", "replay.mcap")
    force: bool = False
    vision_workers: int | None = None  # unused; for the batch's uniform handling of tasks
    rate_hz: float | None = None
    #: the what-if's config_base: "defaults" lets a log without a flown config fly the
    #: defaults as an assumed baseline
    config_base: str = "flown"

    @property
    def state_source(self) -> str:
        return "whatif"

    def failed(self, reason: str, elapsed_s: float = 0.0) -> TaskResult:
        return TaskResult(self.task_id, "failed", one_line(reason), out_dir=self.out_dir,
                          elapsed_s=elapsed_s)


def run_whatif_task(task: WhatifTask, inputs: Callable[[], Any] | None = None
                    ) -> TaskResult:
    """The what-if of ``task`` unless its outputs are up to date (the cache key covers the
    log, both configs, the estimator and the kept files). Never raises for bad input. The
    result's summary is the index view of whatif.json (the candidate's figures, verdicts and
    the fidelity: :func:`quadlog.whatif.outputs.index_view`).

    ``inputs``: called (only when the what-if has to run) for the log's what-if inputs read
    and reconstructed once (:func:`quadlog.whatif.prepare.prepare`), shared with the other
    variants of a :class:`WhatifGroupTask`, with the baseline re-flight flown on them."""
    import json

    from quadlog.batch.pipeline import WHATIF_FILES

    t0 = time.perf_counter()
    out = Path(task.out_dir)
    files = [WHATIF_FILES[k] for k in task.keep if k in WHATIF_FILES]
    try:
        unlink_planted(out)  # before the cache is read: a link is nobody's run folder
        key, log_sha = _whatif_key(task)
        from quadlog.whatif.outputs import index_view

        if not task.force and cache.is_up_to_date(out, key):
            doc = json.loads((out / "whatif.json").read_text())
            return TaskResult(task.task_id, "ok", cached=True, out_dir=str(out),
                              summary=index_view(doc), elapsed_s=time.perf_counter() - t0)
        cache.invalidate(out)
        _clear_outputs(out, list(WHATIF_FILES.values()))
        out.mkdir(parents=True, exist_ok=True)
        from quadlog.whatif import whatif

        name = task.task_id.split("/")[1] if task.task_id.count("/") == 2 else "candidate"
        try:
            shared = inputs() if inputs is not None else None
            r = whatif(task.log_path, candidates=[(name, task.config)],
                       baseline_config=task.baseline_config, config_base=task.config_base,
                       estimator=task.estimator,
                       out_dir=out, report="report.html" in task.keep,
                       overlay="replay.mcap" in task.keep,
                       traces="traces.parquet" in task.keep, workers=1, profile=task.profile,
                       inputs=shared)
        except BaseException as err:
            if not isinstance(err, Exception):
                raise
            cache.write_stamp(out, key, status="failed", reason=error_reason(err))
            raise
        doc = r.to_dict()
        written = [f for f in files if (out / f).exists()]
        # a file that could not be written or a run that could not be flown: partial, and
        # never cached as ok (the next batch re-runs it; "1 up to date" kept a broken run)
        failed = [x.name for x in r.runs if x.status == "failed"]
        why = "; ".join([*([r.write_error] if r.write_error else []),
                         *([f"run{'s' if len(failed) > 1 else ''} {', '.join(failed)} could "
                            "not be flown"] if failed else [])])
        status = "partial" if why else "ok"
        cache.write_stamp(out, key, status=status, reason=why or None,
                          extra={"log_sha256": log_sha, "files": written})
        return TaskResult(task.task_id, status, one_line(why) if why else None,
                          out_dir=str(out), summary=index_view(doc),
                          elapsed_s=time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001 - every failure becomes a row of the index
        return task.failed(error_reason(err), elapsed_s=time.perf_counter() - t0)


def _whatif_key(task: WhatifTask) -> tuple[str, str]:
    """(the cache key of ``task``'s outputs, the log's sha256); QuadlogError naming the log
    when it cannot be read."""

    try:
        log_sha = cache.hash_log(task.log_path)
    except FileNotFoundError:
        raise QuadlogError("no such file", path=task.log_path) from None
    except OSError as err:
        raise QuadlogError(f"cannot read: {err.strerror or err}", path=task.log_path) from None
    key = cache.run_key(log_sha, task.config, state_source=f"whatif/{task.estimator}/"
                        f"{_baseline_key(task)}/{task.config_base}", profile=task.profile,
                        rate_hz=None, keep=task.keep)
    return key, log_sha


def _baseline_key(task: WhatifTask) -> str:
    """The baseline config of ``task`` as text: "flown" (the log's own), else its
    result-relevant keys as sorted JSON."""
    import json

    return ("flown" if task.baseline_config is None
            else json.dumps(cache.result_config_dict(task.baseline_config), sort_keys=True))


@dataclass(frozen=True)
class GroupResult:
    """What a :class:`WhatifGroupTask` returns: one TaskResult per variant, in its order;
    ``status`` the worst of theirs (for the progress bar)."""

    task_id: str
    status: str
    results: tuple[TaskResult, ...]


@dataclass(frozen=True)
class WhatifGroupTask:
    """The what-if variants of one log that share the baseline: the same log, baseline
    config, config base, estimator and profile (:func:`whatif_group_key`). Run by
    :func:`run_whatif_group`: the log read and reconstructed once, the baseline flown once
    for every variant that has to run, each variant's folder, cache entry and row its own."""

    task_id: str
    tasks: tuple[WhatifTask, ...]

    def failed(self, reason: str, elapsed_s: float = 0.0) -> GroupResult:
        return GroupResult(self.task_id, "failed",
                           tuple(t.failed(reason, elapsed_s) for t in self.tasks))


def whatif_group_key(task: WhatifTask) -> tuple[str, ...]:
    """What the variants sharing one baseline re-flight have in common: the log, the baseline
    config, the config base, the estimator asked for and the reader profile (the what-if
    reconstructs with the baseline config, on the same window, and flies the baseline with
    the estimator: auto's choice, made per what-if, is matched again when it is flown)."""
    return (os.path.normpath(task.log_path), _baseline_key(task), task.config_base,
            task.estimator, task.profile)


def group_whatif_tasks(tasks: Sequence[Any]) -> list[Any]:
    """``tasks`` with the what-if tasks of :func:`whatif_group_key` merged into one
    :class:`WhatifGroupTask` each (at the place of the group's first), the others as they
    are; a group of one stays a WhatifTask."""
    groups: dict[tuple[str, ...], list[WhatifTask]] = {}
    for t in tasks:
        if isinstance(t, WhatifTask):
            groups.setdefault(whatif_group_key(t), []).append(t)
    out: list[Any] = []
    seen: set[tuple[str, ...]] = set()
    for t in tasks:
        if not isinstance(t, WhatifTask):
            out.append(t)
            continue
        k = whatif_group_key(t)
        if k in seen:
            continue
        seen.add(k)
        members = groups[k]
        out.append(members[0] if len(members) == 1 else WhatifGroupTask(
            task_id=f"{members[0].task_id} (+{len(members) - 1} sharing its baseline)",
            tasks=tuple(members)))
    return out


def run_whatif_group(group: WhatifGroupTask) -> GroupResult:
    """Each variant of ``group`` as :func:`run_whatif_task` runs it alone (its cache entry
    checked on its own: an up-to-date variant is skipped), with the log read and
    reconstructed once, when the first variant that has to run asks for it, and the baseline
    flown once (:func:`quadlog.whatif.prepare.prepare`). A variant that fails never marks
    the others; when the log cannot be read or reconstructed, every variant that had to run
    fails with that reason, as each alone would."""
    box: dict[str, Any] = {}
    t0 = group.tasks[0]

    def inputs() -> Any:
        if "err" in box:
            raise box["err"]
        if "in" not in box:
            from quadlog.whatif.prepare import prepare

            try:
                box["in"] = prepare(t0.log_path, t0.baseline_config, profile=t0.profile,
                                    config_base=t0.config_base)
            except Exception as err:
                box["err"] = err
                raise
        return box["in"]

    results = tuple(run_whatif_task(t, inputs=inputs) for t in group.tasks)
    order = ("ok", "partial", "failed")
    worst = max((r.status for r in results), key=lambda s: order.index(s) if s in order else 2)
    return GroupResult(group.task_id, worst, results)


def run_task(task: Any) -> TaskResult:
    """The batch's task function: a what-if, a group of what-ifs sharing the baseline or a
    replay, by the task's type."""
    if isinstance(task, WhatifGroupTask):
        return run_whatif_group(task)  # type: ignore[return-value]
    if isinstance(task, WhatifTask):
        return run_whatif_task(task)
    return run_replay_task(task)


def run_simulate_task(task: SimulateTask) -> TaskResult:
    """``quadlog simulate`` in a subprocess: the simulator's CLI is its contract, and a crash in
    it cannot take the worker down. Skipped when the log exists with the same arguments."""
    import hashlib
    import json

    from quadlog import __version__

    t0 = time.perf_counter()
    out = Path(task.out_path)
    stamp = out.parent / (out.name + ".sim.json")
    # --force: the simulator refuses to overwrite; this task only reaches it when the log is
    # missing or out of date.  --quiet: no progress bar from the subprocess.
    argv = [sys.executable, "-m", "quadlog", "simulate", task.scenario, "--out", str(out),
            *task.args, "--force", "--quiet"]
    key = hashlib.sha256(json.dumps(
        {"args": [task.scenario, *task.args], "scenario": task.scenario_digest,
         "quadlog_version": __version__}, sort_keys=True).encode()).hexdigest()
    try:
        if not task.force and out.exists():
            try:
                if json.loads(stamp.read_text()).get("key") == key:
                    return TaskResult(task.task_id, "ok", cached=True, out_dir=str(out),
                                      elapsed_s=time.perf_counter() - t0)
            except (OSError, ValueError):
                pass
        out.parent.mkdir(parents=True, exist_ok=True)
        stamp.unlink(missing_ok=True)
        proc = subprocess.run(argv, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            msg = lines[-1] if lines else f"exit code {proc.returncode}"
            if msg.startswith("quadlog: error: "):
                msg = msg[len("quadlog: error: "):]
            raise QuadlogError(f"simulate {task.scenario} failed: {msg}")
        stamp.write_text(json.dumps({"key": key, "argv": argv[3:]}, indent=1))
        if not out.exists():
            raise QuadlogError(f"simulate {task.scenario} exited 0 but wrote no log", path=out)
        return TaskResult(task.task_id, "ok", out_dir=str(out),
                          elapsed_s=time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001
        return task.failed(error_reason(err), elapsed_s=time.perf_counter() - t0)




#: what a task's summary may hold: plain JSON data, this deep at most
_MAX_DEPTH = 12


def _plain_json(x: Any, depth: int = 0) -> bool:
    if depth > _MAX_DEPTH:
        return False
    if x is None or isinstance(x, (bool, int, float, str)):
        return True
    if isinstance(x, list):
        return all(_plain_json(v, depth + 1) for v in x)
    if isinstance(x, dict):
        return all(isinstance(k, str) and _plain_json(v, depth + 1) for k, v in x.items())
    return False


def validate_result(res: Any, task: Any) -> TaskResult:
    """A task's result as returned by a (Dask) worker, checked before use: a TaskResult of
    this task, with a known status, a one-line reason, its own output folder and a summary of
    plain JSON data. Anything else becomes a failed result saying so. (This does not make an
    untrusted cluster safe: the client has unpickled the result already; docs/batch.md
    "Trust".) A group's result is checked member by member against its tasks."""
    if isinstance(task, WhatifGroupTask):
        if (type(res) is not GroupResult or res.task_id != task.task_id
                or not isinstance(res.results, tuple)
                or len(res.results) != len(task.tasks)):
            return task.failed("the Dask worker returned an invalid result: not this "
                               "group's results")  # type: ignore[return-value]
        members = tuple(validate_result(r, t)
                        for r, t in zip(res.results, task.tasks, strict=True))
        return GroupResult(task.task_id, res.status, members)  # type: ignore[return-value]
    why = None
    if type(res) is not TaskResult:
        why = f"a {type(res).__name__}, not a TaskResult"
    elif res.task_id != task.task_id:
        why = f"the result of another task ({res.task_id!r})"
    elif res.status not in ("ok", "partial", "failed"):
        why = f"an unknown status {res.status!r}"
    elif res.reason is not None and (not isinstance(res.reason, str) or "\n" in res.reason
                                     or len(res.reason) > 2000):
        why = "a reason that is not one line of text"
    elif not isinstance(res.cached, bool) or not isinstance(res.elapsed_s, (int, float)):
        why = "bad cached/elapsed_s fields"
    elif res.out_dir is not None and os.path.normpath(str(res.out_dir)) != os.path.normpath(
            str(getattr(task, "out_dir", getattr(task, "out_path", res.out_dir)))):
        why = f"another output folder ({res.out_dir!r})"
    elif res.summary is not None and not (isinstance(res.summary, dict)
                                          and _plain_json(res.summary)):
        why = "a summary that is not plain JSON data"
    if why is None:
        return res
    out: TaskResult = task.failed(f"the Dask worker returned an invalid result: {why}")
    return out
