"""One executor for every parallel job of quadlog: local processes, or an existing Dask cluster.

``run_tasks(tasks, task_fn, ...)`` runs a picklable top-level ``task_fn`` over picklable task
specs, each with a ``task_id`` and a ``failed(reason)`` method that turns a failure into that
task's result; it returns the results in task order. The task function never raises for bad
input (every failure becomes a result with a one-line reason); the executor adds the failures a
task cannot report itself (a worker process that crashed, a Dask worker that was lost), so one
task never stops the others.

Used by the batch (:mod:`quadlog.batch.executor`: one replay per log x variant x source) and by
the what-if replay (:mod:`quadlog.whatif.api`: one re-flight per candidate). It imports neither,
so the layering stays one-way (batch may import whatif, whatif never imports batch).

Local processes use ``concurrent.futures.ProcessPoolExecutor`` with the ``forkserver`` context
(``spawn`` where it does not exist; both safe with threads and C extensions in the parent); one
process per core by default. With a scheduler address (``tcp://host:8786``) the same task
function runs on a Dask cluster through ``dask.distributed.Client`` (imported only then).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from quadlog._warn import runtime_warnings_to
from quadlog.errors import QuadlogError, UsageError

#: start method of local workers. forkserver (POSIX): one clean single-threaded server process
#: imports the modules named by ``preload`` once and forks each worker from it, so a worker
#: starts in milliseconds instead of re-importing numpy/pandas/pyarrow; spawn elsewhere. Both
#: are safe with threads in the parent (plain fork is not).
MP_CONTEXT = os.environ.get(
    "QUADLOG_MP_CONTEXT",
    "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn")
#: modules the forkserver imports by default (a caller passes its own task module too)
PRELOAD = ("quadlog.replay", "quadlog.report", "quadlog.bagio")
#: how long to wait for a Dask scheduler before giving up [s]
DASK_CONNECT_TIMEOUT_S = 10.0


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



class WorkerWarning(RuntimeWarning):
    """A RuntimeWarning (numpy's division by zero, invalid value, overflow) a worker process
    raised while it ran a task, raised again in this process once per message and place with
    how many times the worker saw it (``count``), so that the command reports it as its own
    (quadlog.cli.main: one "quadlog: warning: ... (at place, N times)" line), not the worker
    printing Python's two-line text on stderr."""

    def __init__(self, message: str, count: int = 1) -> None:
        super().__init__(message)
        self.count = count


@dataclass
class _Captured:
    """What :func:`_call_capturing` returns from a worker: the task's result and the
    RuntimeWarnings it raised, as (message, file, line, count)."""

    result: Any
    warnings: list[tuple[str, str, int, int]]


def _call_capturing(task_fn: Callable[[Any], Any], task: Any) -> _Captured:
    """Run ``task_fn(task)`` in a worker with its RuntimeWarnings counted instead of printed
    (the worker's stderr is the terminal's; its lines would land among the progress bar)."""
    seen: dict[tuple[str, str, int], int] = {}

    def count(msg: str, filename: str, lineno: int, n: int) -> None:
        seen[(msg, filename, lineno)] = seen.get((msg, filename, lineno), 0) + n

    with runtime_warnings_to(count):
        res = task_fn(task)
    return _Captured(res, [(m, f, n, c) for (m, f, n), c in seen.items()])


def _unwrap(res: Any) -> Any:
    """The task's result from a worker's :class:`_Captured`, its warnings raised here as
    :class:`WorkerWarning` (a malformed entry, from a Dask worker, is dropped)."""
    if not isinstance(res, _Captured):
        return res
    import warnings

    for entry in res.warnings if isinstance(res.warnings, list) else []:
        try:
            msg, filename, lineno, count = entry
            warnings.warn_explicit(WorkerWarning(str(msg), int(count)), WorkerWarning,
                                   str(filename), int(lineno))
        except (TypeError, ValueError):
            continue
    return res.result


def default_workers() -> int:
    """One worker per usable core."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def open_task_bar(label: str, total: int, note: str = "") -> tuple[Any, Any]:
    """An entered rich progress bar on stderr with one task of ``total`` steps and a ``note``
    field (description, bar, done of total, elapsed, remaining, note): (bar, task id). The
    caller updates the task and exits the bar."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[note]}"),
                   console=Console(stderr=True))
    bar.__enter__()
    return bar, bar.add_task(label, total=total, note=note)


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
            self._bar, self._tid = open_task_bar(self.label, self.total)
        return self

    def advance(self, res: Any) -> None:
        if self._bar is not None:
            from rich.markup import escape

            note = "" if res.status == "ok" else f"[red]{escape(str(res.status))}: " \
                f"{escape(str(res.task_id))}"
            self._bar.update(self._tid, advance=1, note=note)

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


def progress_bar(total: int, label: str, enabled: bool) -> _Progress:
    """A progress bar over ``total`` tasks (a context manager; ``advance(result)`` counts one,
    noting a result whose ``status`` is not "ok"); nothing is drawn unless ``enabled``."""
    return _Progress(total, label, enabled)


def run_tasks(tasks: Sequence[Any], task_fn: Callable[[Any], Any], *,
              workers: int = 0, scheduler: str | None = None, progress: bool = False,
              label: str = "tasks", preload: Sequence[str] = PRELOAD, security: Any = None,
              validate: Callable[[Any, Any], Any] | None = None,
              bar: Any = None) -> list[Any]:
    """Run ``task_fn`` over ``tasks`` and return the results in task order.

    ``workers`` local processes (0: one per core; capped at the number of tasks), or the Dask
    cluster at ``scheduler`` when given. ``task_fn`` must be a picklable top-level function;
    each result has the task's ``task_id`` and, for the progress bar, a ``status`` ("ok" or
    not). ``preload``: modules the forkserver imports once (the task function's own first).
    ``security``: the Dask client's TLS settings (:func:`connect_dask`); ``validate(result,
    task)``: checks what a Dask worker returned before it is used (the cluster is a trust
    boundary), returning the result or a failed one. ``bar``: an open :func:`progress_bar`
    to advance instead of a new one (``progress`` and ``label`` are then unused): a caller
    that runs some of its tasks itself counts them on the same bar.
    """
    if not tasks:
        return []
    with contextlib.nullcontext(bar) if bar is not None else \
            _Progress(len(tasks), label, progress) as bar:
        if scheduler:
            results = _run_dask(tasks, task_fn, scheduler, bar, security, validate)
        else:
            n = workers or default_workers()
            results = _run_local(tasks, task_fn, max(1, min(n, len(tasks))), bar, preload)
    return [results[t.task_id] for t in tasks]


#: thread pools of numerical libraries, one thread each in a worker (as Dask's nanny does):
#: parallelism is across tasks, and N workers x N BLAS threads on N cores thrash
_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


@contextlib.contextmanager
def _worker_env() -> Iterator[None]:
    """Environment inherited by spawned workers: one thread per numerical library, unless the
    user set the variable; and PYTHONSAFEPATH=1 (Python >= 3.11), so that the forkserver, which
    starts as ``python -c ...``, does not put the working directory first on its sys.path: a
    ``quadlog/`` folder there (the checkout's parent folder, say) would otherwise shadow the
    installed package in every worker (an editable install is found by a meta-path finder that
    comes after the namespace portion in the working directory)."""
    added = [k for k in (*_THREAD_ENV, "PYTHONSAFEPATH") if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _probe() -> tuple[str, str]:
    """What a worker imported: quadlog's version and the folder it came from."""
    import quadlog

    return quadlog.__version__, os.path.dirname(os.path.abspath(quadlog.__file__ or ""))


_DIAGNOSE = """
import sys
import quadlog
if getattr(quadlog, "__file__", None) is None:
    sys.stderr.write("'quadlog' resolves to the folder " + ", ".join(quadlog.__path__)
                     + " (not the installed package): run from another folder\\n")
    sys.exit(3)
for name in sys.argv[1:]:
    __import__(name)
"""


def _start_failure(preload: Sequence[str]) -> str:
    """Why a worker process could not start: what an interpreter started the way the forkserver
    starts (``python -c``: same executable, environment and folder) prints when it imports quadlog
    and the modules the workers preload."""
    import subprocess
    import sys

    try:
        r = subprocess.run([sys.executable, "-c", _DIAGNOSE, *preload], capture_output=True,
                           text=True, timeout=120, env=dict(os.environ))
    except (OSError, subprocess.SubprocessError) as err:
        return f"{type(err).__name__}: {err}"
    lines = [ln.strip() for ln in r.stderr.splitlines() if ln.strip()]
    if lines:
        return lines[-1]
    return ("a worker exited at start, although its imports succeed when rerun here: a main "
            "module that starts quadlog's workers outside an `if __name__ == '__main__':` block "
            "runs again in every worker")


def _shadowing_folder() -> str | None:
    """The working directory's ``quadlog`` folder or module when the workers would import it
    instead of this process's package: the forkserver's sys.path starts with the working
    directory unless PYTHONSAFEPATH is non-empty (:func:`_worker_env` sets it; a user may have
    set it empty)."""
    if os.environ.get("PYTHONSAFEPATH") or MP_CONTEXT != "forkserver":
        return None
    import quadlog

    ours = os.path.realpath(os.path.dirname(quadlog.__file__ or ""))
    for cand in ("quadlog", "quadlog.py"):
        p = os.path.join(os.getcwd(), cand)
        if os.path.exists(p) and os.path.realpath(p) != ours:
            return p
    return None


def _check_workers(pool: ProcessPoolExecutor, preload: Sequence[str]) -> None:
    """Fail the run with one line (UsageError, exit 2) when the worker processes cannot start or
    import another quadlog than this process: every task would fail with the same cause. The
    known cause is checked before any worker starts (a worker that dies at start prints its
    traceback on the terminal); a probe task catches the rest."""
    shadow = _shadowing_folder()
    if shadow is not None:
        raise UsageError(f"the worker processes cannot start: they would import {shadow} as "
                         "quadlog (PYTHONSAFEPATH is set empty): run from another folder or "
                         "unset PYTHONSAFEPATH")
    try:
        theirs = pool.submit(_probe).result()
    except BrokenProcessPool:
        raise UsageError("the worker processes cannot start: "
                         f"{one_line(_start_failure(preload))}") from None
    ours = _probe()
    if theirs != ours:
        raise UsageError(f"the worker processes import quadlog {theirs[0]} from {theirs[1]}, "
                         f"this process {ours[0]} from {ours[1]}: run from another folder or "
                         "reinstall quadlog")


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


def _run_local(tasks: Sequence[Any], task_fn: Callable[[Any], Any], n: int,
               bar: _Progress, preload: Sequence[str] = PRELOAD) -> dict[str, Any]:
    ctx = multiprocessing.get_context(MP_CONTEXT)
    if MP_CONTEXT == "forkserver":
        ctx.set_forkserver_preload(_importable(preload))
    results: dict[str, Any] = {}
    orphans: list[Any] = []
    with _worker_env():
        return _run_local_pool(tasks, task_fn, n, bar, ctx, results, orphans, preload)


def _run_local_pool(tasks: Sequence[Any], task_fn: Callable[[Any], Any], n: int,
                    bar: _Progress, ctx: Any, results: dict[str, Any],
                    orphans: list[Any], preload: Sequence[str] = PRELOAD) -> dict[str, Any]:
    # spawn starts every worker at the first submit, inside _worker_env
    with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
        _check_workers(pool, preload)
        _drain(pool, tasks, task_fn, bar, results, orphans)
    _rerun_orphans(orphans, task_fn, ctx, bar, results)
    return results


def _drain(pool: ProcessPoolExecutor, tasks: Sequence[Any], task_fn: Callable[[Any], Any],
           bar: Any, results: dict[str, Any], orphans: list[Any]) -> None:
    """Submit ``tasks`` to ``pool`` and collect each result as it comes (a failure a task
    cannot report itself becomes its failed result; those a crashed worker took down go to
    ``orphans``)."""
    pending = {pool.submit(_call_capturing, task_fn, t): t for t in tasks}
    while pending:
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        for fut in done:
            t = pending.pop(fut)
            try:
                res = _unwrap(fut.result())
            except BrokenProcessPool:
                orphans.append(t)  # a worker died; which task killed it is not known yet
                continue
            except Exception as err:  # noqa: BLE001 - e.g. the result did not pickle
                res = t.failed(error_reason(err))
            results[t.task_id] = res
            bar.advance(res)


def _rerun_orphans(orphans: list[Any], task_fn: Callable[[Any], Any], ctx: Any, bar: Any,
                   results: dict[str, Any]) -> None:
    # A crashed worker breaks the whole pool. Rerun the tasks it took down one at a time, each in
    # its own process, so that only the task that crashes is marked failed.
    for t in orphans:
        with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as solo:
            try:
                res = _unwrap(solo.submit(_call_capturing, task_fn, t).result())
            except BrokenProcessPool:
                res = t.failed("the worker process died (crash or out of memory) on this task")
            except Exception as err:  # noqa: BLE001
                res = t.failed(error_reason(err))
        results[t.task_id] = res
        bar.advance(res)


class TaskPool:
    """Workers kept open across several rounds of tasks (an optimiser's batches, which
    depend on the results of the batch before): ``workers`` local processes started once, or
    one client of the Dask cluster at ``scheduler``. ``run(tasks, task_fn, bar)`` is
    :func:`run_tasks` on them (results in task order, every failure a task's result; a worker
    crash reruns the tasks it took down one at a time, then the pool is started afresh).
    ``workers=1`` without a scheduler runs each task in this process. A context manager."""

    def __init__(self, workers: int = 0, scheduler: str | None = None, *,
                 preload: Sequence[str] = PRELOAD, security: Any = None,
                 validate: Callable[[Any, Any], Any] | None = None) -> None:
        self.workers = workers or default_workers()
        self.scheduler = scheduler
        self.preload = tuple(preload)
        self.security = security
        self.validate = validate
        self._pool: ProcessPoolExecutor | None = None
        self._client: Any = None
        self._ctx: Any = None
        self._env: contextlib.ExitStack | None = None

    def __enter__(self) -> TaskPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._env is not None:
            self._env.close()
            self._env = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def _local(self) -> ProcessPoolExecutor:
        if self._pool is None:
            if self._ctx is None:
                self._ctx = multiprocessing.get_context(MP_CONTEXT)
                if MP_CONTEXT == "forkserver":
                    self._ctx.set_forkserver_preload(_importable(self.preload))
            if self._env is None:
                self._env = contextlib.ExitStack()
                self._env.enter_context(_worker_env())
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx)
            _check_workers(self._pool, self.preload)
        return self._pool

    def run(self, tasks: Sequence[Any], task_fn: Callable[[Any], Any],
            bar: Any = None) -> list[Any]:
        if not tasks:
            return []
        bar = bar if bar is not None else _Progress(len(tasks), "tasks", False)
        results: dict[str, Any] = {}
        if self.scheduler:
            results = self._run_dask(tasks, task_fn, bar)
        elif self.workers == 1:
            for t in tasks:
                try:
                    results[t.task_id] = task_fn(t)
                except Exception as err:  # noqa: BLE001 - a task function that raised
                    results[t.task_id] = t.failed(error_reason(err))
                bar.advance(results[t.task_id])
        else:
            orphans: list[Any] = []
            _drain(self._local(), tasks, task_fn, bar, results, orphans)
            if orphans:  # the pool is broken: close it, rerun, start afresh next round
                assert self._pool is not None
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
                _rerun_orphans(orphans, task_fn, self._ctx, bar, results)
        return [results[t.task_id] for t in tasks]

    def _run_dask(self, tasks: Sequence[Any], task_fn: Callable[[Any], Any],
                  bar: Any) -> dict[str, Any]:
        from dask.distributed import as_completed

        assert self.scheduler is not None
        if self._client is None:
            self._client = connect_dask(self.scheduler, self.security)
            _check_dask_workers(self._client, self.scheduler)
        return _collect_dask(self._client, tasks, task_fn, bar, self.validate, as_completed)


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
    if scheduler.startswith("tls://") and security is None and not _dask_tls_configured():
        raise UsageError(f"the Dask scheduler {scheduler} speaks TLS: give --tls-ca-file, "
                         "--tls-cert and --tls-key (or set distributed.comm.tls.* in Dask's "
                         "configuration)")
    kw = {} if security is None else {"security": security}
    # built in two steps so that a client whose connection failed is marked closed here:
    # otherwise its __del__ closes it again at exit (a 20 s wait for a loop that never ran,
    # then "Exception ignored in: Client.__del__" and a traceback on stderr)
    client = Client.__new__(Client)
    try:
        client.__init__(scheduler, timeout=f"{DASK_CONNECT_TIMEOUT_S}s",  # type: ignore[misc]
                        set_as_default=False, **kw)
    except Exception as err:  # noqa: BLE001 - any failure to connect is the address's fault
        _discard_client(client)
        raise UsageError(f"cannot connect to the Dask scheduler {scheduler}: "
                         f"{one_line(str(err)) or type(err).__name__}") from None
    return client


def _dask_tls_configured() -> bool:
    """Dask's own configuration names a client certificate or a CA (distributed.comm.tls)."""
    import dask

    return any(dask.config.get(f"distributed.comm.tls.{k}", default=None)
               for k in ("ca-file", "client.cert", "client.key"))


def _discard_client(client: Any) -> None:
    """Stop what a half-built Client started and make its later close() a no-op."""
    import contextlib

    with contextlib.suppress(Exception):
        client.status = "closed"
    with contextlib.suppress(Exception):
        client._loop_runner.stop()


def _check_dask_workers(client: Any, scheduler: str) -> None:
    """Every Dask worker runs this process's quadlog version, checked before work is sent; a
    mismatch or a worker that cannot import quadlog is a UsageError (exit 2) naming it."""
    import quadlog

    try:
        theirs = client.run(_probe)
    except Exception as err:  # noqa: BLE001 - an unpicklable probe, a worker without quadlog
        raise UsageError(f"the Dask workers at {scheduler} cannot run quadlog: "
                         f"{error_reason(err)}") from None
    if not theirs:
        raise UsageError(f"the Dask scheduler {scheduler} has no workers")
    wrong = sorted(f"{addr} has {v[0]}" for addr, v in theirs.items()
                   if v[0] != quadlog.__version__)
    if wrong:
        raise UsageError(f"the Dask workers at {scheduler} run another quadlog than this "
                         f"process ({quadlog.__version__}): {', '.join(wrong)}")


def _run_dask(tasks: Sequence[Any], task_fn: Callable[[Any], Any], scheduler: str,
              bar: _Progress, security: Any = None,
              validate: Callable[[Any, Any], Any] | None = None) -> dict[str, Any]:
    from dask.distributed import as_completed

    client = connect_dask(scheduler, security)
    try:
        _check_dask_workers(client, scheduler)
        return _collect_dask(client, tasks, task_fn, bar, validate, as_completed)
    finally:
        client.close()


def _collect_dask(client: Any, tasks: Sequence[Any], task_fn: Callable[[Any], Any], bar: Any,
                  validate: Callable[[Any, Any], Any] | None, as_completed: Any
                  ) -> dict[str, Any]:
    results: dict[str, Any] = {}
    # pure=False: a rerun must run again (the cache decides what to skip, not Dask)
    futures = client.map(_call_capturing, [task_fn] * len(tasks), list(tasks), pure=False,
                         key=[f"quadlog-{t.task_id}-{os.getpid()}-{time.time_ns()}"
                              for t in tasks])
    by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
    for fut in as_completed(futures, loop=client.loop):
        t = by_key[fut.key]
        try:
            res = _unwrap(fut.result())
            if validate is not None:
                res = validate(res, t)
        except Exception as err:  # noqa: BLE001 - KilledWorker, a lost connection, ...
            res = t.failed(f"the Dask task failed: {error_reason(err)}")
        results[t.task_id] = res
        bar.advance(res)
    return results
