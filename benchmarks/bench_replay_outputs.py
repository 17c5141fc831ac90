"""Benchmark: a CLI logged replay with its outputs against the same without report and overlay.

Usage: python benchmarks/bench_replay_outputs.py LOG [--repeat 2]
(make a 60 s log with ``python -m quadlog simulate landing --out /tmp/l60.mcap --duration 60``)

Runs ``python -m quadlog replay LOG --state-source logged --out D`` with and without
``--no-report --no-overlay`` alternately in the same run and prints the median wall times and
their ratio. Target: ratio <= 1.5 (the report and the overlay cost at most half of the replay).
The times depend on the machine and its load; the ratio is what to compare.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(log: str, out: str, extra: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "quadlog", "replay", log, "--state-source", "logged",
                    "--out", out, "--quiet", *extra], check=True, env=env,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    base, full = [], []
    with tempfile.TemporaryDirectory() as d:
        for k in range(args.repeat):
            base.append(run(args.log, f"{d}/b{k}", ["--no-report", "--no-overlay"]))
            full.append(run(args.log, f"{d}/f{k}", []))
        sizes = {p.name: p.stat().st_size for p in Path(f"{d}/f0").iterdir()}
    b, f = statistics.median(base), statistics.median(full)
    print(f"replay --state-source logged {args.log}, median of {args.repeat}")
    print(f"  --no-report --no-overlay (baseline) {b:7.2f} s")
    print(f"  with report.html + replay.mcap      {f:7.2f} s   ratio {f / b:.2f} "
          f"({'ok' if f / b <= 1.5 else 'MISSED'}: target <= 1.5)")
    for name, size in sorted(sizes.items()):
        print(f"  {name:16s} {size / 1e6:8.2f} MB")


if __name__ == "__main__":
    main()
