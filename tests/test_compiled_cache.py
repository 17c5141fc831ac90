"""The compiled core's cache and start-up: the cache folder (the user's cache, or
NUMBA_CACHE_DIR, per version of the sources), the one-line notice of a cold first run, and a
CLI start-up that compiles nothing."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest


def test_the_cache_lives_under_numba_cache_dir_per_version_of_the_sources() -> None:
    from quadlog import _jit

    base = Path(os.environ["QUADLOG_NUMBA_BASE"])  # the tests' temporary folder (conftest.py)
    assert _jit.CACHE_DIR.parent == base
    assert Path(os.environ["NUMBA_CACHE_DIR"]) == _jit.CACHE_DIR
    assert _jit.CACHE_DIR.name.startswith(_jit.SOURCE_HASH)


def test_the_source_hash_changes_with_any_source(tmp_path: Path) -> None:
    """numba keys a cached function by its own file; the laws it compiles in live in other
    files, so the folder must change with every source."""
    from quadlog._jit import _source_hash

    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "c.py").write_text("y = 2\n")
    h0 = _source_hash(tmp_path)
    assert _source_hash(tmp_path) == h0
    (tmp_path / "b" / "c.py").write_text("y = 3\n")
    assert _source_hash(tmp_path) != h0


def test_without_numba_cache_dir_the_cache_is_the_user_s_cache_folder(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "QUADLOG_NUMBA_BASE")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    r = subprocess.run([sys.executable, "-c", "from quadlog import _jit; print(_jit.CACHE_DIR)"],
                       env=env, capture_output=True, text=True, check=True)
    assert Path(r.stdout.strip()).parent == tmp_path / "cache" / "quadlog" / "numba"


def test_a_cold_first_run_says_it_is_compiling_once(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """The notice names the cache folder; with the function cached (another dispatcher of the
    same source, as in a new process) it stays silent."""
    from quadlog import _jit

    mod = tmp_path / "jit_probe_mod.py"
    mod.write_text("from quadlog._jit import jit\n\n@jit\ndef f(x):\n    return x + 1.0\n")
    sys.path.insert(0, str(tmp_path))
    try:
        m = importlib.import_module("jit_probe_mod")
        _jit._noticed = False
        _jit.compiling_notice(m.f)
        assert "compiling the simulation core" in capsys.readouterr().err
        _jit.compiling_notice(m.f)  # once per process
        assert capsys.readouterr().err == ""
        assert m.f(1.0) == 2.0  # compiles and writes the cache
        m = importlib.reload(m)  # a fresh dispatcher: nothing compiled in it yet
        _jit._noticed = False
        _jit.compiling_notice(m.f)
        assert capsys.readouterr().err == ""  # the cache has it
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("jit_probe_mod", None)
        _jit._noticed = False


def test_cli_help_imports_no_compiler() -> None:
    code = ("import sys\nfrom quadlog.cli.main import run\n"
            "for a in (['--help'], ['whatif', '--help'], ['simulate', '--help']):\n"
            "    run(a)\n"
            "print('numba' in sys.modules, 'quadlog._jit' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False False"


def test_the_notice_ignores_a_function_that_compiles_nothing(monkeypatch, capsys):
    """With NUMBA_DISABLE_JIT=1 (or a stand-in) an entry point is a plain function: no
    notice, no AttributeError."""
    from quadlog import _jit

    monkeypatch.setattr(_jit, "_noticed", False)
    _jit.compiling_notice(lambda: None)
    assert capsys.readouterr().err == "" and _jit._noticed is False
