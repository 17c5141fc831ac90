"""A two-log batch through local processes and through a Dask LocalCluster (loopback only)
gives byte-identical index files — with the real replay on simulated logs."""

from __future__ import annotations

import json

import pytest
from test_batch_e2e import DURATION_S, flight_config, simulate, write_pipeline

from quadlog.batch import load_pipeline, run_batch


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Default output folders are under the cwd: keep them out of the source tree."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="module")
def local_batch(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch_dask")
    (d / "logs").mkdir()
    for i in (1, 2):
        simulate(d / "logs" / f"flight_{i}.mcap", seed=10 + i, duration_s=DURATION_S)
    flight_config(d)
    pipe = load_pipeline(write_pipeline(d, "two", """
title = "two flights"
logs = ["logs/*.mcap"]
config = "flown.toml"
state_sources = ["logged"]
[outputs]
dir = "out_local"
keep = ["summary.json", "report.html"]
"""))
    res = run_batch(pipe, workers=2, force=True)
    assert res.n_failed == 0, [r.reason for r in res.results]
    return d, pipe, res


@pytest.mark.slow
def test_localcluster_gives_the_identical_index(local_batch):
    distributed = pytest.importorskip("dask.distributed")
    d, pipe, res = local_batch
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
