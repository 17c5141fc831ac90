"""Table I against the flyable gain set, side by side on each scenario.

    python benchmarks/flyable_table.py [--duration 15] [--workers 2] [--estimator vision]

Each paper scenario flies twice, as packaged (Table I gains, motor model off) and as its
``*_flyable`` variant (flyable gains, motor limits and lag on, scaled disturbances), with the
same seed and, by default, vision in the loop (render -> detect -> pose -> (6) -> Kalman at 20
Hz) for every scenario, Sims A-C included. Columns (quadlog.sim.flyable.flight_figures):
peak and RMS ||tau|| of the commands, the fraction of commands outside the quad-X mixer's
attainable set (for Table I, whose motor model is off, what *would* saturate), the minimum true
clearance |s_z| - gamma, the settling time (0.1 m band) and the steady-state (second half) RMS
of the position error ||s - s_ref|| (s_ref = s_d, its altitude where the CBF holds the vehicle
when the CBF is on) and of ||e_R||. Durations are capped by --duration (the flights are long).
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

PAIRS = ("sim_a", "sim_b", "sim_c", "exp_stationary", "exp_line", "exp_figure8", "landing",
         "landing_cbf_off")


def fly(args: tuple[str, str, float]) -> dict[str, Any]:
    from quadlog.sim import get_scenario, simulate
    from quadlog.sim.flyable import flight_figures
    from quadlog.sim.runner import SimulationError

    name, est, cap = args
    sc = get_scenario(name)
    dur = min(sc.duration_s, cap)
    try:
        r = simulate(sc, duration_s=dur, estimator=est, seed=1)
    except SimulationError as err:
        return {"name": name, "error": str(err).split(":")[-1].strip()}
    return {"name": name, **flight_figures(r).to_dict()}


def _fmt(x: float, spec: str) -> str:
    return "nan" if isinstance(x, float) and math.isnan(x) else format(x, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=15.0, help="cap per flight [s]")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--estimator", default="vision", choices=("vision", "noisy_truth"))
    a = ap.parse_args(argv)
    names = [n for p in PAIRS for n in (p, f"{p}_flyable")]
    with ProcessPoolExecutor(max_workers=a.workers) as ex:
        rows = list(ex.map(fly, [(n, a.estimator, a.duration) for n in names]))
    print(f"estimator {a.estimator}, seed 1, flights capped at {a.duration:g} s; "
          "steady state = second half")
    print("| scenario | gains | dur [s] | peak tau [N m] | RMS tau [N m] | outside authority "
          "| min clearance [m] | settling [s] | e_p RMS ss [m] | e_R RMS ss [rad] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fly_ = r["name"].endswith("_flyable")
        base = r["name"][:-8] if fly_ else r["name"]
        g = "flyable, motors on" if fly_ else "Table I, motors off"
        if "error" in r:
            print(f"| {base} | {g} | diverged: {r['error']} | | | | | | | |")
            continue
        print(f"| {base} | {g} | {r['duration_s']:.0f} | {_fmt(r['tau_peak_Nm'], '.3g')} | "
              f"{_fmt(r['tau_rms_Nm'], '.3g')} | {100 * r['outside_fraction']:.1f} % | "
              f"{r['min_clearance_m']:+.3f} | {_fmt(r['settling_time_s'], '.2f')} | "
              f"{_fmt(r['e_p_rms_ss_m'], '.3f')} | {_fmt(r['e_R_rms_ss_rad'], '.4f')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
