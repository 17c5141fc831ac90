"""The CLI shell: help, version, config show/check, one-line errors and exit codes."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

from quadlog.cli.main import run
from quadlog.config import Config, config_from_dict


def test_help_lists_exit_codes(capsys) -> None:
    assert run(["--help"]) == 0
    out = capsys.readouterr().out
    assert "Exit codes" in out and "config" in out


def test_version(capsys) -> None:
    assert run(["--version"]) == 0
    assert "quadlog" in capsys.readouterr().out


def test_config_show_defaults_parse_back(capsys) -> None:
    assert run(["config", "show"]) == 0
    text = capsys.readouterr().out
    assert config_from_dict(tomllib.loads(text)) == Config()


def test_config_check_ok_and_bad(tmp_path: Path, capsys) -> None:
    good = tmp_path / "good.toml"
    good.write_text("[controller]\ncbf = false\n")
    assert run(["config", "check", str(good)]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\ngamma = -0.7\n")
    assert run(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0] and "controller.gamma" in err[0]
    assert "Traceback" not in err[0]


def test_debug_shows_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[nope]\n")
    proc = subprocess.run([sys.executable, "-m", "quadlog", "config", "check", str(bad),
                           "--debug"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "quadlog", "config", "check", str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_bad_usage_is_exit_2(capsys) -> None:
    assert run(["config", "check"]) == 2
    assert run(["no-such-command"]) == 2
