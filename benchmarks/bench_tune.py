"""quadlog tune's speed: 200 trials over 3 flights of 30 s with the replayed-error estimator.
Target (after the compiled re-flight core): <= 20 s on the 2-core machine. A benchmark, not a
test: prints the times.

    python benchmarks/bench_tune.py [--trials 200] [--duration 30] [--workers 2]

1. Simulates (once, cached in the temp folder) three landings of ``--duration`` s
   (landing_flyable: the motor model on, 100 Hz control, the noisy onboard estimate logged so
   that replayed-error is possible; seeds 1-3, fan winds 0.25 / 0.31 / 0.37 m/s), no images.
2. Times one re-flight of one flight in this process (the unit of work) and then
   ``tune(logs, space, trials=N, ...)`` end to end (reconstruction, baselines, the search,
   the holdout-free best, tune.json, best.toml, regress.toml; no report), in a fresh output
   folder (nothing resumed), with ``--workers`` processes; prints the wall time (the
   reconstruction and baselines apart from the search), the re-flights per second and the
   ratio to the 20 s target (with fewer ``--trials``, the search's time scaled to 200).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

CACHE = Path(tempfile.gettempdir()) / "quadlog_bench_tune"
SPACE = ('[space]\n"controller.kp" = { low = 0.4, high = 1.6 }\n'
         '"controller.kv" = { low = 0.2, high = 1.0 }\n'
         '"controller.alpha" = { low = 1.0, high = 20.0, log = true }\n'
         '"controller.kr1" = { low = 4.0, high = 16.0 }\n')
TARGET_S = 20.0


def make_logs(duration_s: float) -> list[Path]:
    import quadlog
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario

    CACHE.mkdir(parents=True, exist_ok=True)
    out = []
    for seed, wind in ((1, 0.25), (2, 0.31), (3, 0.37)):
        p = CACHE / f"landing_{int(duration_s)}s_{seed}_{quadlog.__version__}.mcap"
        if not p.exists():
            t = time.perf_counter()
            sc = get_scenario("landing_flyable").with_overrides(
                {"disturbance": {"fan": {"speed_ref": wind}}})
            simulate_to_log(sc, p, fmt="mcap", images="none", seed=seed,
                            duration_s=duration_s, estimator="noisy_truth")
            print(f"simulated {p.name} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
        out.append(p)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    from quadlog.tune import tune
    from quadlog.tune.flights import load_flight
    from quadlog.tune.search import TrialTask, fly

    logs = make_logs(a.duration)
    f = load_flight(logs[0], None, estimator="replayed-error")
    task = TrialTask("one", f.inputs, f.config, "replayed-error", f.limits, 1000.0, 0.7)
    fly(task)  # warm-up (imports)
    t = time.perf_counter()
    fly(task)
    one = time.perf_counter() - t
    work = Path(tempfile.mkdtemp(prefix="bench_tune_"))
    (work / "space.toml").write_text(SPACE)
    marks: dict[str, float] = {}

    def stage(text: str) -> None:
        marks.setdefault(text.split(":")[0].split(" ")[0], time.perf_counter())

    try:
        t = time.perf_counter()
        r = tune(logs, work / "space.toml", trials=a.trials, seed=1, workers=a.workers,
                 out_dir=work / "out", report=False, on_stage=stage)
        wall = time.perf_counter() - t
    finally:
        shutil.rmtree(work, ignore_errors=True)
    n = sum(t.flown for t in r.trials)
    print(f"one re-flight of a {a.duration:g} s flight ({f.inputs.n} steps), this process: "
          f"{one:.3f} s")
    print(f"tune: {a.trials} trials x {len(logs)} flights of {a.duration:g} s "
          f"(replayed-error, {a.workers} workers): {wall:.1f} s wall, {n} re-flights, "
          f"{n / wall:.1f} re-flights/s; best J = "
          f"{r.best.objective if r.best is not None else 'none'}")
    setup = marks.get("searching", t) - t
    search = wall - setup
    print(f"  reconstruction and baselines {setup:.1f} s, search and files {search:.1f} s")
    scale = 200 * 3 / max(1, a.trials * len(logs))
    est = setup + search * scale
    print(f"target: 200 trials x 3 flights <= {TARGET_S:g} s; this run "
          + (f"{wall / TARGET_S:.1f}x the target" if scale == 1 else
             f"with the search scaled to 200 trials: ~{est:.0f} s ({est / TARGET_S:.1f}x)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
