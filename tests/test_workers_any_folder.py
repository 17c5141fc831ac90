"""Local worker processes import the installed quadlog whatever the working directory holds.

The forkserver starts as ``python -c ...``, which puts the working directory first on its
sys.path: a ``quadlog/`` folder there (the checkout's parent folder, say) was imported as a
namespace package instead of the installed one, and every worker died at start ("cannot import
name '__version__' from 'quadlog'"), so every batch row read "worker process died" and every
what-if candidate failed. The commands run here as a user runs them: through a launcher script in
another folder (as the console script is), from a folder that holds a ``quadlog/`` directory.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import quadlog

PKG_ROOT = Path(quadlog.__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    """The environment without PYTHONPATH (which would put a regular quadlog package before the
    namespace portion and hide the failure); skip where the quadlog under test is then not the
    one imported (a checkout run through PYTHONPATH instead of an install)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH")}
    r = subprocess.run([sys.executable, "-P", "-c", "import quadlog; print(quadlog.__file__)"],
                       capture_output=True, text=True, env=env, cwd="/")
    if r.returncode or Path(r.stdout.strip()).resolve().parents[1] != PKG_ROOT:
        pytest.skip("the quadlog under test is not the installed one (PYTHONPATH checkout)")
    return env


@pytest.fixture(scope="module")
def shadowed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A working folder with a ``quadlog/`` directory, a short simulated log, two candidates, and
    a launcher in another folder."""
    d = tmp_path_factory.mktemp("shadowed")
    (d / "quadlog").mkdir()
    (d / "quadlog" / "notes.txt").write_text("not the package\n")
    from quadlog.cli.main import run

    assert run(["simulate", "landing_flyable", "--duration", "1.5", "--images", "none",
                "--out", str(d / "f.mcap"), "-q"]) == 0
    (d / "kp.toml").write_text("[controller]\nkp = 1.2\n")
    (d / "kp2.toml").write_text("[controller]\nkp = 1.4\n")
    bin_dir = tmp_path_factory.mktemp("bin")
    (bin_dir / "quadlog_cli.py").write_text(  # what pip writes as the console script
        "import sys\nfrom quadlog.cli.main import run\n"
        "if __name__ == '__main__':\n    sys.exit(run())\n")
    return d


def _quadlog(shadowed: Path, *args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    launcher = next(shadowed.parent.glob("bin*/quadlog_cli.py"))
    return subprocess.run([sys.executable, str(launcher), *args], cwd=shadowed, env=env,
                          capture_output=True, text=True, timeout=300)


def test_batch_from_a_folder_holding_quadlog(shadowed: Path) -> None:
    env = _env()
    r = _quadlog(shadowed, "batch", "f.mcap", "-s", "logged", "-w", "2", "-o", "out", "-q",
                 env=env)
    assert r.returncode == 0, r.stderr
    rows = json.loads((shadowed / "out" / "index.json").read_text())["rows"]
    assert [row["status"] for row in rows] == ["ok"], rows


def test_whatif_from_a_folder_holding_quadlog(shadowed: Path) -> None:
    env = _env()
    r = _quadlog(shadowed, "whatif", "f.mcap", "-c", "kp.toml", "-c", "kp2.toml",
                 "--workers", "2", "-o", "wi", "-q", env=env)
    assert r.returncode == 0, r.stderr
    doc = json.loads((shadowed / "wi" / "whatif.json").read_text())
    assert {(c["name"], c["status"]) for c in doc["candidates"]} == {("kp", "ok"), ("kp2", "ok")}
    for name in ("kp", "kp2"):
        assert (shadowed / "wi" / "traces" / f"{name}.parquet").is_file()


def test_workers_that_cannot_start_fail_the_run_in_one_line(shadowed: Path) -> None:
    """With the working directory put back first on the workers' path (PYTHONSAFEPATH set
    empty by the user), the workers cannot import quadlog: the run fails with exit 2 and one
    line naming the cause, never "worker process died" rows and exit 0."""
    env = dict(_env(), PYTHONSAFEPATH="")
    r = _quadlog(shadowed, "batch", "f.mcap", "-s", "logged", "-o", "out2", "-q", env=env)
    assert r.returncode == 2, (r.stdout, r.stderr)
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "worker processes cannot start" in err[0], r.stderr
    assert str(shadowed / "quadlog") in err[0]
    assert "Traceback" not in r.stderr


class _FakeClient:
    def __init__(self, answer: object) -> None:
        self.answer = answer

    def run(self, fn):  # noqa: ANN001 - Client.run's shape: {worker address: fn()}
        if isinstance(self.answer, Exception):
            raise self.answer
        return self.answer


def test_dask_workers_are_checked_for_the_clients_version() -> None:
    from quadlog.errors import UsageError
    from quadlog.executor import _check_dask_workers, _probe

    ours = _probe()
    _check_dask_workers(_FakeClient({"tcp://w1:1": ours, "tcp://w2:1": ours}), "tcp://s:8786")
    with pytest.raises(UsageError, match=r"tcp://w2:1 has 0\.0\.9") as ei:
        _check_dask_workers(_FakeClient({"tcp://w1:1": ours, "tcp://w2:1": ("0.0.9", "/x")}),
                            "tcp://s:8786")
    assert "\n" not in str(ei.value)
    with pytest.raises(UsageError, match="cannot run quadlog: .*No module named 'quadlog'"):
        _check_dask_workers(_FakeClient(ModuleNotFoundError("No module named 'quadlog'")),
                            "tcp://s:8786")
    with pytest.raises(UsageError, match="no workers"):
        _check_dask_workers(_FakeClient({}), "tcp://s:8786")
