"""The 60 min logged replay: peak memory and time against a 6 min one (linear?). A benchmark,
not a test: prints a table.

    python benchmarks/bench_replay_long.py [--minutes 6,60] [--base 60]

1. Takes bench_whatif's 60 s log (sim_b_flyable at 200 Hz control, noisy onboard estimate, no
   images; simulated once and cached in the temp folder) and writes logs of ``--minutes`` by
   concatenation: the base log's messages repeated back to back, each copy's log times and
   header stamps moved by the base's length plus one control period (so the command grid
   stays uniform), the one-off messages (/sim/config, /sim/estimator, camera_info) once.
   (Simulating 60 min at today's ~3x real time would take 20 min.) The joins are jumps of the
   vehicle's state, so the replay's commands differ from the logged ones for a moment after
   each join: the figures are the memory and the time, not the verdicts.
2. Runs ``quadlog replay LOG --state-source logged --out DIR`` (the CLI job: traces to
   traces.parquet while the loop runs, inputs file-backed; report.html and replay.mcap too,
   ``--no-report`` / ``--no-overlay`` on request) in a fresh process per log, and reports its
   wall time, CPU time and peak resident memory (ru_maxrss of the child).

The machine's load (os.getloadavg) is printed with the table: on a shared machine the wall
times move with it; the CPU times less so.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

CACHE = Path(tempfile.gettempdir()) / "quadlog_bench_replay_long"


def concatenated(base: Path, copies: int, out: Path) -> Path:
    """``copies`` copies of ``base`` back to back (see the module docstring)."""
    if out.exists():
        return out
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from quadlog.bagio.decode import stamp_kind

    with open(base, "rb") as fh:
        reader = make_reader(fh)
        summ = reader.get_summary()
        assert summ is not None and summ.statistics is not None
        t0, t1 = summ.statistics.message_start_time, summ.statistics.message_end_time
        counts = summ.statistics.channel_message_counts
        cmd = [c for c in summ.channels.values() if c.topic == "/controller/command"]
        period = 5_000_000
        if cmd:  # the command grid's period
            n = counts.get(cmd[0].id, 0)
            period = int(round((t1 - t0) / max(n - 1, 1))) if n > 1 else period
        shift = (t1 - t0) + period
        header = {cid: stamp_kind(summ.schemas[c.schema_id].name,
                                  summ.schemas[c.schema_id].data.decode(errors="replace"))
                  == "header" for cid, c in summ.channels.items()}
        tmp = out.with_suffix(".part")
        with open(tmp, "wb") as fo:
            w = Writer(fo, compression=CompressionType.ZSTD, chunk_size=1 << 20)
            w.start(profile="ros2", library="quadlog bench_replay_long")
            sids = {sid: w.register_schema(s.name, s.encoding, s.data)
                    for sid, s in summ.schemas.items()}
            cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id],
                                            c.metadata) for cid, c in summ.channels.items()}
            for k in range(copies):
                off = k * shift
                for _sch, ch, msg in reader.iter_messages(log_time_order=True):
                    if counts.get(ch.id, 0) <= 1 and k:
                        continue  # one-off messages once
                    data = msg.data
                    if header[ch.id] and off and data[1] == 1:  # CDR little-endian header
                        sec = int.from_bytes(data[4:8], "little", signed=True)
                        ns = (sec * 1_000_000_000 + int.from_bytes(data[8:12], "little")
                              + off)
                        data = (data[:4] + (ns // 1_000_000_000).to_bytes(4, "little",
                                                                           signed=True)
                                + (ns % 1_000_000_000).to_bytes(4, "little") + data[12:])
                    w.add_message(cids[ch.id], msg.log_time + off, data,
                                  msg.publish_time + off, msg.sequence)
            w.finish()
        tmp.rename(out)
    return out


def child(log: str, out_dir: str, flags: list[str]) -> None:
    from quadlog.cli.main import run

    if "--no-clock-fit" in flags:  # a diagnostic: the replay without the mocap clock fit
        flags = [f for f in flags if f != "--no-clock-fit"]
        import quadlog.replay.clock as clock

        clock.replay_clock = lambda *a, **k: (clock.not_fitted("benchmark: not fitted"), 0.0)

    t, c = time.perf_counter(), time.process_time()
    code = run(["replay", log, "--state-source", "logged", "--out", out_dir, "-q", *flags])
    print(f"RESULT {code} {time.perf_counter() - t:.3f} {time.process_time() - c:.3f} "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0:.1f}", flush=True)


def measure(log: Path, flags: list[str]) -> tuple[int, float, float, float]:
    d = tempfile.mkdtemp(prefix="bench_long_")
    try:
        p = subprocess.run([sys.executable, __file__, "--child", str(log), d, *flags],
                           capture_output=True, text=True, check=False)
        line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
        if not line:
            sys.exit(f"the replay of {log} failed:\n{p.stderr[-2000:]}")
        code, wall, cpu, rss = line[-1].split()[1:]
        return int(code), float(wall), float(cpu), float(rss)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], sys.argv[4:])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", default="6,60", help="log lengths [min], comma separated")
    ap.add_argument("--base", type=float, default=60.0, help="the repeated log's length [s]")
    ap.add_argument("--no-report", action="store_true")
    ap.add_argument("--no-overlay", action="store_true")
    ap.add_argument("--no-clock-fit", action="store_true",
                    help="a diagnostic: skip the mocap clock fit (quadlog.replay.clock), to "
                         "see the rest of the replay's memory")
    a = ap.parse_args(argv)
    from bench_whatif import make_log

    base = make_log(a.base, "sim_b_flyable")
    CACHE.mkdir(parents=True, exist_ok=True)
    flags = ((["--no-report"] if a.no_report else []) + (["--no-overlay"] if a.no_overlay
                                                          else [])
             + (["--no-clock-fit"] if a.no_clock_fit else []))
    # a first replay of the base log outside the table: a fresh cache folder (any change of
    # quadlog's sources starts one) is compiled there, not in the first measured row
    measure(concatenated(base, 1, CACHE / f"{base.stem}_x1.mcap"), flags)
    load0 = os.getloadavg()
    rows = []
    for m in [float(x) for x in a.minutes.split(",")]:
        copies = max(1, int(round(m * 60 / a.base)))
        log = concatenated(base, copies, CACHE / f"{base.stem}_x{copies}.mcap")
        code, wall, cpu, rss = measure(log, flags)
        rows.append((copies * a.base / 60, log.stat().st_size / 1e6, code, wall, cpu, rss))
    load1 = os.getloadavg()
    print(f"quadlog replay --state-source logged --out DIR {' '.join(flags)}".rstrip())
    print(f"{'flight':>8} {'log MB':>8} {'exit':>5} {'wall s':>8} {'cpu s':>8} {'x real':>7} "
          f"{'peak RSS MB':>12}")
    for mins, mb, code, wall, cpu, rss in rows:
        print(f"{mins:>6.0f} m {mb:>8.0f} {code:>5} {wall:>8.1f} {cpu:>8.1f} "
              f"{mins * 60 / wall:>7.0f} {rss:>12.0f}")
    if len(rows) >= 2:
        (m0, *_r0, w0, c0, r0), (m1, *_r1, w1, c1, r1) = rows[0], rows[-1]
        print(f"{m1:.0f} min against {m0:.0f} min: {m1 / m0:.0f}x the flight, "
              f"{w1 / w0:.1f}x the wall time, {c1 / c0:.1f}x the CPU time, "
              f"peak RSS {r1 - r0:+.0f} MB")
    print(f"load average (1 min) before/after: {load0[0]:.2f} / {load1[0]:.2f} on "
          f"{os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
