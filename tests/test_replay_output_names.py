"""Outputs never follow a link, and names derived from a log stay inside the output root.

Findings: summary.json was written through a symlink planted in ``--out``, overwriting the
link's target; a log named ``...mcap`` had its default output in ``reports/..`` (the working
directory) and its batch run folder outside ``runs/``.
"""

from __future__ import annotations

import json
import shutil

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.cli.main import run


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=0.5)
    d = tmp_path_factory.mktemp("names")
    cfgp = d / "cfg.toml"
    cfgp.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n')
    return write_flight(d / "f.mcap", "mcap", log, cfg, images=False), cfgp


@pytest.mark.parametrize("name", ["summary.json", "traces.parquet", "replay.mcap",
                                  "report.html", ".summary.json.{pid}.tmp"])
def test_a_planted_link_is_replaced_never_followed(name, flight, tmp_path):
    import os

    log, cfgp = flight
    out = tmp_path / "o"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    # the temporary name of the summary, as this process will use it
    (out / name.format(pid=os.getpid())).symlink_to(victim)
    assert run(["replay", str(log), "-c", str(cfgp), "-s", "logged", "--out", str(out),
                "-q"]) == 0
    assert victim.read_text() == "precious"
    p = out / "summary.json"
    assert not p.is_symlink() and json.loads(p.read_text())["n_steps"] > 0
    assert run(["check", str(out)]) == 0


def test_log_named_dots_stays_inside_reports(flight, tmp_path, monkeypatch):
    log, cfgp = flight
    weird = tmp_path / "...mcap"
    shutil.copy(log, weird)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    assert run(["replay", str(weird), "-c", str(cfgp), "-s", "logged", "-q", "--no-report",
                "--no-overlay"]) == 0
    assert (work / "reports" / "...mcap" / "summary.json").is_file()
    assert not (work / "summary.json").exists() and not (tmp_path / "summary.json").exists()
    # and in a batch
    assert run(["batch", str(weird), "-c", str(cfgp), "-s", "logged", "--out", str(work / "B"),
                "-q", "-w", "1"]) == 0
    runs = work / "B" / "runs"
    found = list((work / "B").rglob("summary.json"))
    assert found and all(runs in p.parents for p in found)
