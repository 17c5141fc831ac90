"""Benchmark: time and size of report.html for a 60 s synthetic log (12k rows at 200 Hz).

Usage: python benchmarks/bench_report.py [--duration 60] [--rate 200] [--repeat 3]

Prints one table: each variant's median wall time (after one warm-up, so matplotlib's import is
not counted), file size, and both as ratios against the baseline measured in the same run (SVG
without decimation: every sample drawn). Also the per-panel time of the default variant. The
numbers depend on the machine and its load; the ratios are what to compare between runs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from quadlog.report import plots as P  # noqa: E402
from quadlog.report import render_report  # noqa: E402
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
    ap.add_argument("--rate", type=float, default=200.0, help="replay rate [Hz]")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    df = synthetic_traces(args.duration, args.rate, seed=0)
    summary = synthetic_summary(df)
    render_report(summary, df.iloc[:200])  # warm-up: imports, font cache

    variants = [
        ("svg, no decimation (baseline)", "svg", 0),
        ("svg, 750 bins (default)", "svg", P.DEFAULT_BINS),
        ("svg, 2000 bins", "svg", 2000),
        ("png, no decimation", "png", 0),
        ("png, 750 bins", "png", P.DEFAULT_BINS),
    ]
    rows = []
    for name, fmt, bins in variants:
        t, html = timed(lambda fmt=fmt, bins=bins: render_report(summary, df, fmt=fmt,
                                                                 bins=bins), args.repeat)
        rows.append((name, t, len(str(html).encode("utf-8"))))
    t0, s0 = rows[0][1], rows[0][2]
    print(f"report.html for {len(df)} rows ({args.duration:g} s at {args.rate:g} Hz), "
          f"median of {args.repeat}")
    print(f"{'variant':34s} {'wall [s]':>9s} {'x base':>7s} {'size [MB]':>10s} {'x base':>7s}")
    for name, t, size in rows:
        print(f"{name:34s} {t:9.3f} {t / t0:7.2f} {size / 1e6:10.3f} {size / s0:7.2f}")

    # per panel, default variant
    import matplotlib

    ctx = P.PlotContext.build(df, gamma_m=0.7, s_d_m=[0, 0, -1], g_mps2=9.81)
    print("\nper panel (svg, default bins):")
    with matplotlib.rc_context(P._RC):
        for fn in P.PLOTS:
            t, p = timed(lambda fn=fn: fn(ctx), args.repeat)
            print(f"  {fn.__name__:24s} {t:7.3f} s {len(p.markup or '') / 1e3:8.1f} kB")
    with tempfile.TemporaryDirectory() as d:
        from quadlog.report import write_report

        t, path = timed(lambda: write_report(d, summary, df), 1)
        print(f"\nwrite_report (default) {t:.3f} s -> {Path(path).stat().st_size / 1e6:.3f} MB")


if __name__ == "__main__":
    main()
