"""The package's shape: the pure core imports no I/O libraries, I/O lives at the edges, and the
layers import only downwards (README "Layout")."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "quadlog"

# The layering, lowest first. A module may import its own package and any package listed
# before it (in its layer or a lower one), never one listed after it: the order is the one
# way the arrows point. "quadlog" is the root package (__version__), "__main__" its entry.
LAYERS: list[tuple[str, list[str]]] = [
    ("shared utilities", ["quadlog", "errors", "roles", "config", "config_overlay", "camera",
                          "_spill", "_heap", "_parquet", "_console", "_warn", "executor", "_jit",
                          "_blas"]),
    ("pure core", ["geometry", "controllers", "estimation", "metrics"]),
    ("I/O", ["bagio", "vision", "report"]),
    # sim writes its logs through bagio and renders through vision: a flow using I/O.
    # whatif re-flies logs on sim's plant with replay's config resolution; batch may run it;
    # tune searches gains by re-flying candidates through whatif.
    ("flows", ["sim", "replay", "whatif", "batch", "tune"]),
    ("cli", ["cli", "__main__"]),
]
ORDER = [unit for _, units in LAYERS for unit in units]
LAYER_OF = {unit: name for name, units in LAYERS for unit in units}
PURE = dict(LAYERS)["pure core"]
# I/O libraries. The pure core imports none of them, nor (by the layering) any I/O package;
# sim, a flow, imports none of them itself either (its I/O goes through bagio and vision).
FORBIDDEN = {"mcap", "mcap_ros1", "mcap_ros2", "rosbags", "typer", "cv2", "click",
             "pupil_apriltags", "pyarrow", "matplotlib", "rich"}
NO_IO_LIBRARIES = [*PURE, "sim"]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("pkg", NO_IO_LIBRARIES)
def test_pure_packages_import_no_io_libraries(pkg: str) -> None:
    files = sorted((PKG / pkg).rglob("*.py"))
    for f in files:
        bad = _imports(f) & FORBIDDEN
        assert not bad, f"{f.relative_to(PKG.parent)} imports {sorted(bad)}"


def _unit(path: Path, pkg: Path = PKG) -> str:
    """The package (or top-level module) of quadlog a file belongs to."""
    parts = path.relative_to(pkg).parts
    if len(parts) > 1:
        return parts[0]
    return "quadlog" if parts[0] == "__init__.py" else parts[0].removesuffix(".py")


def _quadlog_imports(path: Path, pkg: Path = PKG) -> set[tuple[str, int]]:
    """(unit, line) of every quadlog import in a file: module level, inside functions and
    under TYPE_CHECKING alike (a lazy import is a dependency all the same)."""
    here = path.relative_to(pkg.parent).with_suffix("").parts
    if here[-1] == "__init__":
        here = here[:-1]
    out: set[tuple[str, int]] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolved against the file's package
                base = list(here if path.name == "__init__.py" else here[:-1])
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            # `from quadlog import _spill` names a module; `from quadlog import __version__`
            # the root package
            mods = [f"{mod}.{a.name}" if mod == "quadlog" else mod for a in node.names]
        else:
            continue
        for m in mods:
            p = m.split(".")
            if p[0] != "quadlog":
                continue
            if len(p) == 1 or not ((pkg / p[1]).is_dir() or (pkg / f"{p[1]}.py").is_file()):
                out.add(("quadlog", node.lineno))
            else:
                out.add((p[1], node.lineno))
    return out


def layering_violations(pkg: Path = PKG) -> list[str]:
    """Every import that points up the layering (or to a unit LAYERS does not place)."""
    bad = []
    for f in sorted(pkg.rglob("*.py")):
        src = _unit(f, pkg)
        if src not in ORDER:
            bad.append(f"{f.relative_to(pkg.parent)}: {src!r} is not placed in LAYERS")
            continue
        for dst, line in sorted(_quadlog_imports(f, pkg)):
            if dst == src:
                continue
            if dst not in ORDER:
                bad.append(f"{f.relative_to(pkg.parent)}:{line}: imports {dst!r}, which is not "
                           "placed in LAYERS")
            elif ORDER.index(dst) > ORDER.index(src):
                bad.append(f"{f.relative_to(pkg.parent)}:{line}: {src} ({LAYER_OF[src]}) "
                           f"imports {dst} ({LAYER_OF[dst]}), which comes after it")
    return bad


def test_imports_point_down_the_layers_only() -> None:
    assert layering_violations() == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    pkg = tmp_path / "quadlog"
    for name, text in files.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(text)
    return pkg


def test_the_layering_check_catches_back_arrows(tmp_path: Path) -> None:
    """The check itself: the arrow this layering removed (estimation.onboard importing
    vision.relative while vision.parallel imports estimation.onboard), whatif importing batch,
    a lazy import inside a function and a relative import are all caught; the allowed
    directions (vision -> estimation, sim -> bagio, batch -> whatif, anything -> config) are
    not."""
    pkg = _tree(tmp_path, {
        "__init__.py": "",
        "config.py": "from quadlog import __version__\n",
        "estimation/__init__.py": "",
        "estimation/onboard.py": "from quadlog.vision.relative import relative_position\n",
        "vision/__init__.py": "",
        "vision/relative.py": "import numpy\n",
        "vision/parallel.py": "from quadlog.estimation.onboard import make_pose\n",
        "sim/__init__.py": "",
        "sim/runner.py": "def f():\n    from quadlog.bagio.writer import LogWriter\n",
        "bagio/__init__.py": "from quadlog.config import Config\n",
        "whatif/__init__.py": "def g():\n    from ..batch import run_batch\n",
        "batch/__init__.py": "from quadlog.whatif import g\nfrom quadlog import config\n",
        "geometry/__init__.py": "from .. import cli\n",
        "cli/__init__.py": "",
    })
    bad = layering_violations(pkg)
    assert bad == [
        "quadlog/estimation/onboard.py:1: estimation (pure core) imports vision (I/O), which "
        "comes after it",
        "quadlog/geometry/__init__.py:1: geometry (pure core) imports cli (cli), which comes "
        "after it",
        "quadlog/whatif/__init__.py:2: whatif (flows) imports batch (flows), which comes after "
        "it",
    ]
    (pkg / "newthing.py").write_text("")
    assert "quadlog/newthing.py: 'newthing' is not placed in LAYERS" in layering_violations(pkg)


def test_readme_states_this_layering(repo_root: Path) -> None:
    """README "Layout" lists LAYERS in this order, and marks exactly PURE as the pure core."""
    readme = (repo_root / "README.md").read_text()
    layout = readme.split("## Layout", 1)[1].split("\n## ", 1)[0]
    flat = " ".join(layout.split())
    layers = "; ".join(f"{name} ({', '.join(units)})" for name, units in LAYERS)
    assert f"Layers, lowest first: {layers}." in flat
    entries: dict[str, str] = {}  # package -> its text in the layout block
    name = ""
    for ln in layout.splitlines():
        if ln.startswith("quadlog/"):
            name = ln.split()[0].removeprefix("quadlog/")
            entries[name] = ln
        elif name and ln.startswith(" "):
            entries[name] += ln
        else:
            name = ""
    assert sorted(k for k, v in entries.items() if "(pure core)" in v) == sorted(PURE)


# import name -> the distribution in pyproject.toml that provides it
DECLARED = {
    "numpy": "numpy", "scipy": "scipy", "pandas": "pandas", "filterpy": "filterpy",
    "osqp": "osqp", "cv2": "opencv-python-headless", "mcap": "mcap",
    "mcap_ros1": "mcap-ros1-support", "mcap_ros2": "mcap-ros2-support", "rosbags": "rosbags",
    "typer": "typer", "rich": "rich", "pupil_apriltags": "pupil-apriltags", "pyarrow": "pyarrow",
    "matplotlib": "matplotlib", "mpl_toolkits": "matplotlib",
    "lz4": "lz4", "zstandard": "zstandard", "yaml": "pyyaml", "pyulog": "pyulog",
    "optuna": "optuna",
    "click": "typer",  # only as the fallback for typer < 0.29, which depends on click
    "numba": "numba", "llvmlite": "numba",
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
