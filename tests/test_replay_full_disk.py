"""A write failure is an error naming the file and the free space (exit 2); the computed steps
are kept and the summary is written if it fits.

Findings: on a 1.5 MB tmpfs or under ``ulimit -f`` the replay exited 0 with n_steps 0 and "no
step could be replayed", which was false (the steps ran, only writing traces.parquet failed);
at 12 kB free it exited 2 and left a 0-byte summary.json.
"""

from __future__ import annotations

import errno
import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.cli.main import run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=1.0)
    d = tmp_path_factory.mktemp("disk")
    cfgp = d / "cfg.toml"
    cfgp.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n')
    return write_flight(d / "f.mcap", "mcap", log, cfg, images=False), cfgp


def _replay_limited(flight, out: Path, limit_bytes: int) -> subprocess.CompletedProcess:
    log, cfgp = flight

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run([sys.executable, "-m", "quadlog", "replay", str(log), "-c", str(cfgp),
                           "-s", "logged", "--out", str(out), "-q"], preexec_fn=limit,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_file_size_limit_keeps_the_steps_and_exits_2(flight, tmp_path):
    out = tmp_path / "o"
    p = _replay_limited(flight, out, 40_000)
    assert p.returncode == 2, p.stderr
    assert "cannot write" in p.stderr and "traces.parquet" in p.stderr
    assert "free" in p.stderr and "file size limit 40.0 kB" in p.stderr
    d = json.loads((out / "summary.json").read_text())
    assert d["n_steps"] == 201  # the steps ran: they are kept, and the figures are right
    assert "no step could be replayed" not in d["warnings"]
    assert d["commands"]["thrust"]["rel_rmse"] <= 1e-9
    assert d["outputs"]["complete"] is False
    assert not [q.name for q in out.iterdir() if q.name != "summary.json"]  # no half file


def test_summary_that_does_not_fit_leaves_no_empty_summary(flight, tmp_path):
    out = tmp_path / "o"
    p = _replay_limited(flight, out, 4_000)
    assert p.returncode == 2
    assert "summary" in p.stderr and "free" in p.stderr
    assert not (out / "summary.json").exists()
    assert not [q.name for q in out.iterdir() if q.name.startswith(".")]


def test_no_space_left_while_the_loop_writes(flight, tmp_path, monkeypatch, capsys):
    from quadlog.replay import sink

    def full(self, cols):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sink.ParquetTraces, "write", full)
    monkeypatch.setattr("quadlog.replay.outputs.write_frame", lambda *a, **k: full(None, None))
    log, cfgp = flight
    out = tmp_path / "o"
    code = run(["replay", str(log), "-c", str(cfgp), "-s", "logged", "--out", str(out), "-q",
                "--no-report", "--no-overlay"])
    err = capsys.readouterr().err
    assert code == 2 and "No space left on device" in err and "traces.parquet" in err
    d = json.loads((out / "summary.json").read_text())
    assert d["n_steps"] == 201
