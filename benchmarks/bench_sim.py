"""Simulator speed: seconds of flight per second of wall clock (x real time).

    python benchmarks/bench_sim.py [--duration S] [--repeat N]

Rows (each the best of --repeat runs, same seed):
  plant only        the RK4 plant (4a)-(4d) at 1 kHz, plain floats, beside the obvious numpy
                    small-array version written here (the baseline, same run): the ratio is the
                    speed-up of the float implementation
  closed loop       sim_b: plant + IMU/mocap + noisy_truth estimate + ControllerStack, no log
  + log (mcap)      the same, written to MCAP with every topic, no images
  + 20 Hz rendering rendering 640x480 frames at 20 Hz, every message handed to a null sink
  + frames written  the same, written to MCAP with JPEG frames
  vision in loop    landing: render -> detect -> pose -> (6) -> Kalman onboard, no log
  vision + log      the same with JPEG frames written to MCAP

Targets (2-core machine): >= 20x without images, >= 5x with 20 Hz rendering. Numbers
on a loaded machine are indicative; rerun on a quiet one.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from quadlog.config import VehicleConfig
from quadlog.sim import get_scenario, simulate
from quadlog.sim.plant import QuadPlant
from quadlog.sim.runner import simulate_to_log


def numpy_plant(duration_s: float, h: float = 1e-3) -> np.ndarray:
    """Baseline: RK4 of (4a)-(4d) with numpy 3-vectors and 3x3 matrices (R re-projected)."""
    veh = VehicleConfig()
    m, g, J = veh.m, veh.g, veh.J_array
    Ji = np.linalg.inv(J)
    e3 = np.array([0.0, 0.0, 1.0])

    def hat(w: np.ndarray) -> np.ndarray:
        return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])

    def f(x: tuple, f_N: float, tau: np.ndarray) -> tuple:
        p, v, R, w = x
        return (v, -f_N * (R @ e3) / m + g * e3, R @ hat(w), Ji @ (tau - np.cross(w, J @ w)))

    x = (np.zeros(3), np.zeros(3), np.eye(3), np.array([0.1, -0.2, 0.3]))
    tau = np.array([0.001, 0.0, -0.001])
    for _ in range(int(round(duration_s / h))):
        k1 = f(x, m * g, tau)
        k2 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k1, strict=True)), m * g, tau)
        k3 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k2, strict=True)), m * g, tau)
        k4 = f(tuple(a + h * b for a, b in zip(x, k3, strict=True)), m * g, tau)
        x = tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
                  for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True))
        U, _, Vt = np.linalg.svd(x[2])
        x = (x[0], x[1], U @ Vt, x[3])
    return x[0]


def float_plant(duration_s: float, h: float = 1e-3) -> np.ndarray:
    veh = VehicleConfig()
    pl = QuadPlant(veh, max_step_s=h)
    pl.set_state(0.0, [0, 0, 0], [0, 0, 0], np.eye(3), [0.1, -0.2, 0.3])
    pl.advance(duration_s, veh.m * veh.g, (0.001, 0.0, -0.001))
    return pl.p


class NullSink:
    """Accepts every message and drops it: isolates simulation + rendering from writing."""

    def __getattr__(self, name: str):  # noqa: ANN204
        return lambda *a, **k: None


def best(fn, repeat: int) -> tuple[float, float]:
    """(wall, CPU) seconds of the fastest of ``repeat`` runs. CPU time is shown too because
    on a shared machine the wall clock includes waiting for a core."""
    ts = []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append((time.perf_counter() - t, time.process_time() - c))
    return min(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="flight seconds per run")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    D, N = a.duration, a.repeat
    sim_b = get_scenario("sim_b")
    landing = get_scenario("landing")
    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))

    rows: list[tuple[str, tuple[float, float], str]] = []
    t_np = best(lambda: numpy_plant(D), N)
    t_fl = best(lambda: float_plant(D), N)
    rows.append(("plant only, numpy baseline", t_np, ""))
    rows.append(("plant only, plain floats", t_fl,
                 f"{t_np[1] / t_fl[1]:.1f}x the numpy baseline (CPU)"))
    rows.append(("closed loop (sim_b, noisy_truth)",
                 best(lambda: simulate(sim_b, duration_s=D), N), "target >= 20x"))
    k = iter(range(10**6))
    rows.append(("+ log (mcap, no images)", best(lambda: simulate_to_log(
        sim_b, tmp / f"a{next(k)}.mcap", fmt="mcap", images="none", duration_s=D), N), ""))
    rows.append(("+ 20 Hz rendering, messages dropped", best(lambda: simulate(
        sim_b, duration_s=D, render_frames=True, sink=NullSink()), N), "target >= 5x"))
    rows.append(("+ 20 Hz frames (jpeg), written", best(lambda: simulate_to_log(
        sim_b, tmp / f"b{next(k)}.mcap", fmt="mcap", images="jpeg", duration_s=D), N), ""))
    rows.append(("vision in loop (landing)", best(lambda: simulate(landing, duration_s=D), N),
                 ""))
    rows.append(("vision in loop + log (jpeg)", best(lambda: simulate_to_log(
        landing, tmp / f"c{next(k)}.mcap", fmt="mcap", images="jpeg", duration_s=D), N), ""))
    print(f"{D:g} s of flight per run, best of {N}; x real time = flight s / elapsed s")
    print(f"{'mode':<36} {'x (wall)':>9} {'x (CPU)':>9}  note")
    for name, (w, c), note in rows:
        print(f"{name:<36} {D / w:>9.1f} {D / c:>9.1f}  {note}")


if __name__ == "__main__":
    main()
