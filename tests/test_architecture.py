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
