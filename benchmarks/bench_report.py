"""Benchmark: time and size of report.html for a 60 s log (default: synthetic, 500 Hz).

Usage: python benchmarks/bench_report.py [--duration 60] [--rate 500] [--repeat 3]
       [--traces OUT/traces.parquet --summary OUT/summary.json]

Prints each variant's median wall time (after one warm-up), the file size, and both as ratios
against the baseline measured in the same run: the report with every sample embedded (no
decimation, an unlimited size budget). Targets: render <= 0.5 s and size <= 3 MB for a 60 s
log (the default variant). The numbers depend on the machine and its load; the ratios are
what to compare between runs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from quadlog.report import render_report  # noqa: E402
from quadlog.report.panels import DATA_BUDGET_BYTES  # noqa: E402
from quadlog.report.synthetic import synthetic_summary, synthetic_traces  # noqa: E402


def timed(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="log length [s]")
    ap.add_argument("--rate", type=float, default=500.0, help="replay rate [Hz]")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--traces", type=Path, help="a replay's traces.parquet instead")
    ap.add_argument("--summary", type=Path, help="its summary.json")
    args = ap.parse_args()

    if args.traces:
        import pandas as pd

        df = pd.read_parquet(args.traces)
        summary = json.loads(args.summary.read_text()) if args.summary else {}
        what = str(args.traces)
    else:
        df = synthetic_traces(args.duration, args.rate, seed=0)
        summary = synthetic_summary(df)
        what = f"synthetic {args.duration:g} s at {args.rate:g} Hz"
    render_report(summary, df.iloc[:200])  # warm-up: imports

    variants = [
        ("every sample (baseline)", 10**12),
        (f"default budget {DATA_BUDGET_BYTES / 1e6:.1f} MB", DATA_BUDGET_BYTES),
        ("budget 1 MB", 1_000_000),
    ]
    rows = []
    for name, budget in variants:
        t, html = timed(lambda b=budget: render_report(summary, df, budget_bytes=b),
                        args.repeat)
        rows.append((name, t, len(str(html).encode("utf-8"))))
    t0, s0 = rows[0][1], rows[0][2]
    print(f"report.html for {len(df)} rows ({what}), median of {args.repeat}")
    print(f"{'variant':30s} {'wall [s]':>9s} {'x base':>7s} {'size [MB]':>10s} {'x base':>7s}")
    for name, t, size in rows:
        print(f"{name:30s} {t:9.3f} {t / t0:7.2f} {size / 1e6:10.3f} {size / s0:7.2f}")
    t, size = rows[1][1], rows[1][2]
    print(f"\ntargets (default): render {t:.3f} s <= 0.5 s: {'ok' if t <= 0.5 else 'MISSED'}; "
          f"size {size / 1e6:.2f} MB <= 3 MB: {'ok' if size <= 3e6 else 'MISSED'}")


if __name__ == "__main__":
    main()
