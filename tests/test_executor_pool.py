"""quadlog.executor.TaskPool: one pool kept open across rounds of tasks (tune's optimiser
batches): results in task order, the same worker processes round after round, a crashed worker
failing only its task and the next round running on a fresh pool, and in-process with one
worker."""

from __future__ import annotations

import os
from dataclasses import dataclass

import pytest

from quadlog.executor import TaskPool


@dataclass
class Out:
    task_id: str
    status: str
    value: int | None = None
    pid: int | None = None
    reason: str | None = None


@dataclass(frozen=True)
class Task:
    task_id: str
    x: int
    crash: bool = False

    def failed(self, reason: str, elapsed_s: float = 0.0) -> Out:
        return Out(self.task_id, "failed", reason=reason)


def square(t: Task) -> Out:
    if t.crash:
        os._exit(17)  # a segfault in a C extension, as far as the pool can tell
    return Out(t.task_id, "ok", t.x * t.x, os.getpid())


def test_rounds_share_one_pool_and_keep_the_order():
    with TaskPool(2, preload=()) as pool:
        r1 = pool.run([Task(f"a{i}", i) for i in range(6)], square)
        r2 = pool.run([Task(f"b{i}", i) for i in range(6)], square)
    assert [r.value for r in r1] == [i * i for i in range(6)] == [r.value for r in r2]
    pids = {r.pid for r in r1} | {r.pid for r in r2}
    assert os.getpid() not in pids and len(pids) <= 2  # the same two workers both rounds


def test_a_crash_fails_its_task_only_and_the_next_round_runs():
    with TaskPool(2, preload=()) as pool:
        r1 = pool.run([Task("ok1", 2), Task("boom", 3, crash=True), Task("ok2", 4)], square)
        r2 = pool.run([Task("after", 5)], square)
    st = {r.task_id: (r.status, r.value) for r in r1}
    assert st["ok1"] == ("ok", 4) and st["ok2"] == ("ok", 16)
    assert st["boom"][0] == "failed"
    assert "worker process died" in next(r.reason for r in r1 if r.task_id == "boom")
    assert (r2[0].status, r2[0].value) == ("ok", 25)


def test_one_worker_runs_in_this_process():
    with TaskPool(1) as pool:
        (r,) = pool.run([Task("x", 3)], square)
    assert r.value == 9 and r.pid == os.getpid()


@pytest.mark.slow
def test_rounds_on_a_dask_cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", protocol="tcp",
                                  dashboard_address=None) as cluster:
        with TaskPool(0, cluster.scheduler_address) as pool:
            r1 = pool.run([Task(f"a{i}", i) for i in range(3)], square)
            r2 = pool.run([Task(f"b{i}", i + 3) for i in range(3)], square)
    assert [r.value for r in r1 + r2] == [i * i for i in range(6)]
