"""Batch what-if variants of one log: one shared reconstruction and baseline re-flight
(quadlog.batch.executor.run_whatif_group) against one per variant (run_whatif_task on each
variant alone, what the batch did before), in this process, the same tasks with force.

    python benchmarks/bench_batch_whatif.py [--variants 3] [--duration 20] [--repeat 2]

Prints the wall time of each way (best of --repeat interleaved rounds) and their ratio; the
first, untimed round compiles the re-flight loop. On a busy 2-core machine the numbers are
indicative; quote `uptime` with them.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0, help="flight length [s]")
    ap.add_argument("--scenario", default="sim_b")
    ap.add_argument("--estimator", default="ideal")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--keep", default="summary.json,report.html,traces.parquet,replay.mcap")
    args = ap.parse_args()

    from quadlog.batch import load_pipeline, plan_tasks
    from quadlog.batch.executor import group_whatif_tasks, run_whatif_group, run_whatif_task
    from quadlog.cli.main import run

    with tempfile.TemporaryDirectory() as td:
        d = Path(td)
        log = d / "flight.mcap"
        if run(["simulate", args.scenario, "--out", str(log), "--duration",
                str(args.duration), "--seed", "1", "--images", "none", "--estimator",
                "noisy_truth", "--quiet"]) != 0:
            sys.exit("quadlog simulate failed")
        keep = ", ".join(f'"{k}"' for k in args.keep.split(","))
        body = [f'logs = ["{log.as_posix()}"]', "[outputs]", 'dir = "out"', f"keep = [{keep}]"]
        for i in range(args.variants):
            body += [f"[variants.kp_{i}]", 'mode = "whatif"',
                     f'estimator = "{args.estimator}"',
                     f"controller = {{ kp = {2.0 + 0.5 * i} }}"]
        (d / "p.toml").write_text("\n".join(body) + "\n")
        tasks = [replace(t, force=True) for t in plan_tasks(load_pipeline(d / "p.toml"))]
        (group,) = group_whatif_tasks(tasks)

        def each() -> None:
            for t in tasks:
                assert run_whatif_task(t).status == "ok"

        def shared() -> None:
            assert all(r.status == "ok" for r in run_whatif_group(group).results)

        shared()  # untimed: compiles the re-flight loop, warms the reader
        best = {"per variant": float("inf"), "shared": float("inf")}
        for _ in range(args.repeat):
            for name, fn in (("per variant", each), ("shared", shared)):
                t0 = time.perf_counter()
                fn()
                best[name] = min(best[name], time.perf_counter() - t0)
    print(f"{args.variants} what-if variants of one {args.duration:g} s log "
          f"(estimator {args.estimator}, keep {args.keep}), best of {args.repeat}:")
    for name, t in best.items():
        print(f"  {name:12s} {t:7.2f} s")
    print(f"  ratio per variant / shared: {best['per variant'] / best['shared']:.2f}x")


if __name__ == "__main__":
    main()
