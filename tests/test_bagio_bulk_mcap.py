"""Bulk numpy decoding of MCAP logs: ``McapSource.iter_batches`` (chunk batches found through
the MessageIndex records, or by walking the chunk) and ``decode.bulk_decode_cdr`` give exactly
what the per-message path gives.

References are independent of the code under test where possible: payloads are serialised by
rosbags (CDR little- and big-endian, ROS1), the per-message fast decoders (struct) are the
oracle for rows and for which messages are malformed, and the per-message read path (the same
log with ``iter_batches`` switched off) is the oracle for whole streams, warnings and damage."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_bagio_readmany import _assert_same, _ros1_mcap
from test_bagio_roundtrip import _signals, _write_all

from quadlog.bagio import decode as dec
from quadlog.bagio import formats as fmts
from quadlog.bagio import open_log
from quadlog.errors import LogReadError
from quadlog.geometry import so3

FAST = list(dec.KIND_OF_TYPE)
ROLES = ["imu", "mocap_vehicle", "mocap_target", "tag_pose", "command", "relative_state",
         "relative_velocity", "truth_vehicle", "truth_target", "truth_d_f", "truth_d_tau",
         "truth_eta_f", "camera_info"]


# -----------------------------------------------------------------------------------------------
# payloads


def _store(enc: str) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if enc == "cdr" else Stores.ROS1_NOETIC)


def _value(ts: Any, desc: tuple[Any, Any], rng: np.random.Generator, frame: str,
           enc: str) -> Any:
    from rosbags.typesys.store import Nodetype

    kind, detail = desc
    if kind == Nodetype.NAME:
        return _build(ts, detail, rng, frame, enc)
    if kind == Nodetype.ARRAY:
        (_, (base, _)), n = detail
        assert base == "float64"
        return rng.normal(size=n)
    base = detail[0]
    if base == "float64":
        # some exact specials: -0.0, inf and a NaN with a payload (bit patterns must survive)
        u = rng.random()
        if u < 0.05:
            return -0.0
        if u < 0.08:
            return float("inf")
        if u < 0.1:
            return struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_DEAD_BEEF))[0]
        return float(rng.normal() * 10.0 ** rng.integers(-3, 4))
    if base == "int32":  # header sec: negative ones too (CDR reads it signed)
        return int(rng.integers(-2**31, 2**31)) if enc == "cdr" else int(rng.integers(0, 2**31))
    if base == "uint32":
        return int(rng.integers(0, 2**32)) if enc == "cdr" else int(rng.integers(0, 10**9))
    if base == "string":
        return frame
    raise AssertionError(f"unexpected field type {base}")


def _build(ts: Any, typename: str, rng: np.random.Generator, frame: str, enc: str) -> Any:
    fields = ts.fielddefs[typename][1]
    kw = {}
    for name, desc in fields:
        if name == "child_frame_id":  # a length of its own: Odometry's second alignment
            kw[name] = "c" * int(rng.integers(0, 10))
        elif name == "seq":
            kw[name] = int(rng.integers(0, 2**32))
        else:
            kw[name] = _value(ts, desc, rng, frame, enc)
    return ts.types[typename](**kw)


def _payloads(msgtype: str, enc: str, n: int, seed: int, little: str = "yes") -> list[bytes]:
    """n serialised messages with frame_ids of 0..9 characters; ``little``: "yes", "no"
    (big-endian CDR) or "mixed"."""
    ts = _store(enc)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        m = _build(ts, msgtype, rng, "f" * (i % 10), enc)
        if enc == "ros1":
            out.append(bytes(ts.serialize_ros1(m, msgtype)))
        else:
            le = little == "yes" or (little == "mixed" and rng.random() < 0.5)
            out.append(bytes(ts.serialize_cdr(m, msgtype, little_endian=le)))
    return out


def _pack(msgs: list[bytes], seed: int) -> tuple[bytes, np.ndarray, np.ndarray]:
    """Messages in one buffer at unaligned positions (random gaps), as in a chunk."""
    rng = np.random.default_rng(seed)
    buf = bytearray()
    st, en = [], []
    for m in msgs:
        buf += bytes(rng.integers(0, 256, size=int(rng.integers(0, 8)), dtype=np.uint8))
        st.append(len(buf))
        buf += m
        en.append(len(buf))
    buf += b"\x00" * 3
    return bytes(buf), np.array(st, dtype=np.int64), np.array(en, dtype=np.int64)


def _oracle(msgtype: str, enc: str, data: bytes, st: np.ndarray, en: np.ndarray
            ) -> tuple[list[tuple[float, ...] | None], np.ndarray]:
    f = dec.make_fast_decoder(msgtype, enc)
    assert f is not None
    rows: list[tuple[float, ...] | None] = []
    view = memoryview(data)
    for s, e in zip(st.tolist(), en.tolist(), strict=True):
        try:
            rows.append(f(view[s:e]))
        except Exception:  # noqa: BLE001 - exactly what the reader counts as malformed
            rows.append(None)
    return rows, np.array([r is not None for r in rows], dtype=bool)


def _bulk(enc: str) -> Any:
    return dec.bulk_decode_cdr if enc == "cdr" else dec.bulk_decode_ros1


def _assert_rows(msgtype: str, enc: str, data: bytes, st: np.ndarray, en: np.ndarray) -> int:
    want, ok_want = _oracle(msgtype, enc, data, st, en)
    R, ok = _bulk(enc)(msgtype, data, st, en)
    assert R.shape == (st.size, 2 + dec.KIND_WIDTH[dec.KIND_OF_TYPE[msgtype]])
    assert np.array_equal(ok, ok_want)
    if ok.any():
        ref = np.array([r for r in want if r is not None], dtype=np.float64)
        # bit for bit (NaN payloads and -0.0 included)
        assert np.array_equal(R[ok].view(np.int64), ref.view(np.int64))
    return int(ok.sum())


# -----------------------------------------------------------------------------------------------
# decoder level


@pytest.mark.parametrize("msgtype", FAST)
@pytest.mark.parametrize("little", ["yes", "no", "mixed"])
def test_bulk_cdr_equals_per_message(msgtype: str, little: str) -> None:
    msgs = _payloads(msgtype, "cdr", 40, seed=hash((msgtype, little)) % 2**32, little=little)
    data, st, en = _pack(msgs, seed=1)
    assert _assert_rows(msgtype, "cdr", data, st, en) == len(msgs)
    if little != "yes":  # big-endian payloads really were decoded as such (not all zeros)
        R, _ = dec.bulk_decode_cdr(msgtype, data, st, en)
        assert np.isfinite(R[:, 2:]).mean() > 0.5


@pytest.mark.parametrize("msgtype", FAST)
def test_bulk_ros1_equals_per_message(msgtype: str) -> None:
    msgs = _payloads(msgtype, "ros1", 30, seed=7)
    data, st, en = _pack(msgs, seed=2)
    assert _assert_rows(msgtype, "ros1", data, st, en) == len(msgs)


@pytest.mark.parametrize("enc", ["cdr", "ros1"])
@pytest.mark.parametrize("msgtype", ["sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry",
                                     "geometry_msgs/msg/Vector3Stamped"])
def test_truncated_messages_fail_exactly_where_per_message_fails(enc: str, msgtype: str) -> None:
    """Every truncation of a few messages, in one batch with intact ones: ok is False exactly
    where the per-message decoder raises, and the other rows stay bit-identical."""
    msgs = _payloads(msgtype, enc, 4, seed=3, little="mixed")
    cut = [m[:k] for m in msgs for k in range(0, len(m) + 1)]
    data, st, en = _pack([*msgs, *cut, *msgs], seed=4)
    n_ok = _assert_rows(msgtype, enc, data, st, en)
    assert 2 * len(msgs) < n_ok < len(cut) + 2 * len(msgs)  # both kinds occurred


@pytest.mark.parametrize("enc", ["cdr", "ros1"])
@pytest.mark.parametrize("msgtype", ["geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"])
def test_garbled_lengths_and_bytes(enc: str, msgtype: str) -> None:
    """frame_id / child_frame_id lengths overwritten (small, huge, 2**32-1) and random bytes:
    the same messages fail, the same rows come out."""
    rng = np.random.default_rng(5)
    msgs = _payloads(msgtype, enc, 12, seed=6, little="mixed")
    bad = []
    for m in msgs:
        for v in (0, 1, 3, 5, 13, 255, 2**31, 2**32 - 1):
            b = bytearray(m)
            b[12:16] = struct.pack("<I" if enc == "ros1" or m[1] == 1 else ">I", v)
            bad.append(bytes(b))
        b = bytearray(m)
        k = int(rng.integers(0, len(m)))
        b[k:k + 4] = bytes(rng.integers(0, 256, size=4, dtype=np.uint8))[: len(b) - k]
        bad.append(bytes(b))
    data, st, en = _pack([*msgs, *bad], seed=8)
    n_ok = _assert_rows(msgtype, enc, data, st, en)
    assert len(msgs) <= n_ok < len(msgs) + len(bad)


def test_empty_and_tiny_batches() -> None:
    for msgtype in FAST:
        for enc in ("cdr", "ros1"):
            R, ok = _bulk(enc)(msgtype, b"\x00\x01\x00\x00" * 5, np.zeros(0, np.int64),
                               np.zeros(0, np.int64))
            assert R.shape[0] == 0 and ok.size == 0
    R, ok = dec.bulk_decode_cdr(FAST[0], b"\x00\x01", np.array([0]), np.array([2]))
    assert not ok.any() and R.shape == (1, 12)


# -----------------------------------------------------------------------------------------------
# log level: MCAP written by hand (every fast type, varying frame ids, out-of-order times,
# big-endian and malformed messages)

_TOPICS = {  # default profile topic -> fast type
    "/imu/data": "sensor_msgs/msg/Imu",
    "/mocap/quadrotor/pose": "geometry_msgs/msg/PoseStamped",
    "/mocap/target/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/vision/tag_pose": "geometry_msgs/msg/PoseStamped",
    "/controller/command": "geometry_msgs/msg/WrenchStamped",
    "/vision/relative_velocity": "geometry_msgs/msg/TwistStamped",
    "/sim/eta_f": "geometry_msgs/msg/Vector3Stamped",
    "/sim/vehicle/odom": "nav_msgs/msg/Odometry",
    "/estimator/relative_state": "nav_msgs/msg/Odometry",
}
T0 = 1_700_000_000_000_000_000


def _hand_mcap(path: Path, *, index: bool = True, crcs: bool = True, malformed: bool = True,
               n: int = 60, chunk_size: int = 2048) -> dict[str, list[tuple[int, bytes]]]:
    """An MCAP (ros2/CDR) with every topic of _TOPICS, small chunks; returns per topic the
    (log_ns, payload) written, in file order."""
    from mcap.writer import IndexType, Writer

    rng = np.random.default_rng(11)
    pay = {t: _payloads(mt, "cdr", n, seed=i, little="mixed")
           for i, (t, mt) in enumerate(_TOPICS.items())}
    ts = _store("cdr")
    # header stamps: sorted but with ties and some out of order
    stamps = np.sort(rng.integers(0, 10**9, size=n)) + T0
    stamps[5] = stamps[6]
    stamps[[20, 21]] = stamps[[21, 20]]
    written: dict[str, list[tuple[int, bytes]]] = {t: [] for t in _TOPICS}
    idx = IndexType.ALL if index else IndexType.CHUNK
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, index_types=idx, enable_crcs=crcs)
        w.start(profile="ros2")
        chans = {}
        for t, mt in _TOPICS.items():
            sid = w.register_schema(mt, "ros2msg", b"")
            chans[t] = w.register_channel(t, "cdr", sid)
        for i in range(n):
            for t, mt in _TOPICS.items():
                m = pay[t][i]
                if t == "/sim/eta_f":  # known stamps for the independent order check
                    obj = ts.deserialize_cdr(m, mt)
                    obj.header.stamp.sec = int(stamps[i] // 10**9)
                    obj.header.stamp.nanosec = int(stamps[i] % 10**9)
                    m = bytes(ts.serialize_cdr(obj, mt, little_endian=bool(i % 3)))
                if malformed and i % 17 == 3:
                    m = m[: int(rng.integers(0, len(m)))]  # truncated
                elif malformed and i % 23 == 4:
                    b = bytearray(m)
                    b[12:16] = b"\xff\xff\x00\x7f"  # frame_id length garbled
                    m = bytes(b)
                log_ns = T0 + i * 10_000_000 + int(rng.integers(-30_000_000, 30_000_000))
                w.add_message(chans[t], log_time=log_ns, data=m, publish_time=log_ns)
                written[t].append((log_ns, m))
        w.finish()
    return written


def _per_message(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(fmts.McapSource, "iter_batches", lambda self, gids: None)


def _read(path: Path, roles: list[str], stamps: str = "header", **kw: Any
          ) -> tuple[dict[str, Any], list[str], dict[str, Any]]:
    with open_log(path, **kw) as log:
        have = [r for r in roles if log.has(r)]
        got = log.read_many(have, stamps)
        diag = {t: (i.stamps.to_dict() if i.stamps is not None else None)
                for t, i in log.topics.items()}
        return got, list(log.warnings), diag


def _compare(path: Path, monkeypatch: pytest.MonkeyPatch, roles: list[str] = ROLES,
             **kw: Any) -> dict[str, Any]:
    """read_many through the bulk path and through the per-message path: the same streams,
    warnings and stamp diagnostics. Returns the bulk streams."""
    calls: list[str] = []
    for name in ("bulk_decode_cdr", "bulk_decode_ros1"):
        real = getattr(dec, name)
        monkeypatch.setattr(dec, name, lambda *a, _r=real, _n=name: (calls.append(_n), _r(*a))[1])
    out = {}
    for stamps in ("header", "log"):
        a, wa, da = _read(path, roles, stamps, **kw)
        with monkeypatch.context() as mp:
            _per_message(mp)
            b, wb, db = _read(path, roles, stamps, **kw)
        assert a.keys() == b.keys() and len(a) >= 1
        for r in a:
            _assert_same(a[r], b[r])
        assert wa == wb
        assert da == db
        out = out or a
    assert calls, "the bulk path was not taken"
    return out


@pytest.mark.parametrize("index,crcs", [(True, True), (False, True), (True, False)],
                         ids=["message-index", "no-message-index", "no-crc"])
def test_hand_built_mcap_bulk_equals_per_message(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 index: bool, crcs: bool) -> None:
    p = tmp_path / "h.mcap"
    written = _hand_mcap(p, index=index, crcs=crcs)
    used: list[bool] = []
    real = fmts.McapSource._indexed_records

    def spy(self: Any, *a: Any) -> Any:
        r = real(self, *a)
        used.append(r is not None)
        return r
    monkeypatch.setattr(fmts.McapSource, "_indexed_records", spy)
    got = _compare(p, monkeypatch)
    assert len(got) == 9  # every role of _TOPICS (and no camera_info)
    # the message index is used when there is one (and the chunk CRC-checked), else the walk
    assert (used and all(used)) if (index and crcs) else not any(used)
    with open_log(p) as log:
        log.read_many(["imu"])
        assert any("malformed messages skipped" in w for w in log.warnings)

    # independent check of the ordering (finish: receive order, then the messages whose
    # header stamp runs backwards dropped, rows._in_order, then stamp order): /sim/eta_f's
    # well-formed messages sorted by log time, then by header stamp
    f = dec.make_fast_decoder("geometry_msgs/msg/Vector3Stamped", "cdr")
    assert f is not None
    rows = []
    for t, m in written["/sim/eta_f"]:
        try:
            rows.append((t, f(m)))
        except struct.error:
            continue
    lt = np.array([t for t, _ in rows], dtype=np.int64)
    hdr = np.array([r[0] * 10**9 + r[1] for _, r in rows], dtype=np.int64)
    V = np.array([r[2:] for _, r in rows])
    from quadlog.bagio.rows import _in_order

    o = np.argsort(lt, kind="stable")
    o = o[_in_order(hdr[o])]  # (the hand-built log's disorder is small: all kept, sorted)
    o = o[np.argsort(hdr[o], kind="stable")]
    s = got["truth_eta_f"]
    assert np.array_equal(s.header_ns, hdr[o]) and np.array_equal(s.log_ns, lt[o])
    assert np.array_equal(s.v, so3.enu_to_ned(V[o]), equal_nan=True)


def test_garbled_message_index_falls_back_to_the_walk(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Message index entries that point at the wrong record, hold a wrong log time or run
    past the chunk are not trusted: the chunk is walked, and the result is unchanged."""
    from mcap.reader import make_reader

    p = tmp_path / "h.mcap"
    _hand_mcap(p, malformed=False, chunk_size=16384)
    with p.open("rb") as fh:
        cis = make_reader(fh).get_summary().chunk_indexes
    data = bytearray(p.read_bytes())
    edits = 0
    for k, ci in enumerate(cis):
        for o in ci.message_index_offsets.values():
            (nbytes,) = struct.unpack_from("<I", data, o + 11)
            if nbytes < 32:
                continue
            e = o + 15  # first (log_time, offset) entry
            if k % 3 == 0:  # offset of the second entry: the first one's record
                data[e + 24:e + 32] = data[e + 8:e + 16]
            elif k % 3 == 1:
                data[e:e + 8] = struct.pack("<Q", struct.unpack_from("<Q", data, e)[0] + 1)
            else:
                data[e + 8:e + 16] = struct.pack("<Q", 2**40)
            edits += 1
            break
    assert edits >= 3
    bad = tmp_path / "garbled_index.mcap"
    bad.write_bytes(bytes(data))
    used: list[bool] = []
    real = fmts.McapSource._indexed_records
    monkeypatch.setattr(fmts.McapSource, "_indexed_records",
                        lambda self, *a: (lambda r: (used.append(r is not None), r)[1])(
                            real(self, *a)))
    a = _compare(bad, monkeypatch)
    assert not all(used) and any(used)  # some chunks walked, the intact ones indexed
    with monkeypatch.context() as mp:
        _per_message(mp)
        b, _, _ = _read(p, ROLES)
    for r in a:  # and equal to the undamaged file read the old way
        _assert_same(a[r], b[r])


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One flight written by quadlog's writers: MCAP (ros2), a rosbag2 folder with mcap
    storage, and an MCAP with ros1 encoding (from the writer's .bag)."""
    d = tmp_path_factory.mktemp("bulkmcap")
    sig = _signals(3)
    out = {"mcap": d / "a.mcap", "ros2-mcap": d / "a_ros2", "bag": d / "a.bag"}
    for key, fmt in (("mcap", "mcap"), ("ros2-mcap", "ros2"), ("bag", "bag")):
        _write_all(out[key], fmt, sig, chunk_size=4096)
    out["mcap-ros1"] = _ros1_mcap(out["bag"], d / "ros1.mcap")
    return out


@pytest.mark.parametrize("fmt", ["mcap", "ros2-mcap", "mcap-ros1"])
def test_writer_logs_bulk_equals_per_message(logs: dict[str, Path],
                                             monkeypatch: pytest.MonkeyPatch, fmt: str) -> None:
    got = _compare(logs[fmt], monkeypatch)
    assert {"imu", "truth_vehicle", "relative_state", "camera_info"} <= set(got)


def test_check_stamps_on_ros1_mcap_uses_batches_and_agrees(logs: dict[str, Path],
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """check_stamps' bulk path (all-ros1 encodings with chunk batches) now covers ROS1-encoded
    MCAP: the same per-topic counts, rates and diagnostics as the per-message scan."""
    def info(path: Path) -> dict[str, Any]:
        with open_log(path) as log:
            return {t: (i.count, i.rate_hz, i.stamps.to_dict() if i.stamps else None)
                    for t, i in log.check_stamps().items()}
    a = info(logs["mcap-ros1"])
    with monkeypatch.context() as mp:
        _per_message(mp)
        b = info(logs["mcap-ros1"])
    assert a == b and sum(c for c, _, _ in a.values()) > 0


# -----------------------------------------------------------------------------------------------
# damage: exactly as before


def _flip(src: Path, dst: Path, where: str, k: int) -> Path:
    """Flip bytes in the k-th chunk's compressed data ("chunk") or in its message index
    records ("index")."""
    from mcap.reader import make_reader

    with src.open("rb") as fh:
        cis = sorted(make_reader(fh).get_summary().chunk_indexes,
                     key=lambda ci: ci.chunk_start_offset)
    ci = cis[k]
    data = bytearray(src.read_bytes())
    if where == "chunk":
        data[ci.chunk_start_offset + ci.chunk_length // 2] ^= 0xFF
    else:
        a = ci.chunk_start_offset + ci.chunk_length
        for i in range(a + 20, a + ci.message_index_length, 37):
            data[i] ^= 0x5A
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("k", [1, 4])
def test_damaged_chunk_same_error_and_recovery(logs: dict[str, Path], tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch, k: int) -> None:
    bad = _flip(logs["mcap"], tmp_path / "flipped.mcap", "chunk", k)

    def fail() -> tuple[str, int | None]:
        with pytest.raises(LogReadError) as ei:
            _read(bad, ROLES)
        return str(ei.value), ei.value.recovered
    ea = fail()
    with monkeypatch.context() as mp:
        _per_message(mp)
        eb = fail()
    assert ea == eb and "damaged" in ea[0]
    got = _compare(bad, monkeypatch, recover=True)
    full, _, _ = _read(logs["mcap"], ROLES)
    n_got = sum(len(v.stamp_ns) for v in got.values())
    assert 0 < n_got < sum(len(v.stamp_ns) for v in full.values())  # one chunk skipped


def test_damaged_message_index_reads_as_before(logs: dict[str, Path], tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Garbage in a chunk's message index records (not CRC-protected, never read by the
    per-message path): the chunk is walked instead, nothing is lost or invented."""
    bad = _flip(logs["mcap"], tmp_path / "index.mcap", "index", 2)
    got = _compare(bad, monkeypatch)
    with monkeypatch.context() as mp:
        _per_message(mp)
        ref, _, _ = _read(logs["mcap"], ROLES)
    for r in ref:
        _assert_same(got[r], ref[r])


def test_truncated_mcap_has_no_batches_and_reads_as_before(logs: dict[str, Path],
                                                           tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    data = logs["mcap"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    src = fmts.open_source(cut)
    try:
        assert src.iter_batches({c.gid for c in src.conns}) is None  # streamed: per message
    finally:
        src.close()
    with open_log(cut, recover=True) as log:
        imu = log.read("imu")
    assert 0 < len(imu) < 120


def test_batches_match_iter_raw_message_for_message(logs: dict[str, Path]) -> None:
    """The batches hold the same messages (channel, log time, bytes) in the same order as
    iter_raw, for any subset of channels."""
    src = fmts.open_source(logs["ros2-mcap"])
    try:
        gids = [c.gid for c in src.conns]
        for want in (set(gids), set(gids[::3]), {gids[-1]}):
            raw = [(g, t, bytes(d)) for g, t, d in src.iter_raw(want)]
            it = src.iter_batches(want)
            assert it is not None
            got = [(int(g), int(t), b.data[s:e]) for b in it
                   for g, t, s, e in zip(b.conn, b.log_ns, b.start, b.end, strict=True)]
            assert got == raw and len(raw) > 0
    finally:
        src.close()


_ROLE_OF = {"/imu/data": "imu", "/mocap/quadrotor/pose": "mocap_vehicle",
            "/mocap/target/pose": "mocap_target", "/vision/tag_pose": "tag_pose",
            "/controller/command": "command", "/vision/relative_velocity": "relative_velocity",
            "/sim/eta_f": "truth_eta_f", "/sim/vehicle/odom": "truth_vehicle",
            "/estimator/relative_state": "relative_state"}


def test_index_entry_pointing_at_another_channels_record(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    """A message index entry copied from another channel's index (a real message record, its
    true log time): the record's channel does not match, the chunk is walked."""
    from mcap.reader import make_reader

    p = tmp_path / "h.mcap"
    _hand_mcap(p, malformed=False, chunk_size=16384)
    with p.open("rb") as fh:
        summ = make_reader(fh).get_summary()
    ci = min(summ.chunk_indexes, key=lambda c: c.chunk_start_offset)
    (a_cid, a_off), (b_cid, b_off) = sorted(ci.message_index_offsets.items())[:2]
    data = bytearray(p.read_bytes())
    data[a_off + 15:a_off + 31] = data[b_off + 15:b_off + 31]
    bad = tmp_path / "crossed.mcap"
    bad.write_bytes(bytes(data))
    other = _ROLE_OF[summ.channels[b_cid].topic]
    roles = [r for r in ROLES if r != other]  # b's channel not wanted: only its id tells
    assert _ROLE_OF[summ.channels[a_cid].topic] in roles
    got = _compare(bad, monkeypatch, roles)
    with monkeypatch.context() as mp:
        _per_message(mp)
        ref, _, _ = _read(p, roles)
    for r in ref:
        _assert_same(got[r], ref[r])


def test_real_rosbag2_mcap_batches_match_iter_raw(real_bags: Path) -> None:
    """MCAP files written by ros2 bag (rosbag2_storage_mcap, real CRCs and message indexes):
    the chunk batches hold exactly iter_raw's messages."""
    files = sorted(real_bags.glob("*/*.mcap"))
    assert files
    for f in files:
        src = fmts.McapSource(str(f))
        try:
            want = {c.gid for c in src.conns}
            raw = [(g, t, bytes(d)) for g, t, d in src.iter_raw(want)]
            it = src.iter_batches(want)
            assert it is not None
            got = [(int(g), int(t), b.data[s:e]) for b in it
                   for g, t, s, e in zip(b.conn, b.log_ns, b.start, b.end, strict=True)]
            assert got == raw, f.name
        finally:
            src.close()
