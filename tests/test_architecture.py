"""DESIGN.md: the pure core imports no I/O libraries; I/O lives at the edges."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "quadlog"
PURE = ["geometry", "controllers", "estimation", "sim", "metrics"]
FORBIDDEN = {"mcap", "mcap_ros1", "mcap_ros2", "rosbags", "typer", "cv2", "click"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("pkg", PURE)
def test_pure_packages_import_no_io_libraries(pkg: str) -> None:
    files = sorted((PKG / pkg).rglob("*.py"))
    for f in files:
        bad = _imports(f) & FORBIDDEN
        assert not bad, f"{f.relative_to(PKG.parent)} imports {sorted(bad)}"


# import name -> the distribution in pyproject.toml that provides it
DECLARED = {
    "numpy": "numpy", "scipy": "scipy", "pandas": "pandas", "filterpy": "filterpy",
    "osqp": "osqp", "cv2": "opencv-python-headless", "mcap": "mcap",
    "mcap_ros1": "mcap-ros1-support", "mcap_ros2": "mcap-ros2-support", "rosbags": "rosbags",
    "typer": "typer", "rich": "rich", "pupil_apriltags": "pupil-apriltags", "pyarrow": "pyarrow",
    "matplotlib": "matplotlib", "mpl_toolkits": "matplotlib",
    "lz4": "lz4", "zstandard": "zstandard", "yaml": "pyyaml", "pyulog": "pyulog",
    "click": "typer",  # only as the fallback for typer < 0.29, which depends on click
    "dask": "dask[distributed] (extra 'dask')",
    "distributed": "dask[distributed] (extra 'dask')",
}


def test_every_third_party_import_is_a_declared_dependency(repo_root: Path) -> None:
    """A fresh `pip install .` must have every module quadlog imports (typer 0.29, for one,
    no longer installs click)."""
    import sys
    import tomllib

    deps = tomllib.loads((repo_root / "pyproject.toml").read_text())["project"]
    declared = " ".join(deps["dependencies"] + sum(deps["optional-dependencies"].values(), []))
    for f in sorted(PKG.rglob("*.py")):
        for name in _imports(f):
            if name in sys.stdlib_module_names or name in ("quadlog", "__future__"):
                continue
            assert name in DECLARED, f"{f.relative_to(PKG.parent)} imports undeclared {name!r}"
            assert DECLARED[name].split(" ")[0].split("[")[0] in declared, name
