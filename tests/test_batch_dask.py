"""A two-log batch through local processes and through a Dask LocalCluster (loopback only)
gives byte-identical index files — with the real replay on simulated logs."""

from __future__ import annotations

import json

import pytest

# the same two simulated logs and local-process batch as the end-to-end tests (session fixtures)
from test_batch_e2e import local_batch, sim_logs  # noqa: F401

from quadlog.batch import run_batch


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


@pytest.mark.slow
def test_localcluster_gives_the_identical_index(local_batch, sim_logs):  # noqa: F811
    distributed = pytest.importorskip("dask.distributed")
    pipe, res = local_batch
    d = sim_logs
    assert res.n_failed == 0, [r.reason for r in res.results]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", protocol="tcp",
                                  dashboard_address=None) as cluster:
        dres = run_batch(pipe, scheduler=cluster.scheduler_address, force=True,
                         out_dir=d / "out_dask")
    assert dres.n_failed == 0 and dres.n_cached == 0
    for name in ("index.json", "index.csv"):
        assert (dres.out_dir / name).read_bytes() == (res.out_dir / name).read_bytes(), name
    run_info = json.loads((dres.out_dir / "batch-run.json").read_text())
    assert run_info["executor"].startswith("tcp://127.0.0.1")
