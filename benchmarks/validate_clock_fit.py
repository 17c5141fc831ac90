"""Validation of the mocap clock fit (quadlog.estimation.mocap_clock) on short simulated
landings: the 18-case grid (12 s and 20 s landings, seeds 1-3, no offset / a +10 ms mocap clock
offset ([recording] clock_offset_s) / 5x the IMU noise). Each case passes when the fitted
offset is within max(3 ms, 2 sigma) of the truth, sigma is under 5 ms and nothing is removed
where the truth is 0. Not a test (18 simulations); tests/test_whatif_clock.py flies a
representative subset. Prints a table; exit 1 when a case fails.

    python benchmarks/validate_clock_fit.py [--durations 12 20] [--seeds 1 2 3]

The logs are simulated once and cached in the temp folder (the landing scenario with the noisy
onboard estimate, no images).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

CACHE = Path(tempfile.gettempdir()) / "quadlog_validate_clock"
CASES = {"none": (0.0, 1.0), "+10ms": (0.010, 1.0), "imu5x": (0.0, 5.0)}


def make_log(duration_s: float, seed: int, offset_s: float, noise: float) -> Path:
    import quadlog
    from quadlog.sim.runner import simulate_to_log
    from quadlog.sim.scenario import get_scenario

    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / (f"landing_{duration_s:g}s_s{seed}_off{1e3 * offset_s:g}ms_n{noise:g}_"
                    f"{quadlog.__version__}.mcap")
    if not path.exists():
        over: dict = {"duration_s": duration_s, "sensors": {"estimator": "noisy_truth"},
                      "recording": {"clock_offset_s": offset_s}}
        if noise != 1.0:
            over["sensors"]["imu"] = {"accel_noise": 0.05 * noise, "gyro_noise": 0.003 * noise}
        t = time.perf_counter()
        simulate_to_log(get_scenario("landing").with_overrides(over), path, images="none",
                        seed=seed)
        print(f"simulated {path.name} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", type=float, nargs="+", default=[12.0, 20.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    a = ap.parse_args(argv)
    from quadlog.whatif.load import reconstruct_log

    fails = 0
    print(f"{'log':>5} {'seed':>4} {'case':>6} {'truth ms':>8} {'fit ms':>8} {'sigma':>6} "
          f"{'removed':>8}  result")
    for d in a.durations:
        for seed in a.seeds:
            for case, (off, noise) in CASES.items():
                rec, _, _ = reconstruct_log(make_log(d, seed, off, noise))
                fit, sig = rec.mocap_clock_fit_s, rec.mocap_clock_fit_sigma_s
                ok = (fit is not None and sig is not None
                      and abs(fit - off) <= max(0.003, 2.0 * sig) and sig < 0.005
                      and (off != 0.0 or rec.mocap_clock_offset_s == 0.0))
                fails += not ok
                print(f"{d:>4g}s {seed:>4} {case:>6} {1e3 * off:>8.1f} "
                      f"{1e3 * (fit if fit is not None else float('nan')):>8.2f} "
                      f"{1e3 * (sig if sig is not None else float('nan')):>6.2f} "
                      f"{1e3 * rec.mocap_clock_offset_s:>8.2f}  {'ok' if ok else 'FAIL'}",
                      flush=True)
    print(f"{fails} case(s) failed")
    return 1 if fails else 0


if __name__ == "__main__":
    raise SystemExit(main())
