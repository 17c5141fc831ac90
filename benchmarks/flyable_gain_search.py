"""The documented search behind the flyable gain set (quadlog.sim.flyable.FLYABLE_GAINS).

    python benchmarks/flyable_gain_search.py [--workers 2] [--quick]

Method: a grid over the simulator, with the motor model on (PX4 saturation, 30 ms lag), around a
design point derived from the equations (docs/equations.md "A flyable gain set"):

* outer loop (23) linearised, e'' = -b1 kp e - (b1 + b2) kv e': b1 = 3, b2 = 2 (tilt <= 27 deg,
  f in [7, 22] N from the tanh terms), kp = 0.75;
* attitude (35)-(36) linearised per axis: P = (kr2 + kr3) kr1 + kr2 kr3, D = kr2 + kr3 + J kr1;
  kr2 = 1.5, kr3 = 0.5 (the appendix's conditions hold with c1 = 1, sigma1 = 0.6);
* beta = 0.3: (36) integrates beta sign(ebar) at beta N m/s per axis, Table I's 1 N m/s would
  sweep the 0.235 N m yaw authority in a quarter of a second.

The grid varies what the search found to matter: kr1 (attitude bandwidth against the outer loop's
crossover: time-scale separation), alpha (13)'s feedthrough alpha e_v and M_b's steady value
eta2/alpha in the CBF, the HOSM gains (28) (x3 enters tau through J dOmega_d) and kv.

Each candidate flies, briefly: sim_a_flyable and sim_b_flyable (ideal measurements, 12 s),
landing_flyable and exp_stationary_flyable (vision in the loop, 8 s). It passes when every
flight meets quadlog.sim.flyable's bounds and keeps its qualitative result (A enters gamma, B and
the CBF landing do not). Among the passing candidates the search picks the smallest
J = max over the vision flights of (e_R RMS / 0.05, tau RMS / (0.2 x authority))
    + (landing_flyable's min clearance) / 0.2 m
(quiet flights, and a landing that comes as close to gamma as the CBF allows: s_d asks for
0.4 m, below gamma). Prints one line per candidate (the first is Table I, for reference) and the
winner. Measured (2-core machine, loaded: ~5 min): Table I fails every flight; all 16 grid
points pass; the winner is kr1 = 8, alpha = 3, kx = (2, 2, 1), kv = 0.4 (J = 0.69; the
runner-up kr1 = 8, alpha = 3, kx = (3, 4.5, 3.3) has J = 0.83; kr1 = 16 doubles the torque RMS
and puts up to 4.2 % of Sim A's commands outside the authority, alpha = 1.5 holds the CBF
landing ~0.3 m above gamma).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

FLIGHTS = (("sim_a_flyable", "noisy_truth", 12.0), ("sim_b_flyable", "noisy_truth", 12.0),
           ("landing_flyable", "vision", 8.0), ("exp_stationary_flyable", "vision", 8.0))
GRID = {"kr1": (8.0, 16.0), "alpha": (1.5, 3.0),
        "kx": ((3.0, 4.5, 3.3), (2.0, 2.0, 1.0)), "kv": (0.4, 0.55)}


def _ideal(name: str) -> dict[str, Any]:
    from quadlog.sim.compare import IDEAL_SENSORS

    return IDEAL_SENSORS if name.startswith("sim_") else {}


def fly(args: tuple[dict[str, float], str, str, float]) -> dict[str, Any]:
    """One flight of one candidate -> its figures (or diverged)."""
    from quadlog.sim import get_scenario, simulate
    from quadlog.sim.flyable import flight_figures
    from quadlog.sim.runner import SimulationError

    gains, name, est, dur = args
    sc = get_scenario(name).with_overrides(_ideal(name)).with_overrides(
        {"config": {"controller": gains}})
    try:
        r = simulate(sc, duration_s=dur, estimator=est, seed=1)
    except SimulationError:
        return {"name": name, "diverged": True}
    ff = flight_figures(r)
    return {"name": name, "diverged": False, "figures": ff.to_dict(),
            "failures": ff.failures(vision=est == "vision"),
            "cbf": bool(sc.config.controller.cbf)}


def judge(rows: list[dict[str, Any]]) -> tuple[bool, float, list[str]]:
    """(passes, objective J, reasons) of one candidate's flights."""
    why: list[str] = []
    J = 0.0
    clearance = math.nan
    for r in rows:
        if r["diverged"]:
            why.append(f"{r['name']} diverged")
            continue
        f = r["figures"]
        why += [f"{r['name']}: {x}" for x in r["failures"]]
        entered = f["min_clearance_m"] < 0.0
        if r["cbf"] == entered:
            why.append(f"{r['name']}: {'enters' if entered else 'does not enter'} gamma")
        if f["estimator"] == "vision":
            J = max(J, f["e_R_rms_ss_rad"] / 0.05,
                    f["tau_rp_rms_ss_Nm"] / (0.2 * f["rp_authority_Nm"]))
        if r["name"] == "landing_flyable":
            clearance = f["min_clearance_m"]
    return not why, J + clearance / 0.2, why


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the first 2 candidates only")
    a = ap.parse_args(argv)
    cands = []
    for kr1, alpha, kx, kv in itertools.product(*GRID.values()):
        cands.append({"alpha": alpha, "b1": 3.0, "b2": 2.0, "kp": 0.75, "kv": kv,
                      "kx1": kx[0], "kx2": kx[1], "kx3": kx[2], "kr1": kr1, "kr2": 1.5,
                      "kr3": 0.5, "beta": 0.3})
    if a.quick:
        cands = cands[:2]
    # reference row: Table I (the [controller] defaults) with the same motor model; it fails
    from quadlog.config import ControllerConfig

    t1 = ControllerConfig()
    cands.insert(0, {k: float(getattr(t1, k)) for k in cands[0]})
    jobs = [(c, n, e, d) for c in cands for (n, e, d) in FLIGHTS]
    with ProcessPoolExecutor(max_workers=a.workers) as ex:
        out = list(ex.map(fly, jobs))
    best: tuple[float, dict[str, float]] | None = None
    k = len(FLIGHTS)
    for i, c in enumerate(cands):
        ok, J, why = judge(out[i * k:(i + 1) * k])
        short = {key: c[key] for key in ("kr1", "alpha", "kx1", "kx2", "kx3", "kv")}
        figs = [r["figures"] for r in out[i * k:(i + 1) * k] if not r["diverged"]]
        vis = [f for f in figs if f["estimator"] == "vision"]
        worst = (f"max e_R {max((f['e_R_rms_ss_rad'] for f in vis), default=math.nan):.4f} rad, "
                 f"max tau_rp {max((f['tau_rp_rms_ss_Nm'] for f in vis), default=math.nan):.3f}"
                 f" N m (vision); max outside "
                 f"{100 * max((f['outside_fraction'] for f in figs), default=math.nan):.1f} %")
        print(f"{json.dumps(short)}  {'PASS' if ok else 'fail'}  J = {J:.3f}  {worst}"
              + ("" if ok else "  (" + "; ".join(why[:3]) + ")"), flush=True)
        if ok and (best is None or J < best[0]):
            best = (J, c)
    if best is None:
        print("no candidate passes")
        return 1
    print("winner:", json.dumps(best[1]), f"J = {best[0]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
