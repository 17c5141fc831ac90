"""The replay overlay MCAP: read back with mcap + mcap_ros2 (and open_log for the command),
checked for topics, counts, stamps, log times, order and values against the traces."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from quadlog.bagio.overlay import BODY_VECTORS, SCALARS, WORLD_VECTORS, write_overlay
from quadlog.errors import QuadlogError, UsageError

T0 = 1_700_000_000_000_000_000
T_W = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
T_B = np.diag([1.0, -1, -1])


def make_traces(n: int = 30, seed: int = 0) -> tuple[pd.DataFrame, np.ndarray]:
    from quadlog.geometry.so3 import exp_so3

    rng = np.random.default_rng(seed)
    stamp = T0 + np.arange(n, dtype=np.int64) * 2_000_000  # 500 Hz steps
    cols: dict[str, Any] = {"stamp_ns": stamp, "t_s": (stamp - stamp[0]) * 1e-9}
    for name in (*WORLD_VECTORS, *BODY_VECTORS, "tau", "tau_log", "p_vehicle", "p_target"):
        for a in "xyz":
            cols[f"{name}_{a}"] = rng.normal(size=n)
    Rd = exp_so3(rng.normal(0, 1, (n, 3)))
    for r in range(3):
        for c in range(3):
            cols[f"R_d_{r}{c}"] = Rd[:, r, c]
            cols[f"R_{r}{c}"] = Rd[:, c, r]
    cols["f"] = rng.uniform(5, 25, n)
    cols["f_log"] = cols["f"] + 1e-3
    for c in ("h", "M_b", "M_b_tight", "qp_slack", "clearance_m", "e_eta_norm", "input_age_s"):
        cols[c] = rng.normal(size=n)
    cols["clearance_true_m"] = np.full(n, np.nan)  # no truth in this log
    cols["cbf_active"] = rng.random(n) < 0.5
    cols["psi_guard"] = np.zeros(n, dtype=bool)
    cols["vision_stale"] = np.zeros(n, dtype=bool)
    cols["qp_iter"] = rng.integers(0, 4, n)
    cols["n_tags"] = rng.integers(0, 2, n)
    cols["qp_status"] = ["ok"] * n
    df = pd.DataFrame(cols)
    assert n > 5
    df.loc[3, "U_x"] = np.nan  # a skipped step for U only
    for c in [f"R_d_{r}{c}" for r in range(3) for c in range(3)]:
        df.loc[5, c] = np.nan
    # the input each row came from: log times 0..3 ms after the stamp, not monotonic
    log = stamp + rng.integers(0, 3_000_000, n)
    return df, log


def read_overlay(path: Path) -> tuple[dict[str, list[tuple[int, Any]]], list[int], dict]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[tuple[int, Any]]] = {}
    order: list[int] = []
    with path.open("rb") as fh:
        r = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summ = r.get_summary()
        assert summ is not None
        schemas = {c.topic: summ.schemas[c.schema_id] for c in summ.channels.values()}
        for _, ch, m, dec in r.iter_decoded_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((m.log_time, dec))
            order.append(m.log_time)
    return out, order, schemas


def stamp_ns(m: Any) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def xyz(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


GROUPS = {"/quadlog/command", "/quadlog/command_logged", "/quadlog/world", "/quadlog/body",
          "/quadlog/scalars"}
#: the bodies' poses (traces p_vehicle, p_target) and their transforms
POSES = {"/quadlog/vehicle_pose", "/quadlog/target_pose", "/tf"}


def test_topics_counts_stamps_log_times(tmp_path: Path) -> None:
    """Five wide messages per step (one per signal group), not one per vector: 30 rows give
    150 messages where the one-signal-per-topic overlay wrote about 900; plus the two bodies'
    poses and one /tf message per step, interleaved in log-time order."""
    df, log = make_traces()
    p = tmp_path / "replay.mcap"
    stats = write_overlay(p, df, log)
    msgs, order, schemas = read_overlay(p)
    n = len(df)
    assert set(msgs) == GROUPS | POSES
    counts = {t: len(v) for t, v in msgs.items()}
    assert set(counts.values()) == {n}  # a NaN in one field keeps the group's row
    assert sum(counts.values()) == 8 * n
    assert dict(stats.written) == counts and not stats.skipped
    assert order == sorted(order)  # file order non-decreasing in log time
    log_of = dict(zip(df["stamp_ns"].tolist(), log.tolist(), strict=True))
    for topic, lst in msgs.items():
        for ln, m in lst:
            for h in ([m] if topic != "/tf" else m.transforms):
                assert ln == log_of[stamp_ns(h)], topic  # header = step stamp, log = input's
    for topic in ("/quadlog/world", "/quadlog/body", "/quadlog/scalars"):
        assert schemas[topic].encoding == "ros2msg"
        assert schemas[topic].data.decode().startswith("std_msgs/Header header\n")
    assert schemas["/quadlog/scalars"].name == "quadlog_msgs/msg/ReplayScalars"
    assert "geometry_msgs/Vector3 u_c" in schemas["/quadlog/world"].data.decode()
    assert "geometry_msgs/Quaternion r_d" in schemas["/quadlog/body"].data.decode()
    assert schemas["/quadlog/command"].name == "geometry_msgs/msg/WrenchStamped"


def test_values_and_frames(tmp_path: Path) -> None:
    """Every field read back with mcap-ros2's decoder (what Foxglove and PlotJuggler parse:
    the embedded ros2msg schema) equals the traces, in the log's frames."""
    from quadlog.bagio.overlay import field_name
    from quadlog.geometry.so3 import enu_to_ned, flu_to_frd, quat_xyzw_to_matrix

    df, log = make_traces(seed=1)
    p = tmp_path / "replay.mcap"
    write_overlay(p, df, log)
    msgs, _, _ = read_overlay(p)
    row = {int(s): i for i, s in enumerate(df["stamp_ns"])}

    def vec(name: str, i: int) -> np.ndarray:
        return df.loc[i, [f"{name}_{a}" for a in "xyz"]].to_numpy(dtype=float)

    for _, m in msgs["/quadlog/command"]:
        i = row[stamp_ns(m)]
        assert m.header.frame_id == "base_link"
        assert m.wrench.force.z == df["f"][i] > 0 and m.wrench.force.x == 0.0
        np.testing.assert_array_equal(T_B @ xyz(m.wrench.torque), vec("tau", i))
    for _, m in msgs["/quadlog/command_logged"]:
        assert m.wrench.force.z == df["f_log"][row[stamp_ns(m)]]
    for _, m in msgs["/quadlog/world"]:
        assert m.header.frame_id == "world"
        i = row[stamp_ns(m)]
        for name in WORLD_VECTORS:
            np.testing.assert_array_equal(enu_to_ned(xyz(getattr(m, field_name(name)))),
                                          vec(name, i), err_msg=name)
    for _, m in msgs["/quadlog/body"]:
        assert m.header.frame_id == "base_link"
        i = row[stamp_ns(m)]
        for name in BODY_VECTORS:
            np.testing.assert_array_equal(flu_to_frd(xyz(getattr(m, field_name(name)))),
                                          vec(name, i), err_msg=name)
    rd_cols = [f"R_d_{r}{c}" for r in range(3) for c in range(3)]
    for _, m in msgs["/quadlog/body"]:
        i = row[stamp_ns(m)]
        q = np.array([m.r_d.x, m.r_d.y, m.r_d.z, m.r_d.w])
        if i == 5:  # R_d not finite on this row: NaN, the other fields still there
            assert np.isnan(q).all() and np.isfinite(xyz(m.e_r)).all()
            continue
        R = T_W @ quat_xyzw_to_matrix(q) @ T_B
        np.testing.assert_allclose(R, df.loc[i, rd_cols].to_numpy(float).reshape(3, 3),
                                   atol=2e-15, rtol=0)
    for _, m in msgs["/quadlog/scalars"]:
        i = row[stamp_ns(m)]
        for col, fld in SCALARS.items():
            want = float(df[col][i])
            got = getattr(m, fld)
            assert got == want or (np.isnan(got) and np.isnan(want)), col
    u3 = [m.u for _, m in msgs["/quadlog/world"] if row[stamp_ns(m)] == 3][0]
    assert np.isnan(u3.y) and u3.x == df["U_y"][3]  # one NaN component stays NaN (ENU: x<->y)
    assert {m.cbf_active for _, m in msgs["/quadlog/scalars"]} == {0.0, 1.0}


def test_command_readable_by_open_log(tmp_path: Path) -> None:
    """The overlay's command is a normal command topic: open_log reads it back exactly."""
    reader = pytest.importorskip("quadlog.bagio.reader")
    from quadlog.config import TopicsConfig

    df, log = make_traces(seed=2)
    p = tmp_path / "replay.mcap"
    write_overlay(p, df, log)
    with reader.open_log(p, topics=TopicsConfig(command="/quadlog/command")) as lg:
        cmd = lg.read("command")
        np.testing.assert_array_equal(cmd.stamp_ns, df["stamp_ns"].to_numpy())
        np.testing.assert_array_equal(cmd.f, df["f"].to_numpy())
        np.testing.assert_array_equal(cmd.tau, df[["tau_x", "tau_y", "tau_z"]].to_numpy())
        np.testing.assert_array_equal(np.sort(cmd.log_ns), np.sort(log))


def test_ned_frames_default_log_times_and_overwrite(tmp_path: Path) -> None:
    df, _ = make_traces(n=8, seed=3)
    p = tmp_path / "replay.mcap"
    write_overlay(p, df.iloc[:4])
    write_overlay(p, df, None, frames="ned_frd")  # replaces the first file
    msgs, order, _ = read_overlay(p)
    assert len(msgs["/quadlog/command"]) == 8
    for ln, m in msgs["/quadlog/world"]:
        assert ln == stamp_ns(m)  # no source log times: log time = stamp
        i = int((stamp_ns(m) - T0) // 2_000_000)
        np.testing.assert_array_equal(xyz(m.u_c), df.loc[i, ["U_c_x", "U_c_y", "U_c_z"]])
        assert m.header.frame_id == "world_ned"
    for _, m in msgs["/quadlog/command"]:
        assert m.wrench.force.z == -df["f"][int((stamp_ns(m) - T0) // 2_000_000)]


def test_missing_columns_are_skipped(tmp_path: Path) -> None:
    df = pd.DataFrame({"stamp_ns": np.array([T0, T0 + 1], dtype=np.int64),
                       "h": [0.5, -0.5], "U_x": [1.0, 2.0], "U_y": [0.0, 0.0]})  # no U_z
    p = tmp_path / "replay.mcap"
    stats = write_overlay(p, df)
    msgs, _, _ = read_overlay(p)
    # U is incomplete (no U_z) and no other world vector is present: no world group
    assert set(msgs) == {"/quadlog/scalars"} and stats.written["/quadlog/scalars"] == 2
    assert [m.h for _, m in msgs["/quadlog/scalars"]] == [0.5, -0.5]
    assert np.isnan(msgs["/quadlog/scalars"][0][1].m_b)


def test_rows_with_no_finite_value_in_a_group_are_left_out(tmp_path: Path) -> None:
    df = pd.DataFrame({"stamp_ns": np.array([T0, T0 + 1, T0 + 2], dtype=np.int64),
                       "h": [0.5, np.nan, 1.0], "M_b": [1.0, np.nan, np.nan]})
    stats = write_overlay(tmp_path / "r.mcap", df)
    msgs, _, _ = read_overlay(tmp_path / "r.mcap")
    assert [m.h for _, m in msgs["/quadlog/scalars"]] == [0.5, 1.0]
    assert stats.skipped["/quadlog/scalars"] == 1


def test_bad_input(tmp_path: Path) -> None:
    p = tmp_path / "replay.mcap"
    df, log = make_traces(n=6)
    with pytest.raises(UsageError, match="stamp_ns"):
        write_overlay(p, df.drop(columns=["stamp_ns"]))
    with pytest.raises(UsageError, match="integer"):
        write_overlay(p, df.assign(stamp_ns=df["stamp_ns"] * 1.0))
    with pytest.raises(UsageError, match="source_log_ns"):
        write_overlay(p, df, log[:3])
    with pytest.raises(UsageError, match="source_log_ns"):
        write_overlay(p, df, log * 1.0)
    with pytest.raises(UsageError):
        write_overlay(p, df, log, frames="xyz")
    with pytest.raises(QuadlogError):
        write_overlay(tmp_path / "nope" / "x.mcap", df, log)


def test_every_stack_output_column_has_a_topic() -> None:
    """Each numeric StepOutput.as_row() key is written somewhere (no silent omissions)."""
    stack = pytest.importorskip("quadlog.controllers.stack")
    covered = {f"{v}_{a}" for v in (*WORLD_VECTORS, *BODY_VECTORS, "tau") for a in "xyz"}
    covered |= {f"R_d_{r}{c}" for r in range(3) for c in range(3)} | set(SCALARS) | {"f"}
    missing = [k for k in stack.ROW_KEYS if k not in covered and k != "qp_status"]
    assert not missing


def test_blockwise_writing_gives_the_same_file(tmp_path: Path, monkeypatch) -> None:
    """The overlay is built a block of rows at a time (memory flat in the log's length): any
    block size gives the same file, byte for byte, with out-of-order source log times and
    non-finite rows falling on block edges, and the same counts."""
    import quadlog.bagio.overlay as ov

    tr, log = make_traces(n=53, seed=3)
    ref = write_overlay(tmp_path / "one.mcap", tr, log)  # default block: all rows at once
    for blk in (1, 4, 7):
        monkeypatch.setattr(ov, "_BLOCK", blk)
        st = write_overlay(tmp_path / f"b{blk}.mcap", tr, log)
        assert (tmp_path / f"b{blk}.mcap").read_bytes() == (tmp_path / "one.mcap").read_bytes()
        assert st.written == ref.written and st.skipped == ref.skipped


def test_overlay_written_in_consecutive_adds_gives_the_same_file(tmp_path: Path) -> None:
    """The replay writes the overlay a row group at a time (OverlayWriter.add per segment):
    the file equals write_overlay's on all rows at once, byte for byte, also when source log
    times are out of order across the adds (rows within the reorder window are held back and
    sorted in with the next add), for adds of any size, even a single row."""
    from quadlog.bagio.overlay import OverlayWriter

    tr, log = make_traces(n=53, seed=4)
    assert (np.diff(log) < 0).any()  # out of order, also across the cuts below
    ref = write_overlay(tmp_path / "one.mcap", tr, log)
    for cuts in ((10, 20, 30, 40), (1, 52), (26,), tuple(range(1, 53))):
        p = tmp_path / f"adds{len(cuts)}.mcap"
        edges = [0, *cuts, len(tr)]
        with OverlayWriter(p) as w:
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                w.add(tr.iloc[a:b], log[a:b])
        assert p.read_bytes() == (tmp_path / "one.mcap").read_bytes(), cuts
        assert w.stats.written == ref.written and w.stats.skipped == ref.skipped


def test_overlay_rows_later_than_the_window_are_written_late_not_lost(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from quadlog.bagio.overlay import OverlayWriter

    tr, log = make_traces(n=20, seed=5)
    log = log.copy()
    log[15:] -= 5_000_000_000  # the last rows' inputs are 5 s older than the first rows'
    with OverlayWriter(tmp_path / "late.mcap", reorder_window_s=1.0) as w:
        w.add(tr.iloc[:15], log[:15])
        w.add(tr.iloc[15:], log[15:])
    ref = write_overlay(tmp_path / "ref.mcap", tr, log)
    assert w.stats.written == ref.written
    with (tmp_path / "late.mcap").open("rb") as fh:
        n = sum(1 for _ in make_reader(fh).iter_messages())
    assert n == sum(ref.written.values())


@pytest.mark.parametrize("compression, chunk_size", [("zstd", 1 << 20), ("lz4", 1100),
                                                     ("none", 1024)])
def test_floats_rows_writes_what_the_per_message_loop_writes(tmp_path: Path, compression: str,
                                                             chunk_size: int) -> None:
    """LogWriter.floats_rows (numpy payloads, no reorder heap, the MCAP backend's inlined
    write_many) against LogWriter.floats one message at a time (mcap's add_message): the same
    file byte for byte, with topics first seen at different rows, rows left out per topic, log
    times out of order (late messages counted the same), one chunk or many, each codec."""
    from quadlog.bagio.writer import LogWriter

    rng = np.random.default_rng(7)
    n = 40
    stamp = T0 + np.arange(n, dtype=np.int64) * 5_000_000
    log = stamp + rng.integers(0, 9_000_000, n)  # out of order
    topics = [("/q/a", "geometry_msgs/msg/Vector3Stamped", "world"),
              ("/q/b", "quadlog_msgs/msg/Float64Stamped", "world"),
              ("/q/c", "geometry_msgs/msg/WrenchStamped", "body")]
    vals = [rng.normal(size=(n, 3)), rng.normal(size=(n, 1)), rng.normal(size=(n, 6))]
    vals[0][3, 1] = -0.0
    ok = [np.ones(n, bool), np.arange(n) >= 7, rng.random(n) < 0.6]
    kw = {"compression": compression, "chunk_size": chunk_size}
    with LogWriter(tmp_path / "loop.mcap", "mcap", reorder_window_s=0.0, **kw) as w1:
        for j in range(n):
            for t, (topic, msgtype, frame) in enumerate(topics):
                if ok[t][j]:
                    w1.floats(topic, msgtype, int(stamp[j]), frame, vals[t][j].tolist(),
                              int(log[j]))
    with LogWriter(tmp_path / "bulk.mcap", "mcap", reorder_window_s=0.0, **kw) as w2:
        w2.floats_rows(topics, stamp[:25], log[:25], [v[:25] for v in vals],
                       [o[:25] for o in ok])
        w2.floats_rows(topics, stamp[25:], log[25:], [v[25:] for v in vals],
                       [o[25:] for o in ok])
    assert w1.stats.late > 0 and w2.stats.late == w1.stats.late
    assert w2.stats.written == w1.stats.written
    assert w2.stats.payload_bytes == w1.stats.payload_bytes
    assert (tmp_path / "bulk.mcap").read_bytes() == (tmp_path / "loop.mcap").read_bytes()
    if chunk_size < 2000:  # the many-chunk case really is one
        from mcap.reader import make_reader

        with (tmp_path / "bulk.mcap").open("rb") as fh:
            assert len(make_reader(fh).get_summary().chunk_indexes) > 5
    # a topic keeps its type, as with floats()
    from quadlog.bagio.writer import LogWriteError

    with LogWriter(tmp_path / "clash.mcap", "mcap", reorder_window_s=0.0) as w3:
        w3.floats_rows(topics[:1], stamp[:2], log[:2], [vals[0][:2]], [ok[0][:2]])
        with pytest.raises(LogWriteError, match="already carries"):
            w3.floats_rows([("/q/a", topics[1][1], "world")], stamp[:2], log[:2],
                           [vals[1][:2]], [ok[1][:2]])


def test_mcap_write_many_falls_back_without_the_writers_private_state(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Another mcap version (its Writer's private state not where write_many looks): the
    messages go through add_message one by one, the same file."""
    import quadlog.bagio.writer as W

    def write(path: Path) -> bytes:
        with W.LogWriter(path, "mcap", reorder_window_s=0.0, chunk_size=1024) as w:
            st = T0 + np.arange(30, dtype=np.int64) * 5_000_000
            w.floats_rows([("/q/a", "geometry_msgs/msg/Vector3Stamped", "world")], st, st,
                          [np.arange(90.0).reshape(30, 3)], [np.ones(30, bool)])
        return path.read_bytes()

    fast = write(tmp_path / "fast.mcap")
    calls = []
    import quadlog.bagio.backends as B

    monkeypatch.setattr(B, "_CHUNK_BUILDER_ATTRS", (*B._CHUNK_BUILDER_ATTRS, "not_in_mcap"))
    real = B._McapBackend.write
    monkeypatch.setattr(B._McapBackend, "write",
                        lambda self, *a: (calls.append(a), real(self, *a))[1])
    assert write(tmp_path / "slow.mcap") == fast
    assert len(calls) == 30
