"""The flyable gain set (quadlog.sim.flyable.FLYABLE_GAINS) re-derived by quadlog tune: the
grid it was chosen from (pipelines/tune/flyable_grid.toml) searched on flights that flew it.

    python benchmarks/tune_flyable.py [--trials 40] [--duration 8] [--workers 2]

1. Simulates (once, cached in the temp folder) the two flyable flights of the original search
   that have vision in the loop and the CBF on: landing_flyable (moving target, s_d below
   gamma) and exp_stationary_flyable (fan), ``--duration`` s, seed 1, the flyable gains, with
   the onboard estimate logged (replayed-error re-flies them with the flight's own vision
   error), no images kept.
2. Runs ``tune`` over the grid with the objective ``attitude=1,torque=1`` (e_R RMS and peak
   torque: the quietness the grid's pick rewarded), worst case over the two flights, the
   default constraints (clearance >= 0 against gamma, no divergence, >= 99 % of the commands
   attainable, settled).
3. Prints the best trial, the flown gains' score (1 per term: they are the baseline), and
   where the flyable set ranks among the feasible trials.

Measured: see docs/tune.md "The flyable gain set, re-derived".
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

CACHE = Path(tempfile.gettempdir()) / "quadlog_tune_flyable"
FLIGHTS = ("landing_flyable", "exp_stationary_flyable")
SPACE = Path(__file__).resolve().parents[1] / "pipelines" / "tune" / "flyable_grid.toml"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    import quadlog
    from quadlog.sim.flyable import FLYABLE_GAINS
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario
    from quadlog.tune import tune

    CACHE.mkdir(parents=True, exist_ok=True)
    logs = []
    for name in FLIGHTS:
        p = CACHE / f"{name}_{int(a.duration)}s_{quadlog.__version__}.mcap"
        if not p.exists():
            t = time.perf_counter()
            simulate_to_log(get_scenario(name), p, fmt="mcap", images="none", seed=1,
                            duration_s=a.duration, estimator="vision")
            print(f"simulated {p.name} in {time.perf_counter() - t:.0f} s", file=sys.stderr)
        logs.append(p)
    t = time.perf_counter()
    r = tune(logs, SPACE, objective="attitude=1,torque=1", trials=a.trials, seed=a.seed,
             workers=a.workers, report=False, out_dir=CACHE / f"tune_{int(a.duration)}s")
    wall = time.perf_counter() - t
    keys = [p.key for p in r.space.params]
    flyable = {k: float(FLYABLE_GAINS[k.split(".")[1]]) for k in keys}
    seen: dict[tuple, object] = {}
    for x in r.trials:  # one per distinct point (TPE asks a categorical point again)
        seen.setdefault(tuple(sorted(x.values.items())), x)
    feas: list = sorted((x for x in seen.values() if x.feasible), key=lambda x: x.objective or 0.0)
    print(f"{len(r.trials)} trials ({len(seen)} distinct points of 64), {len(feas)} feasible "
          f"points, {wall:.0f} s; the flown (flyable) gains score {r.baseline['objective']:.4g}")
    for f in r.flights:
        print(f"  {f.name}: fidelity RMSE {f.fidelity.get('position_rmse_m')}, "
              f"{'used' if f.used else 'excluded: ' + str(f.excluded)}")
    for x in feas[:5]:
        print(f"  trial {x.number}: J = {x.objective:.4g}, clearance {x.clearance_m:+.3f} m, "
              + ", ".join(f"{k.split('.')[1]} = {v:g}" for k, v in x.values.items()))
    rank = next((i for i, x in enumerate(feas) if x.values == flyable), None)
    print("flyable set " + ("not among the trials" if rank is None else
                            f"ranks {rank + 1} of {len(feas)} feasible points"))
    # the hand-made grid had the HOSM gains together: (3, 4.5, 3.3) or (2, 2, 1)
    grid = [x for x in feas if (x.values["controller.kx1"], x.values["controller.kx2"],
                                x.values["controller.kx3"]) in ((3.0, 4.5, 3.3), (2.0, 2.0, 1.0))]
    if grid:
        g = grid[0]
        print(f"best of the hand-made grid's points flown ({len(grid)} feasible): J = "
              f"{g.objective:.4g}, " + ", ".join(f"{k.split('.')[1]} = {v:g}"
                                                  for k, v in g.values.items())
              + ("  (the flyable set)" if g.values == flyable else ""))
    if r.best is not None:
        print("best: " + ", ".join(f"{k} = {v:g}" for k, v in r.best.values.items())
              + ("  (the flyable set)" if r.best.values == flyable else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
