"""Main-process CPU of the vision replay's detection stream. Prints a table.

    python benchmarks/bench_pose_workers.py [--log PATH] [--reps 3]

The replay's main process runs the control loop; every CPU-second it spends on detection
results is taken from the detection workers on a 2-core machine. This measures, on the 60 s
``landing`` log of benchmarks/bench_replay.py (frames fed as encoded JPEG bytes, as
``quadlog.replay.api._encoded_frames`` feeds them, through ``DetectPool`` with the replay's
camera override), the parent's cost per log of:

* ``_take``: taking each frame's result off its future and turning it into ``list[Detection]``
  (``time.process_time`` around it, which counts every thread of the process during the call,
  and ``time.thread_time``, the calling thread alone);
* ``pose``: the target's pose (choose_target + make_pose(estimate_pose)) as the onboard
  estimator does it, in the parent (mode ``main``) or read from the worker's result (``worker``,
  ``DetectPool(pose=PoseSpec(...))``);
* ``parent total``: process CPU of the parent over the whole stream (all its threads: the
  executor's feeder and result threads pickle and unpickle the payloads).

Each mode runs in a fresh subprocess; modes alternate ``--reps`` times, best of each is shown.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path


def child(log: str, mode: str) -> dict:
    from quadlog.bagio import open_log
    from quadlog.estimation.onboard import choose_target, make_pose
    from quadlog.replay.api import _encoded_frames
    from quadlog.sim.scenario import get_scenario
    from quadlog.vision import estimate_pose
    from quadlog.vision.parallel import DetectPool

    cfg = get_scenario("landing").with_overrides(
        {"rates": {"control_hz": 200.0, "camera_hz": 20.0}}).config
    with open_log(log) as lg:
        camera = lg.camera_model(cfg.camera)
        kw = {}
        if mode == "worker":
            from quadlog.vision.parallel import PoseSpec

            kw["pose"] = PoseSpec(camera, cfg.vision)
        pool = DetectPool(cfg.vision, 0, max_in_flight=16, camera=camera, **kw)
        pool.start()
        take = pool._take
        acc = {"take_proc": 0.0, "take_thread": 0.0, "pose_proc": 0.0}

        def timed_take(fut):  # noqa: ANN001, ANN202
            c0, t0 = time.process_time(), time.thread_time()
            r = take(fut)
            acc["take_proc"] += time.process_time() - c0
            acc["take_thread"] += time.thread_time() - t0
            return r

        pool._take = timed_take
        pose_main = make_pose(estimate_pose, camera, cfg.vision)
        frames = _encoded_frames(lg, cfg, "header")
        if frames is None:
            raise SystemExit(f"{log}: no CompressedImage frames")
        n = n_tags = n_pose = 0
        c0, w0 = time.process_time(), time.perf_counter()
        for dets in pool.map(fr.gray for fr in frames):
            p0 = time.process_time()
            if mode == "worker":
                tp = dets.pose if dets.pose_solved else None
            else:
                det = choose_target(dets, int(cfg.vision.target_id))
                tp = pose_main(det) if det is not None else None
            acc["pose_proc"] += time.process_time() - p0
            n += 1
            n_tags += len(dets)
            n_pose += tp is not None
        total = time.process_time() - c0
        wall = time.perf_counter() - w0
        pool.close()
    return {"frames": n, "tags": n_tags, "poses": n_pose, "parent_cpu_s": total,
            "wall_s": wall, **acc}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--log", default=None,
                    help="default: bench_replay.py's 60 s landing log (simulated if missing)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--modes", default="main,worker")
    ap.add_argument("--child", nargs=2)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(child(*a.child)))
        return
    if a.log is None:
        sys.path.insert(0, str(Path(__file__).parent))
        from bench_replay import make_log

        a.log = str(make_log(60.0))
    if not Path(a.log).exists():
        raise SystemExit(f"{a.log} missing")
    modes = a.modes.split(",")
    runs: dict[str, list[dict]] = {m: [] for m in modes}
    for _ in range(a.reps):
        for m in modes:
            out = subprocess.run([sys.executable, __file__, "--child", a.log, m],
                                 capture_output=True, text=True, check=False)
            if out.returncode != 0:
                raise RuntimeError(f"mode {m} failed:\n{out.stderr[-2000:]}")
            runs[m].append(json.loads(out.stdout.strip().splitlines()[-1]))
    r0 = runs[modes[0]][0]
    print(f"bench_pose_workers: {Path(a.log).name}, {r0['frames']} frames, {r0['tags']} tags; "
          f"CPU seconds of the parent per log, best of {a.reps}")
    cols = ("take_proc", "take_thread", "pose_proc", "parent_cpu_s", "wall_s")
    print(f"{'mode':<8}" + "".join(f"{c:>14}" for c in cols) + f"{'poses':>8}")
    for m in modes:
        best = {c: min(r[c] for r in runs[m]) for c in cols}
        print(f"{m:<8}" + "".join(f"{best[c]:>14.3f}" for c in cols)
              + f"{runs[m][0]['poses']:>8}")


if __name__ == "__main__":
    main()
