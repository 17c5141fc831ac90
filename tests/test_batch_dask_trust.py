"""The Dask path: the output folder is resolved on the client, the cluster is a trust boundary.

Findings: a relative ``--out`` was resolved in each worker's working directory (the client's
index pointed at files that did not exist); the client unpickles whatever the cluster returns
(a patched worker ran a shell command on the client). quadlog cannot make an untrusted cluster
safe, so it supports an authenticated one (Dask's TLS security, tested here on a local TLS
cluster), never takes a scheduler address from a pipeline file without a flag, and validates
what tasks return before use. All clusters here listen on the loopback address only.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest
from test_batch_executor import TASK

from quadlog.batch import load_pipeline, run_batch
from quadlog.batch.executor import ReplayTask, TaskResult, validate_result
from quadlog.cli.main import run
from quadlog.config import Config
from quadlog.errors import UsageError


def _logs(d: Path) -> Path:
    (d / "logs").mkdir(parents=True)
    (d / "logs" / "a.mcap").write_bytes(b"a" * 10)
    (d / "logs" / "b.mcap").write_bytes(b"b" * 20)
    p = d / "p.toml"
    p.write_text('logs = ["logs/*.mcap"]\n')
    return p


@pytest.mark.slow
def test_relative_out_is_resolved_on_the_client(tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    pipe = load_pipeline(_logs(tmp_path))
    workers_cwd = tmp_path / "elsewhere"
    workers_cwd.mkdir()
    monkeypatch.chdir(workers_cwd)  # the workers start here
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", protocol="tcp",
                                  dashboard_address=None) as cluster:
        client_cwd = tmp_path / "client"
        client_cwd.mkdir()
        monkeypatch.chdir(client_cwd)
        res = run_batch(pipe, scheduler=cluster.scheduler_address, task_fn=TASK,
                        out_dir=Path("rel_out"), force=True)
    assert res.n_failed == 0, [r.reason for r in res.results]
    idx = json.loads((client_cwd / "rel_out" / "index.json").read_text())
    for r in idx["rows"]:
        assert (client_cwd / "rel_out" / r["summary"]).is_file()
    assert not (workers_cwd / "rel_out").exists()


@pytest.mark.slow
def test_batch_on_a_local_tls_cluster(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    pytest.importorskip("cryptography")
    from distributed import Security

    pipe = load_pipeline(_logs(tmp_path))
    sec = Security.temporary()  # a self-signed CA and certificate, for this test only
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  host="127.0.0.1", protocol="tls", security=sec,
                                  dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        assert addr.startswith("tls://127.0.0.1")
        res = run_batch(pipe, scheduler=addr, task_fn=TASK, out_dir=tmp_path / "o",
                        security=sec, force=True)
        assert res.n_failed == 0, [r.reason for r in res.results]
        # without the client's certificate the cluster does not talk to it
        import quadlog.batch.executor as ex

        old, ex.DASK_CONNECT_TIMEOUT_S = ex.DASK_CONNECT_TIMEOUT_S, 2.0
        try:
            with pytest.raises(UsageError, match="speaks TLS: give --tls-ca-file"):
                run_batch(pipe, scheduler=addr, task_fn=TASK, out_dir=tmp_path / "o2")
            # nor with a certificate of another CA
            with pytest.raises(UsageError, match="cannot connect to the Dask scheduler"):
                run_batch(pipe, scheduler=addr, task_fn=TASK, out_dir=tmp_path / "o3",
                          security=Security.temporary())
        finally:
            ex.DASK_CONNECT_TIMEOUT_S = old


def test_tls_flags_must_name_files(tmp_path, capsys):
    (tmp_path / "a.mcap").write_bytes(b"x")
    code = run(["batch", str(tmp_path / "a.mcap"), "--scheduler", "tls://127.0.0.1:9",
                "--tls-ca-file", str(tmp_path / "nope.pem"), "-q"])
    assert code == 2 and "--tls-ca-file: no such file" in capsys.readouterr().err


def test_a_pipeline_scheduler_needs_a_flag(tmp_path, capsys, monkeypatch):
    pytest.importorskip("dask.distributed")
    import quadlog.batch.executor as ex

    monkeypatch.setattr(ex, "DASK_CONNECT_TIMEOUT_S", 1.0)
    p = _logs(tmp_path)
    p.write_text(p.read_text() + '[executor]\nscheduler = "tcp://127.0.0.1:9"\n')
    assert run(["batch", str(p), "-q"]) == 2
    err = capsys.readouterr().err
    assert "--pipeline-scheduler" in err and "names a Dask scheduler" in err
    assert run(["batch", str(p), "-q", "--pipeline-scheduler"]) == 2
    assert "cannot connect to the Dask scheduler tcp://127.0.0.1:9" in capsys.readouterr().err


def _task(tmp_path: Path) -> ReplayTask:
    return ReplayTask(task_id="a.mcap/base/logged", log_path=str(tmp_path / "a.mcap"),
                      config=Config(), state_source="logged", out_dir=str(tmp_path / "o"))


class _Evil:
    def __reduce__(self):
        return (os.getcwd, ())


@pytest.mark.parametrize(("bad", "why"), [
    ("not a result", "not a TaskResult"),
    ({"status": "ok"}, "not a TaskResult"),
    (TaskResult("other/base/logged", "ok"), "another task"),
    (TaskResult("a.mcap/base/logged", "owned"), "unknown status"),
    (TaskResult("a.mcap/base/logged", "failed", reason="x\ny"), "one line"),
    (TaskResult("a.mcap/base/logged", "ok", out_dir="/etc"), "another output folder"),
    (TaskResult("a.mcap/base/logged", "ok", summary={"x": _Evil()}), "plain JSON"),
])
def test_what_a_task_returns_is_validated(bad, why, tmp_path):
    got = validate_result(bad, _task(tmp_path))
    assert got.status == "failed" and "invalid result" in got.reason and why in got.reason


def test_a_valid_result_is_kept(tmp_path):
    t = _task(tmp_path)
    ok = TaskResult(t.task_id, "ok", out_dir=t.out_dir, summary={"n_steps": 3, "a": [1.0]})
    assert validate_result(ok, t) is ok
    assert dataclasses.replace(ok, status="partial", reason="x") == validate_result(
        dataclasses.replace(ok, status="partial", reason="x"), t)


def _batch_stderr(tmp_path: Path, scheduler: str, env: dict[str, str]) -> tuple[int, list[str]]:
    """`quadlog batch` in its own process (what the interpreter prints at exit counts too)."""
    import subprocess
    import sys

    pytest.importorskip("dask.distributed")
    (tmp_path / "a.mcap").write_bytes(b"a" * 10)
    root = Path(__file__).resolve().parents[1]
    full = {**os.environ, **env, "PYTHONPATH": f"{root}{os.pathsep}"
            f"{os.environ.get('PYTHONPATH', '')}"}
    p = subprocess.run([sys.executable, "-m", "quadlog", "batch", str(tmp_path / "a.mcap"),
                        "-q", "--scheduler", scheduler, "-o", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60, env=full, cwd=tmp_path)
    return p.returncode, [ln for ln in p.stderr.splitlines() if ln.strip()]


def test_a_tls_address_without_security_is_one_line_and_exit_2(tmp_path):
    # Finding: "TLS expects a `ssl_context` argument", then a 20 s wait at exit and
    # "Exception ignored in: <function Client.__del__ ...>" with a traceback.
    code, err = _batch_stderr(tmp_path, "tls://127.0.0.1:9", {})
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("quadlog: error: "), err
    assert "speaks TLS: give --tls-ca-file, --tls-cert and --tls-key" in err[0]


def test_a_bad_dask_tls_configuration_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "ca.pem"
    bad.write_text("not a certificate\n")
    code, err = _batch_stderr(tmp_path, "tls://127.0.0.1:9",
                              {"DASK_DISTRIBUTED__COMM__TLS__CA_FILE": str(bad)})
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("quadlog: error: cannot connect to the Dask "
                                               "scheduler tls://127.0.0.1:9: "), err
