"""Shared fixtures. ``shared_dir`` is ../shared (paper, real data); tests using it skip cleanly
when it is absent, as on a user's fresh clone."""

from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# The compiled core's cache (quadlog._jit) in a temporary folder for the whole session, set
# before anything imports numba: the tests never write in the user's cache, and a run starts
# cold, as a fresh install does. pytest-xdist's workers and the tests' subprocesses inherit
# the variable and share the folder (the process that made it removes it at exit).
if "QUADLOG_TEST_NUMBA_CACHE" not in os.environ:
    os.environ["QUADLOG_TEST_NUMBA_CACHE"] = tempfile.mkdtemp(prefix="quadlog-test-numba-")
    atexit.register(shutil.rmtree, os.environ["QUADLOG_TEST_NUMBA_CACHE"], ignore_errors=True)
os.environ["NUMBA_CACHE_DIR"] = os.environ["QUADLOG_TEST_NUMBA_CACHE"]
os.environ.pop("QUADLOG_NUMBA_BASE", None)

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("QUADLOG_SHARED", ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} not present (shared material is not part of a clone)")
    return SHARED


@pytest.fixture(scope="session")
def real_bags(shared_dir: Path) -> Path:
    d = shared_dir / "data" / "real-bags"
    if not d.is_dir():
        pytest.skip(f"{d} not present")
    return d


@pytest.fixture(scope="session")
def apriltag_real(shared_dir: Path) -> Path:
    d = shared_dir / "data" / "apriltag-real"
    if not d.is_dir():
        pytest.skip(f"{d} not present")
    return d


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return ROOT


def loaded_in_fresh_python(imports: tuple[str, ...], watched: tuple[str, ...]) -> list[str]:
    """The ``watched`` modules present in ``sys.modules`` after a fresh interpreter imports
    ``imports`` (what a module really pulls in at import time, not what it names)."""
    code = (f"import sys, {', '.join(imports)}; "
            f"print(','.join(m for m in {watched!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return [m for m in r.stdout.strip().split(",") if m]


@pytest.fixture(scope="session")
def field_flight(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The hardware-like flight (scenario field_landing, quadlog.sim.field) as a ROS1 bag in a
    mavros + vrpn layout, flown once per session (about 5 s of flight, no images): {"bag",
    "config" (the replay's config beside it), "result" (FieldResult)}."""
    from quadlog.sim.field import simulate_field_to_log
    from quadlog.sim.scenario import get_scenario

    d = tmp_path_factory.mktemp("field")
    res, cfg = simulate_field_to_log(get_scenario("field_landing"), d / "field.bag",
                                     images=False)
    return {"bag": d / "field.bag", "config": cfg, "result": res, "dir": d}
