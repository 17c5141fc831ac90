"""Replay speed and memory. A benchmark, not a test: prints a table.

    python benchmarks/bench_replay.py [--duration 60] [--mem 30,120] [--sources ...] [--pairs 5]

1. Simulates (once, cached in the temp folder) the ``landing`` scenario at 200 Hz control with
   20 Hz JPEG frames: a 60 s log for the timings, 30 s and 120 s logs for memory.
2. Wall time of ``replay()`` for each state source against the flight time.
3. The detection floor measured in the same run on the same cores: the log's frames read and
   decoded (``Log.iter_images``) and pushed through ``quadlog.vision.parallel.DetectPool``
   with the same worker count the replay uses, nothing else. The vision replay's ratio to it is
   the figure of merit (target <= 1.3: detection overlapped with everything else). Both
   children import their modules before the clock starts (``WARM_IMPORTS``) and start their
   worker pools inside it; one more vision row puts the replay's imports inside the clock too
   (a cold ``quadlog replay``).
4. Peak resident memory of the replaying process (ru_maxrss) for the 30 s and 120 s logs, for
   the CLI job (``quadlog replay --out``: the traces go to traces.parquet while the loop runs,
   images are streamed) and for ``replay()`` returning the traces in memory (which grow with
   the log by design: the DataFrame is what it returns); and the growth per minute of flight.

Every measurement runs in a fresh subprocess so that they do not share caches or pools.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENARIO = "landing"
CACHE = Path(tempfile.gettempdir()) / "quadlog_bench_replay"


def _scenario(duration_s: float):  # noqa: ANN202
    from quadlog.sim.scenario import get_scenario

    sc = get_scenario(SCENARIO)
    return sc.with_overrides({"rates": {"control_hz": 200.0, "camera_hz": 20.0}}).replace(
        duration_s=duration_s)


def make_log(duration_s: float) -> Path:
    """Simulate (or reuse) a log of ``duration_s`` seconds."""
    import quadlog
    from quadlog.config import config_hash
    from quadlog.sim.runner import simulate_to_log

    CACHE.mkdir(parents=True, exist_ok=True)
    # the cache key names the config and the package version: a log simulated by an older
    # quadlog (e.g. without /sim/config) is not reused
    key = f"{config_hash(_scenario(duration_s).config)[:8]}_{quadlog.__version__}"
    path = CACHE / f"{SCENARIO}_200hz_{int(duration_s)}s_{key}.mcap"
    if not path.exists():
        t = time.perf_counter()
        simulate_to_log(_scenario(duration_s), path, fmt="mcap", images="jpeg",
                        estimator="noisy_truth", overwrite=True)
        print(f"  simulated {path.name} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    return path


#: what replay() imports on first use (filterpy, imported when the Kalman filter is built,
#: pulls in scipy.stats: ~0.5-1 s of CPU on this machine). Imported before the clock starts
#: unless --cold: the detection floor's child also imports its modules before its clock,
#: and a batch worker or notebook pays them once.
WARM_IMPORTS = ("quadlog.replay.api", "quadlog.estimation.onboard", "quadlog.estimation.kalman",
                "filterpy.kalman", "quadlog.controllers.stack", "quadlog.vision",
                "quadlog.vision.pose", "quadlog.vision.parallel", "quadlog.metrics",
                "quadlog.bagio")


def child_replay(log: str, source: str, duration_s: float, cold: bool = False) -> dict:
    import importlib

    from quadlog.replay import replay

    if not cold:
        for m in WARM_IMPORTS:
            importlib.import_module(m)
    cfg = _scenario(duration_s).config
    t = time.perf_counter()
    r = replay(log, config=cfg, state_source=source, report=False, overlay=False)
    wall = time.perf_counter() - t
    return {"wall_s": wall, "n_steps": r.summary.n_steps, "cpu_s": time.process_time(),
            "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "warnings": r.summary.warnings[:3]}


def child_detect(log: str, duration_s: float) -> dict:
    """Detection alone over the log's frames, fed the way the vision replay feeds them
    (encoded bytes decoded by the workers when the log holds CompressedImage frames)."""
    from quadlog.bagio import open_log
    from quadlog.replay.api import _encoded_frames
    from quadlog.vision.parallel import DetectPool

    cfg = _scenario(duration_s).config
    with open_log(log) as lg:
        t = time.perf_counter()
        n = sum(1 for _ in lg.iter_images())
        decode = time.perf_counter() - t
    with open_log(log) as lg:
        # the replay's detector: the same [vision] settings and the log's camera model (the
        # corner refinement sees the lens model); no pose, no estimator, no control loop
        camera = lg.camera_model(cfg.camera)
    with open_log(log) as lg, DetectPool(cfg.vision, 0, camera=camera) as pool:
        frames = _encoded_frames(lg, cfg, "header") or lg.iter_images()
        t = time.perf_counter()
        for _ in pool.map(fr.gray for fr in frames):
            pass
        detect = time.perf_counter() - t
        workers = pool.workers
    return {"frames": n, "decode_s": decode, "detect_s": detect, "workers": workers}


def _run_child(*args: str) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True,
                         text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"child {args} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--mem", default="30,120", help="log lengths [s] for the memory rows")
    ap.add_argument("--sources", default="logged,mocap,detections,vision")
    ap.add_argument("--pairs", type=int, default=5, help="floor / vision run pairs")
    ap.add_argument("--child", nargs="+")
    a = ap.parse_args()
    if a.child:
        kind = a.child[0]
        if kind in ("replay", "replay_cold"):
            res = child_replay(a.child[1], a.child[2], float(a.child[3]), kind == "replay_cold")
        elif kind == "cli":
            res = child_cli(a.child[1], a.child[2])
        else:
            res = child_detect(a.child[1], float(a.child[2]))
        print(json.dumps(res))
        return

    print(f"bench_replay: {os.cpu_count()} cores, scenario {SCENARIO} (200 Hz control, "
          "20 Hz JPEG frames)", flush=True)
    log = make_log(a.duration)
    print(f"\n{a.duration:g} s log ({log.stat().st_size / 1e6:.1f} MB)")
    print(f"{'source':<12}{'steps':>8}{'wall [s]':>10}{'x real time':>13}")
    walls = {}
    for src in a.sources.split(","):
        r = _run_child("replay", str(log), src, str(a.duration))
        walls[src] = r["wall_s"]
        print(f"{src:<12}{r['n_steps']:>8}{r['wall_s']:>10.2f}{a.duration / r['wall_s']:>13.1f}",
              flush=True)
    # the floor and the vision replay alternately, --pairs times: the machine is shared and
    # its speed drifts by 10-30 % between runs, so each vision run is divided by the floor
    # run next to it (paired ratios, their median), besides the best of each
    floors, visions = [], []
    for _ in range(a.pairs if "vision" in walls else 1):
        d = _run_child("detect", str(log), str(a.duration))
        floors.append(d["detect_s"])
        if "vision" in walls:
            visions.append(_run_child("replay", str(log), "vision", str(a.duration))["wall_s"])
    print(f"\ndetection floor: {d['frames']} frames, decode only {d['decode_s']:.2f} s, "
          f"DetectPool ({d['workers']} workers, the replay's detector, frames as the replay "
          f"feeds them) {min(floors):.2f} s (runs: {', '.join(f'{x:.2f}' for x in floors)})")
    if visions:
        paired = sorted(v / f for v, f in zip(visions, floors, strict=True))
        runs = ", ".join(f"{x:.2f}" for x in visions)
        print(f"vision replay {min(visions):.2f} s (runs: {runs})")
        print(f"vision / floor: best / best = {min(visions) / min(floors):.2f}; paired runs: "
              f"median {paired[len(paired) // 2]:.2f} (each: "
              f"{', '.join(f'{x:.2f}' for x in paired)}) (target <= 1.3)")
        cold = _run_child("replay_cold", str(log), "vision", str(a.duration))
        print(f"vision replay with its imports inside the clock (a cold `quadlog replay`): "
              f"{cold['wall_s']:.2f} s; / best floor = {cold['wall_s'] / min(floors):.2f}")

    # peak memory: the CLI job (all outputs written; the traces go to traces.parquet while the
    # loop runs) and the library call that returns the traces as an in-memory DataFrame
    durs = [float(x) for x in a.mem.split(",") if x]
    print("\npeak RSS of the replaying process [MB] (ru_maxrss)")
    print(f"{'log [s]':<10}{'source':<10}{'quadlog replay --out':>22}{'replay() in memory':>20}")
    peaks: dict[tuple[str, str], list[float]] = {}
    for dur in durs:
        lg = make_log(dur)
        for src in ("logged", "vision"):
            c = _run_child("cli", str(lg), src, str(dur))["maxrss_mb"]
            r = _run_child("replay", str(lg), src, str(dur))["maxrss_mb"]
            peaks.setdefault(("cli", src), []).append(c)
            peaks.setdefault(("api", src), []).append(r)
            print(f"{dur:<10g}{src:<10}{c:>22.0f}{r:>20.0f}", flush=True)
    if len(durs) > 1:
        span_min = (durs[-1] - durs[0]) / 60.0
        for src in ("logged", "vision"):
            c, r = peaks[("cli", src)], peaks[("api", src)]
            print(f"growth per minute of flight, {src}: CLI {(c[-1] - c[0]) / span_min:+.1f} MB, "
                  f"replay() {(r[-1] - r[0]) / span_min:+.1f} MB "
                  f"(the returned traces alone: {98 * 8 * 200 * 60 / 1e6:.1f} MB/min)")


def child_cli(log: str, source: str) -> dict:
    """``quadlog replay LOG --state-source SOURCE --out TMP -q`` in this process (so that
    ru_maxrss is the replaying process's own, not a worker's)."""
    from quadlog.cli.main import run

    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        code = run(["replay", log, "--state-source", source, "--out", out, "-q"])
        wall = time.perf_counter() - t
    if code != 0:
        raise RuntimeError(f"quadlog replay exited with {code}")
    return {"wall_s": wall,
            "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


if __name__ == "__main__":
    main()
