"""Read throughput of quadlog.bagio against plain loops over the underlying libraries.

    python benchmarks/bench_read.py [--seconds 60] [--repeat 3] [--log PATH ...]

Writes one synthetic flight (IMU 400 Hz, mocap 200 Hz, command 100 Hz, relative state 100 Hz)
with quadlog's LogWriter as MCAP (ROS2), ROS1 .bag and a rosbag2 folder (mcap storage), copies
it into a rosbag2 sqlite3 folder and a ROS1-encoded MCAP, then times, in the same run:
- quadlog: ``open_log`` + ``read`` of every role (decoded, frame-converted numpy arrays);
- the library's plain loop, decoded: mcap ``iter_decoded_messages`` (mcap_ros2) for MCAP,
  mcap_ros1 for the ROS1-encoded MCAP, rosbags ``AnyReader.messages`` + ``deserialize`` for
  .bag and the rosbag2 folders;
- the library's plain loop, raw bytes only (no decoding; a lower bound on any reader's cost).
A second table: ``Log.read_many`` of all the scalar roles a log has (one pass) against ``read()``
of each role (one pass per role), process CPU time, for every format and, with ``--log PATH``,
for a given log as well (there the replay's roles, camera_info included).
A third table (MCAP-based logs): one ``read_many`` through the bulk path (chunk batches found
through the MessageIndex, numpy decoding: ``McapSource.iter_batches``, ``bulk_decode_cdr``)
against the same ``read_many`` with the batches switched off (message by message, struct),
process CPU time; ``--log`` logs read the replay's roles.
Ratios are baseline_time / quadlog_time (> 1: quadlog faster). Targets: >= 0.9 against the
decoded loop for every format, >= 3 for ROS1 .bag against rosbags. Numbers on a busy 2-core
machine are indicative; the best of ``--repeat`` runs is kept.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROLES = ("imu", "mocap_vehicle", "command", "relative_state")
SCALAR_ROLES = ("imu", "command", "relative_velocity", "tag_pose", "relative_state",
                "truth_vehicle", "truth_target", "mocap_vehicle", "mocap_target", "truth_d_f",
                "truth_d_tau", "truth_eta_f")
#: what ``quadlog replay`` reads (quadlog/replay/inputs.py)
REPLAY_ROLES = ("imu", "command", "relative_velocity", "tag_pose", "relative_state",
                "truth_vehicle", "truth_target", "mocap_vehicle", "mocap_target", "truth_eta_f",
                "camera_info")


def make_logs(d: Path, seconds: float) -> dict[str, Path]:
    from quadlog.bagio import LogWriter
    from quadlog.geometry import so3

    rng = np.random.default_rng(0)
    n = int(seconds * 400)
    R = so3.exp_so3(rng.normal(size=(n, 3)) * 0.2)
    out = {}
    for fmt, name in (("mcap", "flight.mcap"), ("bag", "flight.bag"), ("ros2", "flight_ros2")):
        p = d / name
        with LogWriter(p, fmt=fmt, overwrite=True) as w:
            for i in range(n):
                t = 10**9 + i * 2_500_000
                w.imu(t, R[i], rng.normal(size=3), rng.normal(size=3))
                if i % 2 == 0:
                    w.pose("mocap_vehicle", t, rng.normal(size=3), R[i])
                if i % 4 == 0:
                    w.command(t, 14.7, rng.normal(size=3) * 0.1)
                    w.relative_state(t, rng.normal(size=3), rng.normal(size=3))
        out[fmt] = p
    out["ros2-db3"] = _to_db3(out["mcap"], d / "flight_db3")
    out["mcap-ros1"] = _bag_to_ros1_mcap(out["bag"], d / "flight_ros1.mcap")
    return out


def _to_db3(src: Path, dst: Path) -> Path:
    """The same CDR messages in a rosbag2 sqlite3 folder (rosbags' writer)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with src.open("rb") as fh, Writer(dst, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns: dict = {}
        for sch, ch, msg in make_reader(fh).iter_messages(log_time_order=True):
            if ch.id not in conns:
                conns[ch.id] = w.add_connection(ch.topic, sch.name, typestore=store)
            w.write(conns[ch.id], msg.log_time, msg.data)
    return dst


def _bag_to_ros1_mcap(src: Path, dst: Path) -> Path:
    """The .bag's ROS1 messages in an MCAP (what `mcap convert` makes): ros1msg schemas."""
    from mcap.writer import Writer
    from rosbags.rosbag1 import Reader

    with Reader(src) as r, dst.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1")
        chans = {}
        for c in r.connections:
            name = c.msgtype.replace("/msg/", "/")
            sid = w.register_schema(name, "ros1msg", c.msgdef.data.encode())
            chans[c.id] = w.register_channel(c.topic, "ros1", sid)
        for c, t, raw in r.messages():
            w.add_message(chans[c.id], log_time=t, data=raw, publish_time=t)
        w.finish()
    return dst


def size_of(p: Path) -> int:
    return sum(f.stat().st_size for f in p.iterdir()) if p.is_dir() else p.stat().st_size


def best(fn: Callable[[], int], repeat: int,
         clock: Callable[[], float] = time.perf_counter) -> tuple[float, int]:
    times, n = [], 0
    for _ in range(repeat):
        t0 = clock()
        n = fn()
        times.append(clock() - t0)
    return min(times), n


def many_vs_per_role(p: Path, roles: tuple[str, ...], repeat: int
                     ) -> tuple[list[str], int, float, float]:
    """(roles read, messages, CPU s of read() per role, CPU s of one read_many)."""
    from quadlog.bagio import open_log

    with open_log(p) as log:
        have = [r for r in roles if log.has(r)]

    def per_role() -> int:
        with open_log(p) as log:
            return sum(len(log.read(r)) for r in have)

    def many() -> int:
        with open_log(p) as log:
            return sum(len(s) for s in log.read_many(have).values())

    t_one, n_one = best(per_role, repeat, time.process_time)
    t_many, n_many = best(many, repeat, time.process_time)
    assert n_one == n_many, (n_one, n_many)
    return have, n_many, t_one, t_many


def bulk_vs_per_message(p: Path, roles: tuple[str, ...], repeat: int
                        ) -> tuple[int, float, float]:
    """(messages, CPU s of read_many per message, CPU s of read_many in bulk) on an MCAP-based
    log; the per-message baseline is the same reader with ``McapSource.iter_batches`` off."""
    from quadlog.bagio import formats, open_log

    with open_log(p) as log:
        have = [r for r in roles if log.has(r)]

    def many() -> int:
        with open_log(p) as log:
            return sum(len(s) for s in log.read_many(have).values())

    real = formats.McapSource.iter_batches
    formats.McapSource.iter_batches = lambda self, gids: None  # type: ignore[method-assign]
    try:
        t_msg, n_msg = best(many, repeat, time.process_time)
    finally:
        formats.McapSource.iter_batches = real  # type: ignore[method-assign]
    t_bulk, n_bulk = best(many, repeat, time.process_time)
    assert n_msg == n_bulk, (n_msg, n_bulk)
    return n_bulk, t_msg, t_bulk


def quadlog_read(p: Path) -> int:
    from quadlog.bagio import open_log

    with open_log(p) as log:
        return sum(len(log.read(r)) for r in ROLES)


def mcap_decoded(p: Path) -> int:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    with p.open("rb") as fh:
        for _ in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            n += 1
    return n


def mcap_ros1_decoded(p: Path) -> int:
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    n = 0
    with p.open("rb") as fh:
        for _ in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            n += 1
    return n


def mcap_raw(p: Path) -> int:
    from mcap.reader import make_reader

    n = 0
    with p.open("rb") as fh:
        for _ in make_reader(fh).iter_messages():
            n += 1
    return n


def rosbags_decoded(p: Path) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if p.suffix == ".bag" else Stores.ROS2_HUMBLE)
    n = 0
    with AnyReader([p], default_typestore=store) as r:
        for c, _t, raw in r.messages():
            r.deserialize(raw, c.msgtype)
            n += 1
    return n


def rosbags_raw(p: Path) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if p.suffix == ".bag" else Stores.ROS2_HUMBLE)
    n = 0
    with AnyReader([p], default_typestore=store) as r:
        for _ in r.messages():
            n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="flight length [s]")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--log", type=Path, action="append", default=[],
                    help="also compare read_many with read() per role on this log (replay roles)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        logs = make_logs(Path(tmp), args.seconds)
        rows = []
        for fmt, p in logs.items():
            mb = size_of(p) / 1e6
            tq, nq = best(lambda p=p: quadlog_read(p), args.repeat)
            if fmt == "mcap":
                base = [("mcap decoded (mcap_ros2)", mcap_decoded), ("mcap raw", mcap_raw)]
            elif fmt == "mcap-ros1":
                base = [("mcap decoded (mcap_ros1)", mcap_ros1_decoded), ("mcap raw", mcap_raw)]
            else:
                base = [("rosbags decoded", rosbags_decoded), ("rosbags raw", rosbags_raw)]
            for name, fn in base:
                tb, nb = best(lambda p=p, fn=fn: fn(p), args.repeat)
                rows.append((fmt, name, mb, nq, tq, nb, tb))
        hdr = (f"{'format':9} {'baseline':26} {'MB':>6} {'quadlog msg/s':>14} {'MB/s':>7}"
               f" {'baseline msg/s':>15} {'MB/s':>7} {'ratio':>6}")
        print(hdr)
        print("-" * len(hdr))
        for fmt, name, mb, nq, tq, nb, tb in rows:
            print(f"{fmt:9} {name:26} {mb:6.2f} {nq / tq:14,.0f} {mb / tq:7.1f}"
                  f" {nb / tb:15,.0f} {mb / tb:7.1f} {tb / tq * nq / nb:6.2f}")
        print("ratio = quadlog msg/s / baseline msg/s (targets: >= 0.9 vs the decoded loops;"
              " ros1 .bag >= 3 vs rosbags decoded)")
        print()
        many = [(fmt, size_of(p) / 1e6, *many_vs_per_role(p, SCALAR_ROLES, args.repeat))
                for fmt, p in logs.items()]
        many += [(p.name, size_of(p) / 1e6, *many_vs_per_role(p, REPLAY_ROLES, args.repeat))
                 for p in args.log]
        hdr = (f"{'read_many(all scalar roles) vs read() per role':46} {'MB':>7} {'roles':>5}"
               f" {'msgs':>9} {'read() CPU s':>12} {'read_many CPU s':>15} {'ratio':>6}")
        print(hdr)
        print("-" * len(hdr))
        for name, mb, have, n, t_one, t_many in many:
            print(f"{name:46} {mb:7.2f} {len(have):5d} {n:9,d} {t_one:12.3f} {t_many:15.3f}"
                  f" {t_one / t_many:6.2f}")
        print("ratio = CPU of read() per role / CPU of one read_many (> 1: read_many cheaper);"
              " --log rows read the replay's roles, camera_info included")
        print()
        bulk = [(fmt, *bulk_vs_per_message(p, SCALAR_ROLES, args.repeat))
                for fmt, p in logs.items() if fmt in ("mcap", "ros2", "mcap-ros1")]
        bulk += [(p.name, *bulk_vs_per_message(p, REPLAY_ROLES, args.repeat))
                 for p in args.log if p.suffix == ".mcap" or p.is_dir()]
        hdr = (f"{'read_many: bulk vs per message (MCAP)':46} {'msgs':>9}"
               f" {'per-msg CPU s':>13} {'bulk CPU s':>10} {'ratio':>6}")
        print(hdr)
        print("-" * len(hdr))
        for name, n, t_msg, t_bulk in bulk:
            print(f"{name:46} {n:9,d} {t_msg:13.3f} {t_bulk:10.3f} {t_msg / t_bulk:6.2f}")
        print("ratio = CPU of the per-message read_many / CPU of the bulk one (> 1: bulk"
              " cheaper)")


if __name__ == "__main__":
    main()
