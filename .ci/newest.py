#!/usr/bin/env python3
"""The project's checks against the newest releases, and what holds packages back.

Run by hand (not by the suite), from the checkout:

    python .ci/newest.py            # newest releases within pyproject.toml's bounds
    python .ci/newest.py --no-caps  # also past quadlog's own upper bounds (the next majors)
    python .ci/newest.py --tests    # run the test suite too, not only ruff and mypy

It creates a temporary virtual environment (uv), installs ``.[test]`` WITHOUT the lock
(constraints.txt), so that every dependency resolves to its newest release that the bounds
allow, runs ``ruff check .`` and ``mypy quadlog`` (and ``pytest -q`` with --tests) in it, and
prints one row per package whose installed version is older than the newest release on the
index, with what holds it back: quadlog's own bound, or another package's requirement (numba's
cap on numpy, say). A check that fails there fails the script (exit 1): a release that will
break a user's unpinned install is seen before the user meets it. Needs ``uv`` (``pip install
uv``) and the package index.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from packaging.requirements import InvalidRequirement, Requirement

ROOT = Path(__file__).resolve().parents[1]


def sh(cmd: list[str], **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, text=True, capture_output=True, **kw)


def strip_caps(pyproject: str) -> str:
    """pyproject.toml with the upper bounds (``,<X``) of quadlog's own requirements removed."""
    return re.sub(r'("[A-Za-z0-9_.\[\]-]+>=[^",<]+),<[^"]+"', r'\1"', pyproject)


def newest_on_index(name: str, python: str) -> str | None:
    """The newest release of ``name`` installable on this Python (uv resolves it alone)."""
    r = sh(["uv", "pip", "compile", "-", "--no-deps", "--no-header", "--no-annotate",
            "--python-version", python, "-q"], input=f"{name}\n")
    m = re.search(rf"^{re.escape(name)}==(\S+)", r.stdout, re.I | re.M)
    return m.group(1) if m else None


def why_not(name: str, version: str, python: str) -> str:
    """uv's reason why ``name==version`` cannot be installed here (a dependency of that release
    that the index cannot satisfy, a Python requirement, ...)."""
    r = sh(["uv", "pip", "compile", "-", "--no-header", "--python-version", python, "-q"],
           input=f"{name}=={version}\n")
    for line in r.stderr.splitlines():
        if "cause:" in line or "Because" in line:
            return line.split("cause:", 1)[-1].strip()
    return "its own dependencies conflict with the rest (see uv pip compile)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-caps", action="store_true",
                    help="ignore quadlog's own upper bounds (install the next majors)")
    ap.add_argument("--tests", action="store_true", help="run pytest -q too")
    ap.add_argument("--keep", action="store_true", help="keep the temporary environment")
    args = ap.parse_args()
    if shutil.which("uv") is None:
        print("newest: needs uv (python -m pip install uv)", file=sys.stderr)
        return 2
    py = f"{sys.version_info.major}.{sys.version_info.minor}"
    tmp = Path(tempfile.mkdtemp(prefix="quadlog-newest-"))
    src = tmp / "src"
    # a copy of the checkout's tracked files, so that --no-caps can edit pyproject.toml
    files = sh(["git", "ls-files", "-z"], cwd=ROOT).stdout.split("\0")
    for f in filter(None, files):
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        if (ROOT / f).is_file():
            shutil.copy2(ROOT / f, src / f)
    if args.no_caps:
        pp = src / "pyproject.toml"
        pp.write_text(strip_caps(pp.read_text()))
    venv = tmp / "venv"
    vpy = venv / "bin" / "python"
    t0 = time.monotonic()
    for cmd in (["uv", "venv", "-q", "--python", sys.executable, str(venv)],
                ["uv", "pip", "install", "-q", "--python", str(vpy), "-e", f"{src}[test]"]):
        r = sh(cmd)
        if r.returncode:
            print(f"newest: {' '.join(cmd[:3])} failed:\n{r.stderr.strip()}", file=sys.stderr)
            return 2
    print(f"installed the newest releases{' (no caps)' if args.no_caps else ''} "
          f"in {time.monotonic() - t0:.0f} s: {venv}")

    # what is installed, and who requires what
    dump = sh([str(vpy), "-c", (
        "import json, importlib.metadata as m\n"
        "print(json.dumps({d.metadata['Name'].lower().replace('_', '-'): "
        "[d.version, d.requires or []] for d in m.distributions()}))")]).stdout
    installed: dict[str, list] = json.loads(dump)
    locked = dict(re.findall(r"^([A-Za-z0-9_.-]+)==(\S+)", (ROOT / "constraints.txt").read_text(),
                             re.M))
    locked = {k.lower().replace("_", "-"): v for k, v in locked.items()}
    held: list[tuple[str, str, str, str, str]] = []
    for name, (ver, _) in sorted(installed.items()):
        if name in ("quadlog", "pip", "setuptools", "wheel"):
            continue
        new = newest_on_index(name, py)
        if new is None or new == ver:
            continue
        by = []
        for other, (_, reqs) in installed.items():
            for req in reqs:
                try:
                    r = Requirement(req)
                except InvalidRequirement:
                    continue
                if r.name.lower().replace("_", "-") != name or (
                        r.marker is not None and not r.marker.evaluate({"extra": "test"})):
                    continue
                if not r.specifier.contains(new, prereleases=True):
                    by.append(f"{other} ({r.specifier})")
        held.append((name, locked.get(name, "-"), ver, new, ", ".join(sorted(set(by))) or
                     why_not(name, new, py)))
    if held:
        w = max(len(h[0]) for h in held)
        print(f"\n{'package':<{w}}  {'lock':<12} {'newest here':<12} {'on the index':<13} "
              "held back by")
        for name, lk, ver, new, by in held:
            print(f"{name:<{w}}  {lk:<12} {ver:<12} {new:<13} {by}")
    else:
        print("\nevery package is at its newest release")

    env = dict(os.environ, PATH=f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}")
    env.pop("PYTHONPATH", None)
    checks = [["ruff", "check", "."], ["mypy", "quadlog"]]
    if args.tests:
        checks.append(["python", "-m", "pytest", "-q", "-p", "no:cacheprovider"])
    failed = []
    for cmd in checks:
        t0 = time.monotonic()
        r = subprocess.run(cmd, cwd=src, env=env, text=True, capture_output=True)
        tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
        print(f"\n$ {' '.join(cmd)}  -> exit {r.returncode} in {time.monotonic() - t0:.0f} s\n"
              f"{tail}")
        if r.returncode:
            failed.append(cmd[0] if cmd[0] != "python" else "pytest")
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    if failed:
        print(f"\nnewest: {', '.join(failed)} failed against the newest releases", file=sys.stderr)
        return 1
    print("\nnewest: every check passed against the newest releases")
    return 0


if __name__ == "__main__":
    sys.exit(main())
