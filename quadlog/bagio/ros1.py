"""A direct reader of ROS1 bag files (format 2.0).

Why our own: rosbags' ROS1 reader is 5-6x slower than mcap on the same messages, mostly in
per-message record parsing and generic deserialisation. A bag's index (connection and chunk-info
records at ``index_pos``, and the index-data records after each chunk) tells exactly which chunks
hold a topic and where each of its messages sits in the uncompressed chunk, so a role is read by
decompressing only the chunks that contain it and slicing its messages at the indexed offsets.

When the index is missing or damaged (a bag cut short while recording, ``webviz_invalid.bag``)
the file is scanned sequentially instead and every message before the damage is recovered.

Record layout (http://wiki.ros.org/Bags/Format/2.0): ``header_len u32, header, data_len u32,
data``; the header is a sequence of ``field_len u32, name=value`` fields; ``op`` is one byte.
"""

from __future__ import annotations

import bz2
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from quadlog.errors import DataLoss

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG_DATA = 0x02
OP_BAG_HEADER = 0x03
OP_INDEX_DATA = 0x04
OP_CHUNK = 0x05
OP_CHUNK_INFO = 0x06
OP_CONNECTION = 0x07

# lz4 raises RuntimeError on corrupt frames, bz2 OSError/ValueError
_CHUNK_ERRORS = (ValueError, KeyError, IndexError, struct.error, OSError, EOFError,
                 RuntimeError, MemoryError)

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_TIME = struct.Struct("<II")


class BagDamage(Exception):
    """The bag is damaged at ``offset``; ``recovered`` messages were read before it.
    ``recoverable``: what a reading that skips the damaged chunk keeps (per the index), when
    known."""

    def __init__(self, what: str, offset: int, recovered: int = 0,
                 recoverable: int | None = None) -> None:
        self.what = what
        self.offset = offset
        self.recovered = recovered
        self.recoverable = recoverable
        super().__init__(what)


@dataclass
class BagConnection:
    id: int
    topic: str
    msgtype: str  # as in the bag: pkg/Type
    msgdef: str
    md5sum: str = ""
    count: int = 0


@dataclass
class ChunkInfo:
    pos: int  # file offset of the chunk record
    start_ns: int
    end_ns: int
    counts: dict[int, int] = field(default_factory=dict)  # connection id -> messages


_INDEX_DT = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("off", "<u4")])
_B4 = np.arange(4)


def u32_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Little-endian uint32 at arbitrary (unaligned) byte offsets of a uint8 buffer -> int64."""
    b = buf[offsets[:, None] + _B4].astype(np.int64)
    return b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16) | (b[:, 3] << 24)


@dataclass
class ChunkBatch:
    """The wanted messages of one decompressed chunk: ``data[start[i]:end[i]]`` is message i
    (connection ``conn[i]``, log time ``log_ns[i]``), in chunk order."""

    data: bytes
    conn: np.ndarray
    log_ns: np.ndarray
    start: np.ndarray
    end: np.ndarray


def _fields(buf: bytes | memoryview, off: int, end: int) -> dict[str, bytes]:
    """Parse a record header's ``len name=value`` fields between off and end."""
    out: dict[str, bytes] = {}
    while off + 4 <= end:
        (n,) = _U32.unpack_from(buf, off)
        off += 4
        if n > end - off:
            raise ValueError("header field runs past the record header")
        raw = bytes(buf[off:off + n])
        off += n
        eq = raw.find(b"=")
        if eq < 0:
            raise ValueError("header field without '='")
        out[raw[:eq].decode("latin-1")] = raw[eq + 1:]
    return out


def _time_ns(raw: bytes) -> int:
    sec, nsec = _TIME.unpack(raw[:8])
    return sec * 1_000_000_000 + nsec


def _conn_from(hdr: dict[str, bytes], data: dict[str, bytes]) -> BagConnection:
    cid = _U32.unpack(hdr["conn"][:4])[0]
    topic = hdr.get("topic", data.get("topic", b"")).decode("utf-8", "replace")
    return BagConnection(
        id=cid, topic=topic,
        msgtype=data.get("type", b"").decode("utf-8", "replace"),
        msgdef=data.get("message_definition", b"").decode("utf-8", "replace"),
        md5sum=data.get("md5sum", b"").decode("latin-1"),
    )


def decompress(compression: str, data: bytes | memoryview, size: int) -> bytes:
    """Decompress one chunk's data ("none", "bz2" or "lz4") and check its promised size."""
    if compression == "none":
        out = bytes(data)
    elif compression == "bz2":
        out = bz2.decompress(data)
    elif compression == "lz4":
        import lz4.frame

        out = lz4.frame.decompress(bytes(data))
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(out) != size:
        raise ValueError(f"chunk decompressed to {len(out)} bytes, header says {size}")
    return out


class Ros1Bag:
    """An open ROS1 bag. ``connections`` and per-connection ``count`` come from the index, or,
    when the index is unusable, from one sequential scan (``indexed`` is then False and
    ``damage`` describes where the scan stopped, if it did)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = str(path)
        self.size = os.path.getsize(self.path)
        self._fh = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        self.connections: dict[int, BagConnection] = {}
        self.chunks: list[ChunkInfo] = []
        self.indexed = False
        self.damage: BagDamage | None = None
        self._index_pos: int | None = None  # from the bag header, once read
        self.index_problem = ""
        self.messages_scanned = 0
        try:
            self._open()
        except BaseException:
            self._fh.close()
            raise

    def _open(self) -> None:
        magic = self._fh.read(len(MAGIC))
        if magic != MAGIC:
            if magic.startswith(b"#ROSBAG V"):
                raise ValueError(f"unsupported bag version {magic.strip().decode('latin-1')!r}"
                                 " (only 2.0)")
            raise ValueError("not a ROS1 bag (no '#ROSBAG V2.0' magic)")
        if self.size <= len(MAGIC):
            raise ValueError("the file ends right after the '#ROSBAG V2.0' magic (no bag header,"
                             " no messages)")
        try:
            self._read_index()
            self.indexed = True
        except (ValueError, KeyError, struct.error, OSError, EOFError) as err:
            self.index_problem = str(err)
            self.connections.clear()
            self.chunks.clear()
            self._scan_for_connections()
            ip = self._index_pos
            if self.damage is None and ip is not None and ip >= self.size:
                # cut at a record boundary (e.g. right after the bag header): the scan meets
                # no broken record, but the header promised an index past the end of the file
                self.damage = BagDamage(
                    f"truncated: the bag header points to its index at byte {ip}, past the end "
                    f"of the file ({self.size} bytes)", self.size, self.messages_scanned)

    def close(self) -> None:
        self._fh.close()

    # ---------------------------------------------------------------------------------------
    # records

    def _read_record_at(self, pos: int) -> tuple[dict[str, bytes], bytes, int]:
        """Read the record at ``pos``: (header fields, data, position after the record)."""
        fh = self._fh
        fh.seek(pos)
        raw = fh.read(4)
        if len(raw) < 4:
            raise EOFError("file ends inside a record length")
        (hlen,) = _U32.unpack(raw)
        if hlen > self.size - pos:
            raise ValueError(f"record header length {hlen} runs past the end of the file")
        hbuf = fh.read(hlen)
        raw = fh.read(4)
        if len(hbuf) < hlen or len(raw) < 4:
            raise EOFError("file ends inside a record header")
        (dlen,) = _U32.unpack(raw)
        end = pos + 8 + hlen + dlen
        if end > self.size:
            raise EOFError(f"record data ({dlen} bytes) runs past the end of the file")
        data = fh.read(dlen)
        return _fields(hbuf, 0, hlen), data, end

    def _read_index(self) -> None:
        hdr, _data, _end = self._read_record_at(len(MAGIC))
        if hdr.get("op") != bytes([OP_BAG_HEADER]):
            raise ValueError("first record is not the bag header")
        index_pos = _U64.unpack(hdr["index_pos"][:8])[0]
        self._index_pos = index_pos if index_pos else None
        conn_count = _U32.unpack(hdr["conn_count"][:4])[0]
        chunk_count = _U32.unpack(hdr["chunk_count"][:4])[0]
        if index_pos == 0:
            raise ValueError("bag was not closed (index_pos is 0, the bag is unindexed)")
        if index_pos >= self.size and (conn_count or chunk_count):
            raise ValueError(f"header points to the index at byte {index_pos}, past the end of"
                             f" the file ({self.size} bytes)")
        pos = index_pos
        for _ in range(conn_count):
            h, d, pos = self._read_record_at(pos)
            if h.get("op") != bytes([OP_CONNECTION]):
                raise ValueError("expected a connection record in the index")
            c = _conn_from(h, _fields(d, 0, len(d)))
            self.connections[c.id] = c
        for _ in range(chunk_count):
            h, d, pos = self._read_record_at(pos)
            if h.get("op") != bytes([OP_CHUNK_INFO]):
                raise ValueError("expected a chunk-info record in the index")
            ci = ChunkInfo(pos=_U64.unpack(h["chunk_pos"][:8])[0],
                           start_ns=_time_ns(h["start_time"]), end_ns=_time_ns(h["end_time"]))
            n = _U32.unpack(h["count"][:4])[0]
            for k in range(n):
                cid, cnt = struct.unpack_from("<II", d, 8 * k)
                ci.counts[cid] = cnt
                if cid in self.connections:
                    self.connections[cid].count += cnt
            self.chunks.append(ci)

    # ---------------------------------------------------------------------------------------
    # sequential scan (no usable index)

    def _iter_sequential(self) -> Iterator[tuple[str, object]]:
        """Yield ("conn", BagConnection) and ("msg", (conn_id, log_ns, data)) in file order;
        raises BagDamage where the file stops making sense."""
        pos = len(MAGIC)
        n_msgs = 0
        while pos < self.size:
            try:
                h, d, nxt = self._read_record_at(pos)
                op = h.get("op", b"\xff")[0]
                if op == OP_CHUNK:
                    comp = h.get("compression", b"none").decode("latin-1")
                    size = _U32.unpack(h["size"][:4])[0]
                    inner = decompress(comp, d, size)
                    items = list(self._iter_chunk_records(inner))
                elif op == OP_CONNECTION:
                    items = [("conn", _conn_from(h, _fields(d, 0, len(d))))]
                elif op == OP_MSG_DATA:
                    items = [("msg", (_U32.unpack(h["conn"][:4])[0], _time_ns(h["time"]), d))]
                else:
                    items = []
            except _CHUNK_ERRORS as err:
                what = f"truncated or corrupt record at byte {pos} of {self.size} ({err})"
                kept = self._partial_chunk(pos)
                for kind, item in kept:  # the intact messages of a cut uncompressed chunk
                    if kind == "msg":
                        n_msgs += 1
                    yield kind, item
                if kept:
                    k = sum(kind == "msg" for kind, _ in kept)
                    what += (f"; that chunk's first {k} messages, before the cut, are intact")
                raise BagDamage(what, pos, n_msgs, n_msgs) from None
            for kind, item in items:
                if kind == "msg":
                    n_msgs += 1
                yield kind, item
            pos = nxt

    def _partial_chunk(self, pos: int) -> list[tuple[str, object]]:
        """The complete records of a chunk record at ``pos`` that the file cuts short (its
        data runs past the end of the file). An uncompressed chunk stores its messages as they
        are, so every message record before the cut is intact; an lz4 chunk gives back its
        complete frame blocks (bz2's 900 kB blocks rarely fit a chunk: usually nothing). []
        for a record that is not a chunk."""
        fh = self._fh
        try:
            fh.seek(pos)
            (hlen,) = _U32.unpack(fh.read(4))
            if hlen > self.size - pos:
                return []
            h = _fields(fh.read(hlen), 0, hlen)
            if h.get("op", b"\xff")[0] != OP_CHUNK:
                return []
            fh.read(4)  # the chunk's data length (past the end of the file)
            data = fh.read()
            comp = h.get("compression", b"none")
            if comp == b"lz4":
                import lz4.frame

                data = lz4.frame.LZ4FrameDecompressor().decompress(data)
            elif comp == b"bz2":
                data = bz2.BZ2Decompressor().decompress(data)
            elif comp != b"none":
                return []
        except (ValueError, KeyError, IndexError, struct.error, OSError, RuntimeError, EOFError):
            return []
        out: list[tuple[str, object]] = []
        try:
            for item in self._iter_chunk_records(data):
                out.append(item)
        except (ValueError, KeyError, IndexError, struct.error):
            pass  # the record the cut runs through, and nothing after it
        return out

    @staticmethod
    def _iter_chunk_records(inner: bytes) -> Iterator[tuple[str, object]]:
        off, end = 0, len(inner)
        while off < end:
            (hlen,) = _U32.unpack_from(inner, off)
            h = _fields(inner, off + 4, off + 4 + hlen)
            (dlen,) = _U32.unpack_from(inner, off + 4 + hlen)
            d0 = off + 8 + hlen
            if d0 + dlen > end:
                raise ValueError("message record runs past the end of its chunk")
            op = h.get("op", b"\xff")[0]
            if op == OP_MSG_DATA:
                yield "msg", (_U32.unpack(h["conn"][:4])[0], _time_ns(h["time"]),
                              inner[d0:d0 + dlen])
            elif op == OP_CONNECTION:
                yield "conn", _conn_from(h, _fields(inner, d0, d0 + dlen))
            off = d0 + dlen

    def _scan_for_connections(self) -> None:
        try:
            for kind, item in self._iter_sequential():
                if kind == "conn":
                    assert isinstance(item, BagConnection)
                    self.connections.setdefault(item.id, item)
                else:
                    cid = item[0]  # type: ignore[index]
                    if cid in self.connections:
                        self.connections[cid].count += 1
                    self.messages_scanned += 1
        except BagDamage as dmg:
            self.damage = dmg

    # ---------------------------------------------------------------------------------------
    # reading

    def iter_raw(self, conn_ids: set[int], skip_damaged: bool = False,
                 warnings: list[str] | None = None) -> Iterator[tuple[int, int, bytes]]:
        """Yield (connection id, log time ns, serialized message) for the given connections,
        chunk by chunk in file order. Raises BagDamage on a damaged chunk (``recovered`` counts
        the messages already yielded)."""
        if not self.indexed:
            yield from self._iter_raw_sequential(conn_ids)
            return
        for batch in self.iter_batches(conn_ids, skip_damaged, warnings):
            inner = batch.data
            yield from zip(batch.conn.tolist(), batch.log_ns.tolist(),
                           [inner[a:b] for a, b in zip(batch.start.tolist(),
                                                       batch.end.tolist(), strict=True)],
                           strict=True)

    def iter_batches(self, conn_ids: set[int], skip_damaged: bool = False,
                     warnings: list[str] | None = None) -> Iterator[ChunkBatch]:
        """Indexed bags only: one ChunkBatch per chunk holding the connections, in file order.
        Raises BagDamage on a damaged chunk unless ``skip_damaged`` (then a warning)."""
        n = 0
        for k, ci in enumerate(self.chunks):
            if not any(c in ci.counts for c in conn_ids):
                continue
            try:
                batch = self._chunk_batch(ci, conn_ids)
            except _CHUNK_ERRORS as err:
                what = f"corrupt chunk at byte {ci.pos} ({type(err).__name__}: {err})"
                if not skip_damaged:
                    # skipping this chunk keeps the messages before it and those of the later
                    # chunks (per the index; a later chunk may be damaged too)
                    later = sum(c.counts.get(i, 0) for c in self.chunks[k + 1:]
                                for i in conn_ids)
                    raise BagDamage(what, ci.pos, n, n + later) from None
                if warnings is not None:
                    warnings.append(DataLoss(f"{what}: skipped"))
                continue
            n += batch.conn.size
            yield batch

    def _chunk_batch(self, ci: ChunkInfo, conn_ids: set[int]) -> ChunkBatch:
        h, d, pos = self._read_record_at(ci.pos)
        if h.get("op") != bytes([OP_CHUNK]):
            raise ValueError("chunk-info points at a record that is not a chunk")
        inner = decompress(h.get("compression", b"none").decode("latin-1"), d,
                           _U32.unpack(h["size"][:4])[0])
        # the index-data records for this chunk follow it directly, one per connection; each
        # holds (sec u32, nsec u32, offset u32) per message, parsed here in bulk
        cids, entries = [], []
        for _ in range(len(ci.counts)):
            ih, idata, pos = self._read_record_at(pos)
            if ih.get("op") != bytes([OP_INDEX_DATA]):
                raise ValueError("expected an index-data record after the chunk")
            cid = _U32.unpack(ih["conn"][:4])[0]
            if cid not in conn_ids:
                continue
            cnt = _U32.unpack(ih["count"][:4])[0]
            if 12 * cnt > len(idata):
                raise ValueError("index-data record shorter than its count")
            e = np.frombuffer(idata, dtype=_INDEX_DT, count=cnt)
            entries.append(e)
            cids.append(np.full(cnt, cid, dtype=np.int64))
        if not entries:
            z = np.zeros(0, np.int64)
            return ChunkBatch(inner, z, z, z, z)
        e = np.concatenate(entries)
        conn = np.concatenate(cids)
        order = np.argsort(e["off"], kind="stable")
        e, conn = e[order], conn[order]
        buf = np.frombuffer(inner, dtype=np.uint8)
        off = e["off"].astype(np.int64)
        size = len(inner)
        if off.size and off.max() + 4 > size:
            raise ValueError("index points past the end of its chunk")
        hlen = u32_at(buf, off)
        start = off + 8 + hlen
        if start.size and start.max() > size:
            raise ValueError("indexed message header runs past the end of its chunk")
        dlen = u32_at(buf, start - 4)
        end = start + dlen
        if end.size and end.max() > size:
            raise ValueError("indexed message runs past the end of its chunk")
        log_ns = e["sec"].astype(np.int64) * 1_000_000_000 + e["nsec"].astype(np.int64)
        return ChunkBatch(inner, conn, log_ns, start, end)

    def _iter_raw_sequential(self, conn_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
        stop = self.damage.offset if self.damage else None
        try:
            for kind, item in self._iter_sequential():
                if kind == "msg" and item[0] in conn_ids:  # type: ignore[index]
                    yield item  # type: ignore[misc]
        except BagDamage as dmg:
            if stop is not None and dmg.offset >= stop:
                return  # the damage already reported at open
            raise
