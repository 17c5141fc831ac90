"""What-if speed: one candidate on a 60 s log (200 Hz control, replayed-error) against the
logged-state replay of the same log, both without report and overlay, measured in the same run.
Target: whatif <= 3x replay. A benchmark, not a test: prints a table.

    python benchmarks/bench_whatif.py [--duration 60] [--repeat 3] [--scenario sim_b]

1. Simulates (once, cached in the temp folder) the scenario (default Sim B; landing_flyable
   flies the motor model: per-motor limits, PX4's saturation and the motors' lag, which the
   re-flight then flies too) at 200 Hz control with the noisy onboard estimate (the log has
   /estimator/relative_state, so replayed-error is possible), no images.
2. Times ``replay(log, state_source="logged", report=False, overlay=False, out_dir=...)`` and
   ``whatif(log, candidates=[kp x 1.5], report=False, overlay=False, out_dir=...)`` (the
   reconstruction, the baseline and the candidate re-flights, figures, whatif.json and the
   traces), alternately, after one warm-up call of each (imports and the executor's
   forkserver are outside the clock); the best of ``--repeat`` runs of each is reported, with
   the re-flights in parallel processes (the default) and in this process (``workers=1``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

CACHE = Path(tempfile.gettempdir()) / "quadlog_bench_whatif"


def make_log(duration_s: float, scenario: str = "sim_b") -> Path:
    import quadlog
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario

    sc = get_scenario(scenario).with_overrides({
        "rates": {"control_hz": 200.0},
        "sensors": {"noisy_truth": {"position_noise": 0.005, "velocity_noise": 0.02}}})
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"{scenario}_200hz_{int(duration_s)}s_{quadlog.__version__}.mcap"
    if not path.exists():
        t = time.perf_counter()
        simulate_to_log(sc, path, fmt="mcap", images="none", seed=1, duration_s=duration_s,
                        estimator="noisy_truth")
        print(f"simulated {path.name} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default="sim_b",
                    help="the simulated flight (sim_b: the issue's case; landing_flyable: the "
                         "motor model on)")
    a = ap.parse_args(argv)
    from quadlog.config import load_config
    from quadlog.replay import replay
    from quadlog.whatif import whatif

    log = make_log(a.duration, a.scenario)
    cand = ("kp_up", _on(load_config(), log))  # outside the clock
    tmp = Path(tempfile.mkdtemp(prefix="bench_whatif_"))

    def run_replay() -> float:
        t = time.perf_counter()
        replay(log, state_source="logged", out_dir=tmp / "replay", report=False, overlay=False)
        return time.perf_counter() - t

    runs: dict[str, str] = {}

    def run_whatif(workers: int | None) -> float:
        t = time.perf_counter()
        r = whatif(log, candidates=[cand], out_dir=tmp / "whatif", report=False,
                   overlay=False, workers=workers)
        el = time.perf_counter() - t
        for run in r.runs:  # a diverged run stops early: the time would not be comparable
            runs[run.name] = run.status + (f" at {run.diverged_t_s:.1f} s"
                                           if run.diverged_t_s is not None else "")
        return el

    try:
        run_replay()
        run_whatif(None)  # warm-up: imports, the forkserver
        t_rep, t_par, t_ser = [], [], []
        for _ in range(a.repeat):
            t_rep.append(run_replay())
            t_par.append(run_whatif(None))
            t_ser.append(run_whatif(1))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rep, par, ser = min(t_rep), min(t_par), min(t_ser)
    print(f"log: {log.name} ({a.duration:g} s, 200 Hz control, best of {a.repeat}); runs: "
          + ", ".join(f"{k} {v}" for k, v in runs.items()))
    print(f"{'run':<44}{'wall [s]':>10}{'x replay':>10}")
    print(f"{'replay --state-source logged (no report/overlay)':<44}{rep:>10.2f}{1.0:>10.2f}")
    print(f"{'whatif, 1 candidate, parallel re-flights':<44}{par:>10.2f}{par / rep:>10.2f}")
    print(f"{'whatif, 1 candidate, in process (--workers 1)':<44}{ser:>10.2f}{ser / rep:>10.2f}")
    ok = min(par, ser) / rep <= 3.0
    print(f"target whatif <= 3x replay: {'met' if ok else 'NOT met'} "
          f"({min(par, ser) / rep:.2f}x)")
    return 0


def _on(cfg, log):  # noqa: ANN001, ANN202
    """The candidate as the flown config with kp x 1.5 (the log's /sim/config + the change;
    Sim B's kp = 3 -> 4.5)."""
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    with open_log(str(log)) as lg:
        flown, _ = resolve_config(lg, log, None)
    return flown.with_overrides({"controller": {"kp": 1.5 * float(flown.controller.kp)}})


if __name__ == "__main__":
    sys.exit(main())
