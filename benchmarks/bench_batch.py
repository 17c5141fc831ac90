"""Batch throughput: logs per minute with 1 and 2 local worker processes and through a Dask
LocalCluster with 2 workers.

    python benchmarks/bench_batch.py [--logs 8] [--duration 20] [--state-source logged]

Targets: >= 1.8x from 1 to 2 local workers; the Dask path within 15 % of local processes.
Every configuration replays the same simulated logs with --force (no cache hits); the best of
--repeat interleaved rounds is reported. Local timings
include starting the process pool (what `quadlog batch` pays); the Dask cluster is started
before the clock (the use case is an existing cluster) and warmed with one untimed task so that
its workers have imported quadlog, as a long-lived cluster's would have.
On a busy 2-core machine the numbers are indicative; rerun on a quiet one.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def make_logs(d: Path, n: int, duration_s: float, scenario: str) -> list[Path]:
    from quadlog.cli.main import run

    logs = []
    for i in range(n):
        p = d / f"flight_{i:02d}.mcap"
        if not p.exists():
            code = run(["simulate", scenario, "--out", str(p), "--format", "mcap", "--seed",
                        str(i), "--duration", str(duration_s), "--images", "none",
                        "--estimator", "noisy_truth"])
            if code != 0:
                sys.exit(f"quadlog simulate failed (exit {code})")
        logs.append(p)
    return logs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=8, help="number of simulated logs")
    ap.add_argument("--duration", type=float, default=20.0, help="flight length [s]")
    ap.add_argument("--scenario", default="sim_b")
    ap.add_argument("--state-source", default="logged")
    ap.add_argument("--repeat", type=int, default=2,
                    help="rounds; the best (shortest) wall time of each executor is reported, "
                         "rounds interleave the executors so that load changes hit all alike")
    ap.add_argument("--dask-profile", action="store_true",
                    help="leave Dask's statistical profiler on (default: off, as recommended)")
    ap.add_argument("--workdir", type=Path, default=None,
                    help="keep logs here between runs (default: a temporary folder)")
    ap.add_argument("--existing", nargs="+", default=None, metavar="LOG",
                    help="benchmark on these logs instead of simulating (with --config)")
    ap.add_argument("--config", type=Path, default=None,
                    help="config for --existing logs (default: the defaults)")
    args = ap.parse_args()

    from dask.distributed import LocalCluster

    from quadlog.batch import adhoc_pipeline, run_batch
    from quadlog.config import to_toml
    from quadlog.sim.scenario import get_scenario

    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench_batch_"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.existing:
        logs = [Path(p) for p in args.existing]
        flown = args.config
        print(f"{len(logs)} existing logs")
    else:
        logs = make_logs(work, args.logs, args.duration, args.scenario)
        print(f"{len(logs)} logs of {args.duration:g} s ({args.scenario}) ready in "
              f"{time.perf_counter() - t0:.1f} s in {work}")
        flown = work / "flown.toml"
        flown.write_text(to_toml(get_scenario(args.scenario).config, comments=False))

    def pipe(out: str):
        return adhoc_pipeline([str(p) for p in logs], config=flown, out_dir=work / out,
                              state_sources=[args.state_source])

    best: dict[tuple[str, int], float] = {}

    def timed(label: str, n_workers: int, **kw) -> None:
        t = time.perf_counter()
        res = run_batch(pipe(f"out_{label.replace(' ', '_')}_{n_workers}"), force=True, **kw)
        wall = time.perf_counter() - t
        if res.n_failed:
            sys.exit(f"{label}: {res.n_failed} runs failed: "
                     + "; ".join(r.reason or "" for r in res.results if r.status != "ok"))
        key = (label, n_workers)
        best[key] = min(best.get(key, float("inf")), wall)
        print(f"  round: {label} x{n_workers}: {wall:.2f} s", flush=True)

    import dask

    # Dask's statistical profiler samples every worker thread every 10 ms; on pure-Python replay
    # work it costs ~30 % here (docs/batch.md recommends turning it off on batch clusters).
    # --dask-profile keeps it on to show that cost.
    dask.config.set({"distributed.worker.profile.enabled": bool(args.dask_profile)})
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      protocol="tcp", dashboard_address=None) as cluster:
        run_batch(adhoc_pipeline([str(logs[0])], config=flown, out_dir=work / "warm",
                                 state_sources=[args.state_source]),
                  scheduler=cluster.scheduler_address, force=True)
        for _ in range(max(1, args.repeat)):
            timed("local", 1, workers=1)
            timed("local", 2, workers=2)
            timed("dask LocalCluster", 2, scheduler=cluster.scheduler_address)
    rows = [(label, w, len(logs), wall, 60.0 * len(logs) / wall)
            for (label, w), wall in best.items()]

    base = rows[0][4]
    local2 = rows[1][4]
    print(f"\ncpu cores: {os.cpu_count()}   python {sys.version.split()[0]}")
    print(f"{'executor':<20}{'workers':>8}{'logs':>6}{'wall s':>9}{'logs/min':>10}"
          f"{'vs 1 worker':>13}{'vs local x2':>13}")
    for label, w, n, wall, lpm in rows:
        print(f"{label:<20}{w:>8}{n:>6}{wall:>9.2f}{lpm:>10.1f}{lpm / base:>12.2f}x"
              f"{lpm / local2:>12.2f}x")
    print(f"\ntarget: local x2 >= 1.80x local x1 -> {local2 / base:.2f}x; "
          f"dask within 15 % of local x2 -> {100 * (rows[2][4] / local2 - 1):+.1f} %")


if __name__ == "__main__":
    main()
