"""Run batch tasks in local processes or on an existing Dask distributed cluster.

A task is a picklable spec (:class:`ReplayTask`, :class:`SimulateTask`) and a top-level function
that turns it into a result and never raises for a bad log: every failure becomes a result with a
one-line reason. The executor adds the failures a task cannot report itself (a worker process that
crashed, a Dask worker that was lost), so one log never stops the others.

Local processes use ``concurrent.futures.ProcessPoolExecutor`` with the ``forkserver`` context
(``spawn`` where it does not exist; both safe with threads and C extensions in the parent); one
process per core by default. With a
scheduler address (``tcp://host:8786``) the same task function runs on a Dask cluster through
``dask.distributed.Client`` (imported only then).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quadlog.batch import cache
from quadlog.config import Config
from quadlog.errors import QuadlogError, UsageError

#: start method of local workers. forkserver (POSIX): one clean single-threaded server process
#: imports the replay stack once (PRELOAD) and forks each worker from it, so a worker starts in
#: milliseconds instead of re-importing numpy/pandas/pyarrow; spawn elsewhere. Both are safe
#: with threads in the parent (plain fork is not).
MP_CONTEXT = os.environ.get(
    "QUADLOG_MP_CONTEXT",
    "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn")
PRELOAD = ("quadlog.batch.executor", "quadlog.replay", "quadlog.report", "quadlog.bagio")
#: how long to wait for a Dask scheduler before giving up [s]
DASK_CONNECT_TIMEOUT_S = 10.0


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


def one_line(text: str) -> str:
    """The first non-empty line of a message (index cells and JUnit messages are one line)."""
    for line in str(text).splitlines():
        if line.strip():
            return line.strip()
    return str(text).strip() or "unknown error"


def error_reason(err: BaseException) -> str:
    """A failure's one-line reason: the QuadlogError message, or a labelled internal error."""
    if isinstance(err, QuadlogError):
        return one_line(str(err))
    return one_line(f"internal error: {type(err).__name__}: {err}")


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
        try:
            log_sha = cache.hash_log(task.log_path)
        except FileNotFoundError:
            raise QuadlogError("not found (no such file or folder, and no log matches it as "
                               "a pattern)", path=task.log_path) from None
        except OSError as err:
            raise QuadlogError(f"cannot read: {err.strerror or err}", path=task.log_path) from None
        key = cache.run_key(log_sha, task.config, state_source=task.state_source,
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
            from quadlog.replay import replay as replay_fn
        try:
            rr = replay_fn(task.log_path, config=cfg, state_source=task.state_source,
                           out_dir=out, profile=task.profile, rate_hz=task.rate_hz,
                           progress=False)
        except BaseException as err:
            if not isinstance(err, Exception):
                raise
            cache.write_stamp(out, key, status="failed", reason=error_reason(err))
            raise
        from quadlog.replay.outputs import drop_outputs

        drop_outputs(out, [n for n in OUTPUT_FILES if n not in task.keep])
        summary = _load_summary(out)
        written = [n for n in task.keep if (out / n).exists()]
        # a replay that stopped before the end of the log (or could not write a file) kept
        # partial results: the row keeps them, flagged, and the batch exits 2
        bad = getattr(rr, "write_error", None) or getattr(rr, "stopped", None)
        status = "partial" if bad else "ok"
        cache.write_stamp(out, key, status=status, reason=one_line(bad) if bad else None,
                          extra={"log_sha256": log_sha, "files": written})
        return TaskResult(task.task_id, status,
                          reason=one_line(f"partial results: {bad}") if bad else None,
                          out_dir=str(out), summary=summary,
                          elapsed_s=time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001 - every failure becomes a row of the index
        return task.failed(error_reason(err), elapsed_s=time.perf_counter() - t0)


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


# ---------------------------------------------------------------------------------------------
# executors


def default_workers() -> int:
    """One worker per usable core."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass
class _Progress:
    """A rich progress bar over tasks (or nothing)."""

    total: int
    label: str
    enabled: bool
    _bar: Any = field(default=None, init=False)
    _tid: Any = field(default=None, init=False)

    def __enter__(self) -> _Progress:
        if self.enabled and self.total:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                                 TextColumn("{task.fields[note]}"),
                                 console=Console(stderr=True))
            self._bar.__enter__()
            self._tid = self._bar.add_task(self.label, total=self.total, note="")
        return self

    def advance(self, res: TaskResult) -> None:
        if self._bar is not None:
            from rich.markup import escape

            note = "" if res.status == "ok" else f"[red]{res.status}: {escape(res.task_id)}"
            self._bar.update(self._tid, advance=1, note=note)

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


def run_tasks(tasks: Sequence[Any], task_fn: Callable[[Any], TaskResult], *,
              workers: int = 0, scheduler: str | None = None, progress: bool = False,
              label: str = "tasks", security: Any = None) -> list[TaskResult]:
    """Run ``task_fn`` over ``tasks`` and return the results in task order.

    ``workers`` local processes (0: one per core; capped at the number of tasks), or the Dask
    cluster at ``scheduler`` when given. ``task_fn`` must be a picklable top-level function.
    """
    if not tasks:
        return []
    with _Progress(len(tasks), label, progress) as bar:
        if scheduler:
            results = _run_dask(tasks, task_fn, scheduler, bar, security)
        else:
            n = workers or default_workers()
            results = _run_local(tasks, task_fn, max(1, min(n, len(tasks))), bar)
    return [results[t.task_id] for t in tasks]


#: thread pools of numerical libraries, one thread each in a worker (as Dask's nanny does):
#: parallelism is across tasks, and N workers x N BLAS threads on N cores thrash
_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


@contextlib.contextmanager
def _worker_env() -> Iterator[None]:
    """Environment inherited by spawned workers: one thread per numerical library, unless the
    user set the variable."""
    added = [k for k in _THREAD_ENV if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _importable(names: Sequence[str]) -> list[str]:
    """The modules that import cleanly here. The forkserver only survives ImportError in its
    preload; anything else (a broken module) must surface in the task, with its reason, instead
    of killing the server and with it every worker."""
    import importlib

    ok = []
    for n in names:
        try:
            importlib.import_module(n)
        except Exception:  # noqa: BLE001 - reported by the task that needs it
            continue
        ok.append(n)
    return ok


def _run_local(tasks: Sequence[Any], task_fn: Callable[[Any], TaskResult], n: int,
               bar: _Progress) -> dict[str, TaskResult]:
    ctx = multiprocessing.get_context(MP_CONTEXT)
    if MP_CONTEXT == "forkserver":
        ctx.set_forkserver_preload(_importable(PRELOAD))
    results: dict[str, TaskResult] = {}
    orphans: list[Any] = []
    with _worker_env():
        return _run_local_pool(tasks, task_fn, n, bar, ctx, results, orphans)


def _run_local_pool(tasks: Sequence[Any], task_fn: Callable[[Any], TaskResult], n: int,
                    bar: _Progress, ctx: Any, results: dict[str, TaskResult],
                    orphans: list[Any]) -> dict[str, TaskResult]:
    # spawn starts every worker at the first submit, inside _worker_env
    with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
        pending = {pool.submit(task_fn, t): t for t in tasks}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                t = pending.pop(fut)
                try:
                    res = fut.result()
                except BrokenProcessPool:
                    orphans.append(t)  # a worker died; which task killed it is not known yet
                    continue
                except Exception as err:  # noqa: BLE001 - e.g. the result did not pickle
                    res = t.failed(error_reason(err))
                results[t.task_id] = res
                bar.advance(res)
    # A crashed worker breaks the whole pool. Rerun the tasks it took down one at a time, each in
    # its own process, so that only the task that crashes is marked failed.
    for t in orphans:
        with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as solo:
            try:
                res = solo.submit(task_fn, t).result()
            except BrokenProcessPool:
                res = t.failed("the worker process died (crash or out of memory) on this task")
            except Exception as err:  # noqa: BLE001
                res = t.failed(error_reason(err))
        results[t.task_id] = res
        bar.advance(res)
    return results


def connect_dask(scheduler: str, security: Any = None) -> Any:
    """A ``dask.distributed.Client`` for ``scheduler``; UsageError (exit 2) when impossible.

    ``security``: a ``distributed.Security`` (TLS: ``tls://`` addresses), a dict of its
    arguments (``tls_ca_file``, ``tls_client_cert``, ``tls_client_key``), or None: Dask's own
    configuration (``distributed.comm.tls.*`` in its config files or DASK_* variables). The
    cluster is a trust boundary (docs/batch.md "Trust"): the client unpickles what it returns.
    """
    try:
        from dask.distributed import Client, Security
    except ImportError:
        raise UsageError("--scheduler needs dask.distributed, which is not installed: "
                         "pip install 'quadlog[dask]'") from None
    if isinstance(security, dict):
        try:
            security = Security(**security, require_encryption=True)
        except (OSError, ValueError, TypeError) as err:
            raise UsageError(f"bad TLS settings for the Dask client: {one_line(str(err))}"
                             ) from None
    kw = {} if security is None else {"security": security}
    try:
        return Client(scheduler, timeout=f"{DASK_CONNECT_TIMEOUT_S}s", set_as_default=False,
                      **kw)
    except (OSError, TimeoutError, ValueError, TypeError) as err:
        raise UsageError(f"cannot connect to the Dask scheduler {scheduler}: {one_line(str(err))}"
                         ) from None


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
    "Trust".)"""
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
    return task.failed(f"the Dask worker returned an invalid result: {why}")


def _run_dask(tasks: Sequence[Any], task_fn: Callable[[Any], TaskResult], scheduler: str,
              bar: _Progress, security: Any = None) -> dict[str, TaskResult]:
    from dask.distributed import as_completed

    client = connect_dask(scheduler, security)
    results: dict[str, TaskResult] = {}
    try:
        # pure=False: a rerun must run again (the cache decides what to skip, not Dask)
        futures = client.map(task_fn, list(tasks), pure=False,
                             key=[f"quadlog-{t.task_id}-{os.getpid()}-{time.time_ns()}"
                                  for t in tasks])
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        for fut in as_completed(futures, loop=client.loop):
            t = by_key[fut.key]
            try:
                res = validate_result(fut.result(), t)
            except Exception as err:  # noqa: BLE001 - KilledWorker, a lost connection, ...
                res = t.failed(f"the Dask task failed: {error_reason(err)}")
            results[t.task_id] = res
            bar.advance(res)
    finally:
        client.close()
    return results
