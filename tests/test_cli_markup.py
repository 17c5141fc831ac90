"""User strings printed through rich are escaped, and warnings reach the summary, not raw stderr.

Findings: a file named ``a[/x].mcap``, a topic named ``/x[/y]`` and ``--out 'o[/z]'`` each
crashed the CLI (exit 3, MarkupError), the last after the outputs were written; a file named
``[red]c.mcap`` was shown as ``c.mcap``. The CameraInfo fallback warning was printed raw to
stderr as well as in the summary.
"""

from __future__ import annotations

import json
import shutil

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.bagio.writer import LogWriter
from quadlog.cli.main import run


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=0.5)
    d = tmp_path_factory.mktemp("markup")
    cfgp = d / "cfg.toml"
    cfgp.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n')
    return write_flight(d / "f.mcap", "mcap", log, cfg, images=False), cfgp


@pytest.mark.parametrize("name", ["a[/x].mcap", "[red]c.mcap", "b[bold].mcap"])
def test_file_names_with_markup(name, flight, tmp_path, capsys):
    log, cfgp = flight
    weird = tmp_path / name  # "a[/x].mcap" is x].mcap in a folder "a[": markup in the path
    weird.parent.mkdir(exist_ok=True)
    shutil.copy(log, weird)
    code = run(["replay", str(weird), "-c", str(cfgp), "-s", "logged", "--out",
                str(tmp_path / "o"), "--no-report", "--no-overlay"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert weird.name.removesuffix(".mcap") in out.out  # shown as it is called
    capsys.readouterr()
    assert run(["info", str(weird)]) == 0
    assert str(weird) in capsys.readouterr().out.replace("\n", "")


def test_out_folder_with_markup(flight, tmp_path, capsys):
    log, cfgp = flight
    out = tmp_path / "o[/z]"
    assert run(["replay", str(log), "-c", str(cfgp), "-s", "logged", "--out", str(out),
                "--no-report", "--no-overlay"]) == 0
    assert "o[/z]" in capsys.readouterr().out
    assert json.loads((out / "summary.json").read_text())["n_steps"] > 0
    assert run(["batch", str(log), "-c", str(cfgp), "-s", "logged", "--out", str(out / "b[/q]"),
                "-q", "-w", "1"]) == 0
    assert "b[/q]" in capsys.readouterr().out


def test_topic_names_with_markup(flight, tmp_path, capsys):
    p = tmp_path / "t.mcap"
    with LogWriter(p, fmt="mcap") as w:
        w.generic("/x[/y]", "std_msgs/msg/String", {"data": "hi"}, stamp_ns=1)
        w.generic("/[red]z", "std_msgs/msg/String", {"data": "hi"}, stamp_ns=2)
    assert run(["info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "/x[/y]" in out and "/[red]z" in out


def test_camera_info_fallback_is_in_the_summary_not_raw_on_stderr(tmp_path, monkeypatch,
                                                                  capfd):
    log, cfg = closed_loop_log(duration_s=0.5, frames_hz=20.0)
    monkeypatch.setattr(LogWriter, "camera_info", lambda self, *a, **k: None)
    path = write_flight(tmp_path / "nocam.mcap", "mcap", log, cfg)
    monkeypatch.undo()
    cfgp = tmp_path / "cfg.toml"
    cfgp.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n')
    out = tmp_path / "o"
    import warnings

    with warnings.catch_warnings(record=True) as rec:  # what Python would print on stderr
        warnings.simplefilter("always")
        assert run(["replay", str(path), "-c", str(cfgp), "-s", "vision", "--out", str(out),
                    "-q", "--no-report", "--no-overlay"]) == 0
    assert not [w for w in rec if "camera intrinsics" in str(w.message)]
    err = capfd.readouterr().err
    assert "camera intrinsics" not in err and "UserWarning" not in err
    d = json.loads((out / "summary.json").read_text())
    assert any("using the config's camera intrinsics" in w for w in d["warnings"])
