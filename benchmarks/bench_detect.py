"""Benchmark: parallel AprilTag detection vs a plain single-process pupil-apriltags loop.

    python benchmarks/bench_detect.py [--frames 200] [--reps 3] [--workers 0]

Renders a stream of 640x480 frames (quadlog.vision.render; tag36h11, 0.2 m tag, 0.8-3 m, tilted
camera, mild noise), then measures on the SAME frames, in the same run:

* baseline: ``pupil_apriltags.Detector(quad_decimate=1, refine_edges=0, nthreads=1)`` in a plain
  ``for`` loop in this process;
* ``DetectPool`` (quadlog.vision.parallel) with the same detector settings, frames passed through
  shared memory (raw) and as JPEG bytes decoded in the workers;
* the default pipeline (pool + edge corner refinement);
* single-process pupil at quad_decimate 2, the OpenCV aruco backend, and the render time.

The machine may be shared, so baseline and pool runs are interleaved ``--reps`` times and both
the best-of ratio and the median of the paired ratios are printed. Pool start-up (workers
importing cv2 and building detectors) is reported separately; it is paid once per replay.

On Linux with ``sched_autogroup_enabled = 1`` every process of one login session shares one
scheduler share: while other sessions keep the cores busy, the pool's workers together get no
more CPU than the single loop, and the measured ratio collapses towards 1 whatever the pool
does. The script prints the cores each side actually used and the CPU-time bound (workers x
loop CPU/frame / worker CPU/frame), which is what the ratio becomes on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import cv2
import numpy as np


def render_stream(n: int, seed: int = 0) -> tuple[list[np.ndarray], list[float], list[float]]:
    from quadlog.camera import CameraModel
    from quadlog.config import CameraConfig
    from quadlog.geometry.so3 import exp_so3
    from quadlog.vision.render import flat_tag_pose, render_tag_frame

    cam = CameraModel.from_config(CameraConfig())
    rng = np.random.default_rng(seed)
    frames, times, cpus = [], [], []
    for i in range(n):
        z = 0.8 + 2.2 * (0.5 + 0.5 * np.sin(i / 15.0))
        R = exp_so3(rng.normal(0.0, 0.08, 3))
        pose = flat_tag_pose(np.r_[rng.uniform(-0.08, 0.08, 2) * z, 0.0], 0.02 * i)
        t0, c0 = time.perf_counter(), time.process_time()
        fr = render_tag_frame(cam, R, np.array([0.0, 0.0, -z]), pose, i % 10, 0.2, rng)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        frames.append(fr.gray)
    return frames, times, cpus


CPU: dict[str, list[float]] = {}


def time_loop(det, frames: list[np.ndarray], key: str = "") -> float:
    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    for f in frames:
        n += len(det.detect(f))
    dt = time.perf_counter() - t0
    CPU.setdefault(key, []).append(time.process_time() - c0)
    assert n > 0
    return dt


def time_pool(pool, frames) -> float:
    t0 = time.perf_counter()
    n = sum(len(r) for r in pool.map(frames))
    dt = time.perf_counter() - t0
    assert n > 0
    return dt


def _autogroup() -> str:
    try:
        with open("/proc/sys/kernel/sched_autogroup_enabled") as fh:
            return fh.read().strip()
    except OSError:
        return "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--workers", type=int, default=0, help="0: one per core")
    args = ap.parse_args()

    from quadlog.config import VisionConfig
    from quadlog.vision.detect import OpenCVDetector, _safe_pupil_class
    from quadlog.vision.parallel import DetectPool, default_workers

    workers = args.workers or default_workers()
    frames, rt, rc = render_stream(args.frames)
    n = len(frames)
    jpgs = [cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes() for f in frames]
    print(f"{n} frames 640x480, {workers} workers, {os.cpu_count()} cpus, "
          f"load average {os.getloadavg()[0]:.2f}")

    # pupil_apriltags.Detector itself, with only its destructor fixed (see detect.py)
    base = _safe_pupil_class()(families="tag36h11", nthreads=1, quad_decimate=1.0,
                               refine_edges=0)
    raw = VisionConfig(quad_decimate=1.0, refine_edges=False, corner_refine="none")
    t0 = time.perf_counter()
    pool = DetectPool(raw, workers).start()
    startup = time.perf_counter() - t0
    pool_ref = DetectPool(VisionConfig(), workers).start()

    loops, pools, pools_jpg, pools_ref = [], [], [], []
    for _ in range(args.reps):  # interleaved, so load changes hit both sides alike
        loops.append(time_loop(base, frames, "loop"))
        c_before, n_before = pool.detect_cpu_s, pool.frames_done
        pools.append(time_pool(pool, frames))
        CPU.setdefault("pool", []).append(
            (pool.detect_cpu_s - c_before) / (pool.frames_done - n_before) * n)
        pools_jpg.append(time_pool(pool, jpgs))
        pools_ref.append(time_pool(pool_ref, frames))
    # block-interleaved: alternate 25-frame blocks of loop and pool so that load changes on a
    # shared machine hit both sides alike (the pool pays a pipeline fill/drain per block)
    blk_loop = blk_pool = 0.0
    for _ in range(args.reps):
        for i in range(0, n, 25):
            blk = frames[i:i + 25]
            t0 = time.perf_counter()
            for f in blk:
                base.detect(f)
            blk_loop += time.perf_counter() - t0
            t0 = time.perf_counter()
            for _r in pool.map(blk):
                pass
            blk_pool += time.perf_counter() - t0
    pool.close()
    pool_ref.close()

    from quadlog.vision.detect import PupilDetector

    dec2 = min(time_loop(PupilDetector(quad_decimate=2.0, corner_refine="none"), frames)
               for _ in range(args.reps))
    ocv = min(time_loop(OpenCVDetector(), frames) for _ in range(args.reps))

    def fps(t: float) -> float:
        return n / t

    rows = [
        ("plain loop, pupil-apriltags (decimate 1)", min(loops)),
        (f"DetectPool x{workers}, raw frames (shared memory)", min(pools)),
        (f"DetectPool x{workers}, JPEG bytes (decoded in workers)", min(pools_jpg)),
        (f"DetectPool x{workers}, default (+ edge corner refine)", min(pools_ref)),
        ("single process, pupil decimate 2", dec2),
        ("single process, OpenCV aruco (subpix)", ocv),
    ]
    print(f"\n{'what':58s} {'fps':>8s} {'ms/frame':>9s} {'vs loop':>8s}")
    for name, t in rows:
        print(f"{name:58s} {fps(t):8.1f} {1e3 * t / n:9.2f} {min(loops) / t:7.2f}x")
    paired = [a / b for a, b in zip(loops, pools, strict=True)]
    print(f"\nparallel speed-up (raw frames): best-of {min(loops) / min(pools):.2f}x, "
          f"median of paired reps {statistics.median(paired):.2f}x, "
          f"block-interleaved {blk_loop / blk_pool:.2f}x (target >= 1.8x on 2 cores)")
    loop_cpu = 1e3 * min(CPU["loop"]) / n
    pool_cpu = 1e3 * min(CPU["pool"]) / n
    print(f"CPU per frame: loop {loop_cpu:.2f} ms, inside a pool worker {pool_cpu:.2f} ms; "
          f"CPU-bound bound on an idle machine: {workers * loop_cpu / pool_cpu:.2f}x")
    loop_cores = statistics.median(c / w for c, w in zip(CPU["loop"], loops, strict=True))
    pool_cores = statistics.median(c / w for c, w in zip(CPU["pool"], pools, strict=True))
    print(f"cores used: loop {loop_cores:.2f} (1.00 idle), pool {pool_cores:.2f} "
          f"({workers:.2f} idle); speed-up per core used "
          f"{(min(loops) / min(pools)) * loop_cores / max(pool_cores, 1e-9):.2f}x")
    print(f"sched_autogroup_enabled = {_autogroup()}: with 1, all processes of this session "
          "share one CPU share, so under load from other sessions the pool cannot get more "
          "CPU than the single loop did; rerun on a quiet machine for the real ratio")
    print(f"pupil decimate 1 -> 2: {min(loops) / dec2:.2f}x faster single-process")
    print(f"pool start-up: {startup:.2f} s (once per pool)")
    print(f"render: median {1e3 * statistics.median(rt):.2f} ms/frame, "
          f"mean {1e3 * statistics.mean(rt):.2f} ms/frame wall; CPU median "
          f"{1e3 * statistics.median(rc):.2f} ms/frame (budget 5 ms)")


if __name__ == "__main__":
    main()
