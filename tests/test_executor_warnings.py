"""numpy's RuntimeWarnings raised inside the worker processes (batch, whatif, tune) become
quadlog's warning lines, as those of the main process do.

Finding: a numpy warning raised in a worker of the process pool printed Python's two-line
warning text on stderr (among the progress bar), and the command's own warning lines never
named it: only the main process's RuntimeWarnings were captured.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadlog.cli.main import _runtime_warnings_as_lines
from quadlog.executor import TaskPool, run_tasks


@dataclass
class Out:
    task_id: str
    status: str
    value: float | None = None
    reason: str | None = None


@dataclass(frozen=True)
class Task:
    task_id: str
    n: int

    def failed(self, reason: str, elapsed_s: float = 0.0) -> Out:
        return Out(self.task_id, "failed", reason=reason)


def log_of_zero(t: Task) -> Out:
    v = 0.0
    for _ in range(t.n):
        v = float(np.log(np.zeros(1))[0])  # divide by zero encountered in log
    return Out(t.task_id, "ok", v)


#: the line of the np.log call above
LINE = log_of_zero.__code__.co_firstlineno + 3


def test_a_workers_numpy_warning_is_a_quadlog_line(capfd):
    tasks = [Task("a", 2), Task("b", 3), Task("c", 1)]
    with _runtime_warnings_as_lines():
        res = run_tasks(tasks, log_of_zero, workers=2, preload=())
    assert [r.status for r in res] == ["ok"] * 3 and res[0].value == -np.inf
    err = capfd.readouterr().err
    assert "RuntimeWarning" not in err and "np.log" not in err, err
    # one line for the place, counting the workers' six warnings
    lines = [ln for ln in err.splitlines() if ln.startswith("quadlog: warning:")]
    assert lines == [f"quadlog: warning: divide by zero encountered in log (at "
                     f"tests/test_executor_warnings.py:{LINE}, 6 times)"], err


def test_a_kept_pool_reports_them_too(capfd):
    with _runtime_warnings_as_lines(), TaskPool(2, preload=()) as pool:
        pool.run([Task("a", 1), Task("b", 1)], log_of_zero)
    err = capfd.readouterr().err
    assert "RuntimeWarning" not in err
    assert f"test_executor_warnings.py:{LINE}, 2 times)" in err, err
