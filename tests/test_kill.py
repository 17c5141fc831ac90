"""A run killed at any phase never leaves a folder that looks complete.

Findings: a replay killed during the loop left the old summary.json, report.html and replay.mcap
beside a new traces.parquet that could not be read; killed during the overlay it left a
truncated replay.mcap with the old summary; killed during the report, a ``.report-*.html`` temp
file; a killed batch left the previous index saying every run was ok.

Each case starts from a folder holding a complete previous run, kills the process (SIGKILL, as
the OOM killer or a power cut would) inside one phase, and asks ``quadlog check``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.cli.main import run

ROOT = Path(__file__).resolve().parents[1]

#: phase -> (module, attribute) whose call kills the process; a negative count kills right
#: after the call returns (the file it wrote is then half done)
REPLAY_PHASES = {
    "setup": ("quadlog.replay.api", "_setup", 0),
    "loop": ("quadlog.replay.sink.ParquetTraces", "write", -1),
    "traces_close": ("quadlog.replay.sink.ParquetTraces", "close", 0),
    "overlay": ("quadlog.bagio.overlay.OverlayWriter", "add", -1),
    "report_temp_file": ("os", "chmod", 0),
    "report": ("quadlog.report", "write_report", 0),
    "summary": ("quadlog.replay.outputs", "publish", 2),  # traces, overlay, then summary
}

KILLER = textwrap.dedent('''
    import importlib, os, signal, sys
    # the command runs only in the main process: a forkserver or spawn worker imports this
    # module as __mp_main__ (the multiprocessing main-module idiom)
    if __name__ == "__main__":
        target, attr, after = sys.argv[1], sys.argv[2], int(sys.argv[3])
        mod, _, cls = target, None, None
        try:
            obj = importlib.import_module(target)
        except ModuleNotFoundError:
            mod, _, cls = target.rpartition(".")
            obj = getattr(importlib.import_module(mod), cls)
        orig = getattr(obj, attr)
        calls = [0]
        def die():
            if os.environ.get("KILL_PARENT"):
                os.kill(os.getppid(), signal.SIGKILL)
            os.kill(os.getpid(), signal.SIGKILL)
        def killer(*a, **k):
            calls[0] += 1
            if after >= 0 and calls[0] > after:
                die()
            r = orig(*a, **k)
            if after < 0 and calls[0] >= -after:
                die()
            return r
        setattr(obj, attr, killer if cls else killer)
        if not cls and attr == "_setup":  # imported by name into api
            import quadlog.replay.api as api; api._setup = killer
        if target == "quadlog.report":  # outputs imports it at call time: the module attribute
            pass
        from quadlog.cli.main import run
        sys.exit(run(sys.argv[4:]))
''')


def _killed(tmp_path: Path, target: str, attr: str, args: list[str], after: int = 0,
            env: dict | None = None) -> int:
    import os

    script = tmp_path / "killer.py"
    script.write_text(KILLER)
    e = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    p = subprocess.run([sys.executable, str(script), target, attr, str(after), *args],
                       capture_output=True, text=True, env=e, timeout=300)
    return p.returncode


@pytest.fixture(scope="module")
def previous(tmp_path_factory):
    """A flight and a folder with a complete previous replay of it."""
    log, cfg = closed_loop_log(duration_s=1.0)
    d = tmp_path_factory.mktemp("kill")
    cfgp = d / "cfg.toml"
    cfgp.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n')
    flight = write_flight(d / "f.mcap", "mcap", log, cfg, images=False)
    done = d / "done"
    assert run(["replay", str(flight), "-c", str(cfgp), "-s", "logged", "--out", str(done),
                "-q"]) == 0
    assert run(["check", str(done)]) == 0
    return flight, cfgp, done


@pytest.mark.parametrize("phase", list(REPLAY_PHASES))
def test_replay_killed_in_each_phase_is_never_complete(phase, previous, tmp_path, capsys):
    flight, cfgp, done = previous
    out = tmp_path / "o"
    shutil.copytree(done, out)
    target, attr, after = REPLAY_PHASES[phase]
    code = _killed(tmp_path, target, attr, ["replay", str(flight), "-c", str(cfgp), "-s",
                                            "logged", "--out", str(out), "-q"], after=after)
    assert code == -9, f"not killed in {phase}"
    assert not (out / "summary.json").exists()  # the old marker went first
    capsys.readouterr()
    code = run(["check", str(out)])
    if phase == "setup":  # nothing of either run is left: not a results folder at all
        assert code == 2 and not any(out.iterdir())
    else:
        assert code == 1
        assert "incomplete" in capsys.readouterr().out
    # the next run over the killed folder leaves a complete one, and no temp file
    assert run(["replay", str(flight), "-c", str(cfgp), "-s", "logged", "--out", str(out),
                "-q"]) == 0
    assert run(["check", str(out)]) == 0
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_check_notices_a_changed_or_stale_file(previous, tmp_path, capsys):
    _flight, _cfgp, done = previous
    out = tmp_path / "o"
    shutil.copytree(done, out)
    d = json.loads((out / "summary.json").read_text())
    assert set(d["outputs"]["files"]) == {"traces.parquet", "replay.mcap", "report.html"}
    data = bytearray((out / "replay.mcap").read_bytes())
    data[100] ^= 0xFF
    (out / "replay.mcap").write_bytes(bytes(data))
    capsys.readouterr()
    assert run(["check", str(out)]) == 1
    assert "replay.mcap does not match its sha256" in capsys.readouterr().out
    assert run(["check", str(tmp_path)]) == 2  # not a results folder


def test_no_report_over_an_old_folder_removes_the_old_report(previous, tmp_path):
    flight, cfgp, done = previous
    out = tmp_path / "o"
    shutil.copytree(done, out)
    assert run(["replay", str(flight), "-c", str(cfgp), "-s", "logged", "--out", str(out),
                "-q", "--no-report", "--no-overlay"]) == 0
    assert not (out / "report.html").exists() and not (out / "replay.mcap").exists()
    assert run(["check", str(out)]) == 0


BATCH_PHASES = {
    "before_tasks": ("quadlog.batch", "run_tasks", 0, {}),
    "in_a_task": ("quadlog.replay.outputs", "write_atomic", 0,
                  {"KILL_PARENT": "1", "QUADLOG_MP_CONTEXT": "fork"}),
    "second_task": ("quadlog.replay.outputs", "write_atomic", 1,
                    {"KILL_PARENT": "1", "QUADLOG_MP_CONTEXT": "fork"}),
    "index": ("quadlog.batch.index", "write_index_html", 0, {}),
}


@pytest.mark.parametrize("phase", list(BATCH_PHASES))
def test_batch_killed_in_each_phase_is_never_complete(phase, previous, tmp_path, capsys):
    flight, cfgp, _done = previous
    other = tmp_path / "g.mcap"
    shutil.copy(flight, other)
    out = tmp_path / "B"
    args = ["batch", str(flight), str(other), "-c", str(cfgp), "-s", "logged", "--out",
            str(out), "-q", "-w", "1", "--force"]
    assert run(args) == 0
    assert run(["check", str(out)]) == 0
    target, attr, after, env = BATCH_PHASES[phase]
    code = _killed(tmp_path, target, attr, args, after=after, env=env)
    assert code == -9, f"not killed in {phase}"
    capsys.readouterr()
    assert run(["check", str(out)]) == 1
    assert "incomplete" in capsys.readouterr().out


#: what-if phases (in one process: --workers 1)
WHATIF_PHASES = {
    "reflight": ("quadlog.whatif.reflight", "reflight", 0),
    "traces": ("quadlog.whatif.outputs", "write_frame", -1),
    "overlay": ("quadlog.whatif.outputs", "write_overlay", -1),
    "report": ("quadlog.whatif.outputs", "write_report", 0),
    "whatif_json": ("quadlog.replay.outputs", "write_atomic", 0),
}


@pytest.fixture(scope="module")
def previous_whatif(previous, tmp_path_factory):
    """A complete previous what-if of the flight."""
    flight, _cfgp, _done = previous
    d = tmp_path_factory.mktemp("kill_whatif")
    done = d / "done"
    args = ["whatif", str(flight), "--sweep", "controller.kp=2", "--estimator", "ideal",
            "--config-base", "defaults", "--workers", "1", "-q", "--out", str(done)]
    assert run(args) == 0
    assert run(["check", str(done)]) == 0
    return args[:-1], done


@pytest.mark.parametrize("phase", list(WHATIF_PHASES))
def test_whatif_killed_in_each_phase_is_never_complete(phase, previous_whatif, tmp_path, capsys):
    args, done = previous_whatif
    out = tmp_path / "o"
    shutil.copytree(done, out)
    target, attr, after = WHATIF_PHASES[phase]
    code = _killed(tmp_path, target, attr, [*args, str(out)], after=after)
    assert code == -9, f"not killed in {phase}"
    assert not (out / "whatif.json").exists()  # the old marker went first
    capsys.readouterr()
    assert run(["check", str(out)]) == 1
    assert "incomplete" in capsys.readouterr().out
    assert run([*args, str(out)]) == 0
    assert run(["check", str(out)]) == 0
    assert not [p.name for p in [*out.iterdir(), *(out / "traces").iterdir()]
                if p.name.startswith(".")]


def test_whatif_check_notices_a_changed_stale_or_missing_file(previous_whatif, tmp_path,
                                                              capsys):
    args, done = previous_whatif
    out = tmp_path / "o"
    shutil.copytree(done, out)
    d = json.loads((out / "whatif.json").read_text())
    assert set(d["outputs"]["files"]) == {
        "whatif.mcap", "report.html", "traces/baseline.parquet",
        "traces/controller.kp=2.parquet", "traces/logged.parquet",
        "traces/reconstruction.parquet"}
    assert d["outputs"]["complete"] is True
    data = bytearray((out / "traces" / "baseline.parquet").read_bytes())
    data[200] ^= 0xFF
    (out / "traces" / "baseline.parquet").write_bytes(bytes(data))
    capsys.readouterr()
    assert run(["check", str(out)]) == 1
    assert "traces/baseline.parquet does not match its sha256" in capsys.readouterr().out
    shutil.copytree(done, tmp_path / "p")
    (tmp_path / "p" / "traces" / "old_run.parquet").write_bytes(b"x")
    (tmp_path / "p" / "report.html").unlink()
    assert run(["check", str(tmp_path / "p")]) == 1
    text = capsys.readouterr().out
    assert "old_run.parquet is not one of this what-if's files" in text
    assert "report.html is listed in whatif.json but missing" in text
    # --no-report --no-overlay over the old folder: the old report and overlay go
    assert run([*args, str(out), "--no-report", "--no-overlay"]) == 0
    assert not (out / "report.html").exists() and not (out / "whatif.mcap").exists()
    assert run(["check", str(out)]) == 0
