"""Write throughput of LogWriter per format: messages/s, MB/s, and seconds of flight per second.

The workload is the simulator's default sensor mix for ``--duration`` seconds of flight: IMU
400 Hz, two mocap bodies at 120 Hz, command 500 Hz, relative state 100 Hz, truth (two odometries
and three vectors) at 100 Hz, tag pose 20 Hz, and optionally 640x480 frames at 20 Hz (raw or
JPEG). The baseline, measured in the same run, is mcap's own writer storing the same number of
already-serialised payloads (no message building, no frame conversion): the ratio shows what the
typed, frame-converting path costs on top of raw container writing.

A second table times ``write_overlay`` (the replay's /quadlog/... MCAP) on a synthetic 500 Hz
trace with every INTERFACES.md column: rows/s and messages/s, against the same raw-mcap
baseline, and the same traces without the bodies' poses (no pose topics, no /tf): what they
cost.

Run: ``python benchmarks/bench_write.py [--duration 5] [--repeat 3]``; numbers on a loaded
2-core machine are indicative.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from quadlog.bagio.writer import LogWriter
from quadlog.geometry.so3 import exp_so3

RATES_HZ = {"imu": 400, "mocap_vehicle": 120, "mocap_target": 120, "command": 500,
            "relative_state": 100, "truth": 100, "tag_pose": 20}


def events(duration_s: float, images: bool) -> list[tuple[int, str]]:
    ev: list[tuple[int, str]] = []
    rates = dict(RATES_HZ)
    if images:
        rates["image"] = 20
    for name, hz in rates.items():
        n = int(duration_s * hz)
        ev += [(int(round(k * 1e9 / hz)) + 1_000_000_000, name) for k in range(n)]
    ev.sort()
    return ev


def run_writer(path: Path, fmt: str, ev: list[tuple[int, str]], enc: str) -> tuple[int, float]:
    R = exp_so3(np.array([0.1, -0.2, 0.3]))
    # a textured but compressible frame (gradient plus noise), like a rendered tag scene
    rng = np.random.default_rng(0)
    frame = ((np.add.outer(np.arange(480), np.arange(640)) // 3) % 256
             + rng.integers(0, 8, (480, 640))).clip(0, 255).astype(np.uint8)
    v = np.array([0.1, 0.2, -0.3])
    n = 0
    t0 = time.perf_counter()
    with LogWriter(path, fmt, image_encoding=enc) as w:
        for t, name in ev:
            if name == "imu":
                w.imu(t, R, v, v)
            elif name in ("mocap_vehicle", "mocap_target"):
                w.pose(name, t, v, R)
            elif name == "command":
                w.command(t, 14.7, v)
            elif name == "relative_state":
                w.relative_state(t, v, v)
            elif name == "tag_pose":
                w.tag_pose(t, v, R)
            elif name == "image":
                w.image(t, frame)
            else:
                w.truth_odom("truth_vehicle", t, v, v, R, v)
                w.truth_odom("truth_target", t, v, v, R, v)
                w.truth_vector("truth_d_f", t, v)
                w.truth_vector("truth_d_tau", t, v)
                w.truth_vector("truth_eta_f", t, v)
                n += 4
            n += 1
    return n, time.perf_counter() - t0


def run_baseline(path: Path, payloads: list[tuple[int, int, bytes]]) -> float:
    """Raw mcap writer, one channel per topic, given already-serialised payloads."""
    from mcap.writer import CompressionType, Writer

    t0 = time.perf_counter()
    with path.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="baseline")
        sid = w.register_schema("x", "ros2msg", b"")
        cids: dict[int, int] = {}
        for ch, t, data in payloads:
            if ch not in cids:
                cids[ch] = w.register_channel(f"/c{ch}", "cdr", sid)
            w.add_message(cids[ch], t, data, t)
        w.finish()
    return time.perf_counter() - t0


def payloads_of(path: Path) -> list[tuple[int, int, bytes]]:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        return [(m.channel_id, m.log_time, m.data)
                for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]


def overlay_traces(duration_s: float):  # -> pandas.DataFrame
    import pandas as pd

    from quadlog.bagio.overlay import BODY_VECTORS, SCALARS, WORLD_VECTORS

    n = int(duration_s * 500)
    rng = np.random.default_rng(0)
    cols = {"stamp_ns": 1_000_000_000 + np.arange(n, dtype=np.int64) * 2_000_000,
            "f": rng.uniform(5, 25, n)}
    for name in (*WORLD_VECTORS, *BODY_VECTORS, "tau", "tau_log"):
        for a in "xyz":
            cols[f"{name}_{a}"] = rng.normal(size=n)
    cols["f_log"] = cols["f"]
    Rd = exp_so3(rng.normal(0, 0.3, (n, 3)))
    for r in range(3):
        for c in range(3):
            cols[f"R_d_{r}{c}"] = Rd[:, r, c]
    for c in SCALARS:
        cols[c] = rng.normal(size=n)
    # the bodies' poses (the replay's truth columns): /quadlog/*_pose and /tf
    for body in ("vehicle", "target"):
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        for a in "xyz":
            cols[f"p_{body}_{a}"] = rng.normal(size=n)
        for i, a in enumerate("xyzw"):
            cols[f"q_{body}_{a}"] = q[:, i]
    return pd.DataFrame(cols)


def bench_overlay(tmp: Path, duration_s: float, repeat: int) -> None:
    from quadlog.bagio.overlay import write_overlay

    tr = overlay_traces(duration_s)
    log = tr["stamp_ns"].to_numpy() + 1000
    best = None
    for r in range(repeat):
        t0 = time.perf_counter()
        st = write_overlay(tmp / f"ov_{r}.mcap", tr, log)
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    assert best is not None
    nmsg = sum(st.written.values())
    bdt = min(run_baseline(tmp / f"ovb_{r}.mcap", payloads_of(tmp / "ov_0.mcap"))
              for r in range(repeat))
    print(f"\noverlay: {len(tr)} rows (500 Hz, {duration_s:.1f} s), {len(st.written)} topics")
    print(f"{'rows/s':>9} {'msgs/s':>9} {'x realtime':>10} {'vs raw mcap':>11}")
    print(f"{len(tr) / best:>9.0f} {nmsg / best:>9.0f} {duration_s / best:>10.1f} "
          f"{bdt / best:>11.3f}")
    # what the poses and /tf cost: the same traces without the pose columns, in the same run
    bare = tr.drop(columns=[c for c in tr.columns if c.startswith(("p_", "q_"))])
    nbest = min(_timed(lambda r=r: write_overlay(tmp / f"ovn_{r}.mcap", bare, log))
                for r in range(repeat))
    print(f"without the poses and /tf: {nbest:.3f} s; with them {best:.3f} s "
          f"(ratio {best / nbest:.2f})")


def _timed(fn) -> float:  # noqa: ANN001
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def size_of(path: Path) -> int:
    if path.is_dir():
        return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    return path.stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="seconds of flight per run")
    ap.add_argument("--repeat", type=int, default=3, help="best of N")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_write_"))
    suffix = {"mcap": ".mcap", "bag": ".bag", "ros2": ""}
    try:
        run_writer(tmp / "warmup.mcap", "mcap", events(0.5, True), "jpeg")  # imports, caches
        rows = []
        for images, enc in ((False, "raw"), (True, "raw"), (True, "jpeg")):
            ev = events(args.duration, images)
            # baseline: the same payloads (taken from an mcap run) through mcap's raw writer
            ref = tmp / f"ref_{images}_{enc}.mcap"
            run_writer(ref, "mcap", ev, enc)
            payloads = payloads_of(ref)
            payload_mb = sum(len(d) for _, _, d in payloads) / 1e6
            bdt = min(run_baseline(tmp / f"base_{images}_{enc}_{r}.mcap", payloads)
                      for r in range(args.repeat))
            for fmt in ("mcap", "bag", "ros2"):
                best: tuple[int, float, int] | None = None
                for r in range(args.repeat):
                    p = tmp / f"{fmt}_{images}_{enc}_{r}{suffix[fmt]}"
                    n, dt = run_writer(p, fmt, ev, enc)
                    if best is None or dt < best[1]:
                        best = (n, dt, size_of(p))
                assert best is not None
                n, dt, size = best
                rows.append((fmt, enc if images else "none", n, n / dt, payload_mb / dt,
                             size / 1e6, args.duration / dt, bdt / dt))
        print(f"flight {args.duration:.1f} s per run, best of {args.repeat}; MB/s = serialised "
              "payload per wall second; ratio = raw-mcap-writer time / LogWriter time")
        print(f"{'format':<6} {'images':<6} {'msgs':>7} {'msgs/s':>9} {'MB/s':>8} "
              f"{'file MB':>8} {'x realtime':>10} {'vs raw mcap':>11}")
        for fmt, label, n, mps, mbps, fmb, rt, ratio in rows:
            print(f"{fmt:<6} {label:<6} {n:>7d} {mps:>9.0f} {mbps:>8.2f} {fmb:>8.2f} {rt:>10.1f} "
                  f"{ratio:>11.3f}")
        bench_overlay(tmp, args.duration, args.repeat)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
