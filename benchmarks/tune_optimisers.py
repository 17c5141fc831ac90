"""The optimiser comparison behind quadlog tune's choice (docs/tune.md "Choosing the
optimiser"): Optuna's TPE against scipy's differential evolution on one problem, the same
budget, several seeds. A benchmark, not a test: prints a table.

    python benchmarks/tune_optimisers.py [--trials 48] [--seeds 1,2,3] [--duration 5]
                                         [--optimizers tpe,de]

The problem: three flyable landings (benchmarks/bench_tune.py's, ``--duration`` s each),
the space of bench_tune.py (kp, kv, alpha log-scaled, kr1), the default objective
(steady_rmse=1,settling=0.5, worst case over the flights) and constraints. For each optimiser
and seed: the best feasible objective after a third, two thirds and all of the budget, the
share of feasible trials, and the wall time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_tune import SPACE, make_logs

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=48)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--optimizers", default="tpe,de")
    a = ap.parse_args(argv)
    from quadlog.tune import tune

    logs = make_logs(a.duration)
    space = Path(tempfile.mkdtemp(prefix="tune_opt_")) / "space.toml"
    space.write_text(SPACE)
    marks = [a.trials // 3, 2 * a.trials // 3, a.trials]
    rows: dict[str, list[tuple[list[float], float, float]]] = {}
    for opt in a.optimizers.split(","):
        for seed in (int(s) for s in a.seeds.split(",")):
            t = time.perf_counter()
            r = tune(logs, space, trials=a.trials, seed=seed, optimizer=opt,
                     workers=a.workers, report=False)
            wall = time.perf_counter() - t
            best = []
            for m in marks:
                ok = [x.objective for x in r.trials[:m] if x.feasible and x.objective]
                best.append(min(ok) if ok else float("nan"))
            feas = sum(1 for x in r.trials if x.feasible) / max(1, len(r.trials))
            rows.setdefault(opt, []).append((best, feas, wall))
            print(f"{opt} seed {seed}: {len(r.trials)} trials, best feasible J after "
                  f"{marks}: {[round(b, 4) for b in best]}, feasible {100 * feas:.0f} %, "
                  f"{wall:.0f} s", flush=True)
    print(f"\nmean over seeds (J: lower is better; the flown gains score "
          f"{r.baseline['objective']:.3g}):")
    for opt, rs in rows.items():
        means = [statistics.fmean(x[0][i] for x in rs) for i in range(len(marks))]
        print(f"  {opt}: best J after {marks} trials = {[round(m, 4) for m in means]}; "
              f"feasible {100 * statistics.fmean(x[1] for x in rs):.0f} %; "
              f"{statistics.fmean(x[2] for x in rs):.0f} s per search")
    return 0


if __name__ == "__main__":
    sys.exit(main())
