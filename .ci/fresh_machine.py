#!/usr/bin/env python3
"""The README's two commands on a fresh clone in a new virtual environment, timed.

Run by hand (not by the suite), from the checkout:

    python .ci/fresh_machine.py [--ref HEAD] [--keep]

It clones the repository (the committed ``--ref``, default HEAD: uncommitted changes are not
part of it) into a temporary folder, creates a new virtual environment with this Python, and
runs, in the clone with the venv first on PATH, the two shell commands of the README verbatim:
the quick start's (install, then replay the bundled sample) and the test command (install the
test extras with the lock, ruff, mypy, pytest). It prints the wall time of each and exits with
the first non-zero exit code. The clone has no ``../shared`` beside it, as a user's clone has
not: the tests that need it skip. Needs the package index (pip downloads what the venv lacks).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands(readme: str) -> tuple[str, str]:
    """The quick start's command and the test command: the ```sh blocks of the README that
    install quadlog (``pip install -e .`` and ``pip install ... -e '.[test]'``)."""
    blocks = re.findall(r"```sh\n(.*?)```", readme, re.S)
    quick = next(b.strip() for b in blocks if "pip install -e . &&" in b)
    test = next(b.strip() for b in blocks if "'.[test]'" in b and "pytest" in b)
    return quick, test


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", default="HEAD", help="the commit to clone (default HEAD)")
    ap.add_argument("--keep", action="store_true", help="keep the clone and the venv")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="quadlog-fresh-"))
    clone = tmp / "quadlog-clone"
    r = subprocess.run(["git", "clone", "-q", "--no-local", str(ROOT), str(clone)])
    if r.returncode == 0:
        r = subprocess.run(["git", "-C", str(clone), "checkout", "-q", args.ref])
    if r.returncode:
        print("fresh: the clone failed", file=sys.stderr)
        return 2
    quick, test = readme_commands((clone / "README.md").read_text())
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    rc = 0
    print(f"fresh: clone of {args.ref} at {clone}, venv {venv} ({sys.version.split()[0]})")
    for label, cmd in (("quick start", quick), ("test command", test)):
        print(f"\n$ {cmd}", flush=True)
        t0 = time.monotonic()
        r = subprocess.run(["bash", "-c", cmd], cwd=clone, env=env)
        dt = time.monotonic() - t0
        print(f"fresh: {label}: exit {r.returncode}, wall time {dt:.0f} s "
              f"({dt / 60:.1f} min)", flush=True)
        if r.returncode and not rc:
            rc = r.returncode
    if args.keep:
        print(f"fresh: kept {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
