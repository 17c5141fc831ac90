"""One CLI: the output extension picks the format; file-system errors are exit 2 in one line;
the help names no internal type and gives the exit codes once; whatif has -w.

Findings: ``simulate X --out y.bag`` wrote MCAP bytes into y.bag; ``init -o missing_dir/q.toml``
exited 3; the help leaked ``<list[Path]>``, ``<float range>``, ``{log}`` and printed the exit
codes twice; whatif's ``--workers`` had no ``-w``.
"""

from __future__ import annotations

import re

import pytest

from quadlog.cli.main import run


def test_the_extension_picks_the_format_and_a_conflict_is_exit_2(tmp_path, capsys):
    out = tmp_path / "x.bag"
    assert run(["simulate", "landing", "--duration", "1", "--out", str(out), "--images",
                "none", "--quiet"]) == 0
    assert out.read_bytes()[:13] == b"#ROSBAG V2.0\n"
    capsys.readouterr()
    assert run(["simulate", "landing", "--duration", "1", "--out", str(tmp_path / "y.bag"),
                "--format", "mcap", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bag" in err and "--format is mcap" in err and err.count("\n") == 1
    assert not (tmp_path / "y.bag").exists()


def test_a_file_system_error_is_exit_2_in_one_line(tmp_path, capsys):
    from quadlog.bagio.writer import LogWriter

    log = tmp_path / "l.mcap"
    import numpy as np

    with LogWriter(log, fmt="mcap") as w:
        w.imu(10**9, np.eye(3), np.zeros(3), np.zeros(3))
    capsys.readouterr()
    code = run(["init", str(log), "-o", str(tmp_path / "missing" / "q.toml")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("quadlog: error: ") and err.count("\n") == 1
    assert "internal error" not in err


@pytest.mark.parametrize("command", ["replay", "batch", "regress", "whatif", "detect", "info",
                                     "simulate", "init", "check"])
def test_help_names_no_internal_type(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        from quadlog.cli.main import app

        app([command, "--help"], prog_name="quadlog")
    out = capsys.readouterr().out
    assert not re.search(r"<(list\[|float|int|str|path)", out), out
    assert not re.search(r"\{[a-z_]+\}", out)


def test_exit_codes_once_and_whatif_w(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    assert run(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.count("Exit codes") == 1
    assert run(["whatif", "--help"]) == 0
    assert re.search(r"--workers\s+-w", capsys.readouterr().out)


def test_info_escapes_markup_in_the_roles_table(tmp_path, capsys):
    """A topic whose name holds rich markup ("[/x]") in the roles table made info exit 3."""
    import numpy as np

    from quadlog.bagio.writer import LogWriter
    from quadlog.config import TopicsConfig

    p = tmp_path / "m.mcap"
    with LogWriter(p, fmt="mcap", topics=TopicsConfig(imu="/imu[/x]")) as w:
        for k in range(5):
            w.imu(10**9 + k * 10**7, np.eye(3), np.zeros(3), np.zeros(3))
    capsys.readouterr()
    assert run(["info", str(p), "--topic", "imu=/imu[/x]"]) == 0
    assert "/imu[/x]" in capsys.readouterr().out
