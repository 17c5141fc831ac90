"""Raw message sources, one per container format. Each yields (connection id, log_ns, bytes).

- MCAP files: mcap's SeekingReader (summary + chunk indexes, CRCs validated, only the chunks
  holding the wanted channels are read). Without a usable summary (a file cut short) mcap's
  StreamReader walks the file and every message before the damage is recovered.
- ROS1 .bag: quadlog.bagio.ros1 (index-driven, see there).
- rosbag2 folders: metadata.yaml lists the storage files, which are read directly: .mcap as
  above, .db3 through sqlite3. Reading the storage directly sidesteps rosbags' folder reader
  yielding nothing when the QoS text in metadata.yaml differs from the file's; the promised
  per-topic counts are still compared with what the storage holds.

Library exceptions stop here: sources raise ``SourceError`` (unreadable) or ``Damage`` (damaged
after ``recovered`` messages); the reader turns both into one-line LogReadErrors.
"""

from __future__ import annotations

import os
import sqlite3
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadlog.bagio.decode import normalize_msgtype
from quadlog.errors import DataLoss

#: exceptions the libraries raise on bad files besides their own classes
LIB_ERRORS: tuple[type[BaseException], ...] = (
    TypeError, KeyError, IndexError, ValueError, struct.error, OSError, EOFError, zlib.error,
    RuntimeError, UnicodeDecodeError, AttributeError, AssertionError, sqlite3.Error, MemoryError,
    OverflowError,
)


def _mcap_errors() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError

    extra: list[type[BaseException]] = []
    try:  # zstd chunk corruption raises zstandard's own error class
        import zstandard

        extra.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - mcap depends on it
        pass
    return (McapError, *LIB_ERRORS, *extra)


class SourceError(Exception):
    """The file cannot be read at all."""


class Damage(Exception):
    """Damage found while reading after ``recovered`` messages."""

    def __init__(self, what: str, recovered: int, recoverable: int | None = None) -> None:
        self.what = what
        self.recovered = recovered
        #: what a reading that skips the damaged chunk keeps, when the index tells
        self.recoverable = recoverable
        super().__init__(what)


@dataclass
class Conn:
    gid: int  # unique within the log
    topic: str
    msgtype: str  # normalised pkg/msg/Type
    encoding: str  # "ros1" | "cdr" | anything else (then not decodable)
    msgdef: str
    schema_encoding: str = ""
    count: int | None = None
    file: str = ""
    qos: str = ""  # rosbag2: offered_qos_profiles text stored with the topic


class Source:
    path: str
    format: str
    conns: list[Conn]
    warnings: list[str]
    damage: str | None = None  # what is wrong, when found at open
    skip_damaged: bool = False  # skip a damaged chunk (with a warning) instead of raising
    recovered: int | None = None  # messages readable before that damage
    size_bytes: int = 0

    def iter_raw(self, gids: set[int]) -> Iterator[tuple[int, int, bytes | memoryview]]:
        raise NotImplementedError

    def span(self) -> tuple[int, int] | None:
        """(first, last) log time [ns] from the file's index, or None when it has none."""
        return None

    def iter_batches(self, gids: set[int]) -> Iterator[Any] | None:
        """ros1.ChunkBatch per chunk (bulk decoding) for indexed ROS1 bags and MCAP files with a
        summary; else None (then only ``iter_raw``)."""
        return None

    def close(self) -> None:  # pragma: no cover - overridden
        pass


def _err_text(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


# -----------------------------------------------------------------------------------------------
# MCAP


class McapSource(Source):
    def __init__(self, path: str, gid_base: int = 0, fmt: str = "mcap") -> None:
        from mcap.reader import SeekingReader

        self.path, self.format, self.conns, self.warnings = path, fmt, [], []
        self.size_bytes = os.path.getsize(path)
        errors = _mcap_errors()
        self._fh = open(path, "rb")  # noqa: SIM115 - closed in close()
        self._gid: dict[int, int] = {}
        self._mode = "seek"
        self._span: tuple[int, int] | None = None
        try:
            self._reader: Any = SeekingReader(self._fh, validate_crcs=True)
        except errors as err:
            self._fh.close()
            raise SourceError(f"not a valid MCAP file ({_err_text(err)})") from None
        summary = None
        try:
            summary = self._reader.get_summary()
        except errors as err:
            self.warnings.append(f"summary section unreadable ({_err_text(err)})")
        if summary is None or (summary.statistics is not None
                               and summary.statistics.message_count > 0
                               and not summary.chunk_indexes):
            self._mode = "stream"
            self._scan(gid_base)
            return
        st = summary.statistics
        if st is not None and st.message_count > 0:
            self._span = (int(st.message_start_time), int(st.message_end_time))
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for i, (cid, ch) in enumerate(sorted(summary.channels.items())):
            sch = summary.schemas.get(ch.schema_id)
            self._add(gid_base + i, cid, ch, sch, counts.get(cid, 0) if counts else None)

    def _add(self, gid: int, cid: int, ch: Any, sch: Any, count: int | None) -> None:
        enc = ch.message_encoding
        self._gid[cid] = gid
        self.conns.append(Conn(
            gid=gid, topic=ch.topic,
            msgtype=normalize_msgtype(sch.name) if sch is not None else "",
            encoding=enc, msgdef=sch.data.decode("utf-8", "replace") if sch is not None else "",
            schema_encoding=sch.encoding if sch is not None else "", count=count, file=self.path,
            qos=str(ch.metadata.get("offered_qos_profiles", ""))))

    def _scan(self, gid_base: int) -> None:
        """No summary: walk the file once for channels and counts, stopping at the damage."""
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, Any] = {}
        counts: dict[int, int] = {}
        n = 0
        self._fh.seek(0)
        try:
            for rec in StreamReader(self._fh, validate_crcs=True).records:
                if isinstance(rec, Message):
                    counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                    n += 1
                    t = rec.log_time
                    self._span = (t, t) if self._span is None else (
                        min(self._span[0], t), max(self._span[1], t))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel) and rec.id not in self._gid:
                    self._add(gid_base + len(self.conns), rec.id, rec, schemas.get(rec.schema_id),
                              0)
        except _mcap_errors() as err:
            self.damage = f"truncated or damaged MCAP ({_err_text(err)})"
            self.recovered = n
        for c in self.conns:
            cid = next(k for k, g in self._gid.items() if g == c.gid)
            c.count = counts.get(cid, 0)

    def iter_raw(self, gids: set[int]) -> Iterator[tuple[int, int, bytes | memoryview]]:
        want = {cid: g for cid, g in self._gid.items() if g in gids}
        if not want:
            return
        n = 0
        errors = _mcap_errors()
        if self._mode == "seek":
            yield from self._iter_chunks(want)
            return
        from mcap.records import Message
        from mcap.stream_reader import StreamReader

        self._fh.seek(0)
        try:
            for rec in StreamReader(self._fh, validate_crcs=True).records:
                if isinstance(rec, Message):
                    g = want.get(rec.channel_id)
                    if g is not None:
                        n += 1
                        yield g, rec.log_time, rec.data
        except errors as err:
            if self.damage is None:
                raise Damage(f"damaged MCAP ({_err_text(err)})", n, n) from None
            # the damage reported at open: the messages before it are all there is

    def iter_batches(self, gids: set[int]) -> Iterator[Any] | None:
        """With a summary (chunk indexes): one ros1.ChunkBatch per chunk holding a wanted
        channel, the same chunks in the same order with the same CRC check and damage policy as
        ``iter_raw``; messages in record order within a chunk. Without one (a file cut short,
        read by streaming): None."""
        if self._mode != "seek":
            return None
        return self._iter_chunk_batches(gids)

    def _wanted_chunks(self, want: dict[int, int]) -> list[Any]:
        summary = self._reader.get_summary()
        return sorted((ci for ci in summary.chunk_indexes
                       if not ci.message_index_offsets
                       or any(c in ci.message_index_offsets for c in want)),
                      key=lambda ci: ci.chunk_start_offset)

    def _iter_chunk_batches(self, gids: set[int]) -> Iterator[Any]:
        from quadlog.bagio.ros1 import ChunkBatch

        want = {cid: g for cid, g in self._gid.items() if g in gids}
        if not want:
            return

        def locate(ci: Any, chunk: Any, data: bytes) -> tuple[bytes, tuple[np.ndarray, ...]]:
            # the message index locates the wanted records without walking every record; it
            # is only trusted for a CRC-checked chunk and when every entry points at a
            # well-formed message record of its channel (else: the walk, as iter_raw)
            got = (self._indexed_records(ci, data, want) if chunk.uncompressed_crc != 0
                   else None)
            return data, (got if got is not None else _walk_chunk(data, want))

        for data, (g, t, st, en) in self._each_chunk(want, locate, lambda r: int(r[1][0].size)):
            yield ChunkBatch(data=data, conn=g, log_ns=t, start=st, end=en)

    def _indexed_records(self, ci: Any, data: bytes, want: dict[int, int]
                         ) -> tuple[np.ndarray, ...] | None:
        """(gid, log_ns, start, end) of the wanted channels' messages in a decompressed chunk,
        from the chunk's MessageIndex records, sorted by offset (record order); None when the
        index is missing, unreadable or inconsistent with the chunk (then the caller walks)."""
        offs = ci.message_index_offsets
        base = ci.chunk_start_offset + ci.chunk_length
        size = ci.message_index_length
        if not offs or size <= 0 or any(o < base or o >= base + size for o in offs.values()):
            return None
        try:
            self._fh.seek(base)
            block = self._fh.read(size)
        except OSError:
            return None
        if len(block) != size:
            return None
        parts = []
        for cid, g in want.items():
            o = offs.get(cid)
            if o is None:
                continue
            o -= base
            if o + 15 > size or block[o] != 0x07:
                return None
            rec_len, ch, nbytes = _MIDX_HEAD.unpack_from(block, o + 1)
            if ch != cid or nbytes % 16 or 6 + nbytes > rec_len or o + 9 + rec_len > size:
                return None
            e = np.frombuffer(block, dtype="<u8", count=nbytes // 8, offset=o + 15)
            parts.append((g, e[0::2], e[1::2]))
        if not parts:
            return _EMPTY_BATCH
        gid = np.concatenate([np.full(t.size, g, dtype=np.int64) for g, t, _ in parts])
        log_ns = np.concatenate([t for _, t, _ in parts])
        off = np.concatenate([o for _, _, o in parts])
        if off.size == 0:
            return _EMPTY_BATCH
        end = len(data)
        if int(off.max()) + 31 > end:
            return None
        order = np.argsort(off, kind="stable")
        gid, log_ns, off = gid[order], log_ns[order], off[order].astype(np.int64)
        buf = np.frombuffer(data, dtype=np.uint8)
        length_u = _u64_at(buf, off + 1)
        if not ((length_u >= 22) & (length_u <= end)).all():
            return None
        length = length_u.astype(np.int64)
        start = off + 31  # opcode, length, channel_id, sequence, log_time, publish_time
        stop = off + 9 + length
        # every entry must point at a message record of its channel with the indexed log time,
        # inside the chunk, the records not overlapping
        if not ((buf[off] == 0x05) & (stop <= end)).all():
            return None
        if off.size > 1 and not (stop[:-1] <= off[1:]).all():
            return None
        lut = np.full(max(want) + 1, -1, dtype=np.int64)
        for cid, g in want.items():
            lut[cid] = g
        rec_cid = buf[off + 9].astype(np.int64) | (buf[off + 10].astype(np.int64) << 8)
        if (rec_cid >= lut.size).any() or not (lut[rec_cid] == gid).all():
            return None
        if not (_u64_at(buf, off + 15) == log_ns).all():
            return None
        return gid, log_ns.astype(np.int64), start, stop

    def span(self) -> tuple[int, int] | None:
        return self._span

    def _iter_chunks(self, want: dict[int, int]
                     ) -> Iterator[tuple[int, int, bytes | memoryview]]:
        """Chunks holding the wanted channels, in file order, each CRC-checked; a damaged chunk
        raises Damage (or, with ``skip_damaged``, is skipped with a warning)."""
        for msgs in self._each_chunk(want, lambda ci, chunk, data: _chunk_messages(data, want),
                                     len):
            yield from msgs

    def _each_chunk(self, want: dict[int, int], process: Any, count: Any) -> Iterator[Any]:
        """``process(chunk_index, chunk, decompressed CRC-checked bytes)`` of each chunk holding
        the wanted channels, in file order, with the damage policy: an error reading or
        processing a chunk raises Damage (messages so far: the sum of ``count(result)``), or
        with ``skip_damaged`` skips the chunk with a warning."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk

        errors = _mcap_errors()
        n = 0
        for ci in self._wanted_chunks(want):
            try:
                self._fh.seek(ci.chunk_start_offset + 1 + 8)
                chunk = Chunk.read(ReadDataStream(self._fh))
                res = process(ci, chunk, _chunk_bytes(chunk))
            except errors as err:
                what = (f"damaged MCAP chunk at byte {ci.chunk_start_offset}"
                        f" ({_err_text(err)})")
                if not self.skip_damaged:
                    raise Damage(what, n) from None
                self.warnings.append(DataLoss(f"{what}: skipped"))
                continue
            n += count(res)
            yield res

    def close(self) -> None:
        self._fh.close()


_REC = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQ")  # channel_id, sequence, log_time (publish_time follows)


def _chunk_bytes(chunk: Any) -> bytes:
    """Decompress an MCAP chunk and check its CRC (as mcap's reader does)."""
    from mcap import stream_reader as sr

    if chunk.compression == "zstd":
        data = sr.zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        data = sr.lz4.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch (the chunk is corrupt)")
    return data


def _chunk_messages(data: bytes, want: dict[int, int]
                    ) -> list[tuple[int, int, bytes | memoryview]]:
    """The wanted channels' messages in one decompressed chunk. Walking the records with
    struct and slicing only the wanted payloads avoids building a record object per message of
    every channel (mcap's breakup_chunk), which dominated reading one role of many."""
    gs, ts, ss, es = _walk_records(data, want)
    view = memoryview(data)
    return [(g, t, view[st:en]) for g, t, st, en in zip(gs, ts, ss, es, strict=True)]


def _walk_records(data: bytes, want: dict[int, int]
                  ) -> tuple[list[int], list[int], list[int], list[int]]:
    """(gid, log_ns, start, end) of the wanted channels' message payloads in a decompressed
    chunk, in record order; ValueError when the records do not tile the chunk."""
    gs: list[int] = []
    ts: list[int] = []
    ss: list[int] = []
    es: list[int] = []
    off, end = 0, len(data)
    rec, head = _REC.unpack_from, _MSG_HEAD.unpack_from
    while off < end:
        op, length = rec(data, off)
        c = off + 9
        if op == 0x05:
            cid, _seq, log_time = head(data, c)
            g = want.get(cid)
            if g is not None:
                if c + length > end or length < 22:
                    raise ValueError("message record runs past the end of its chunk")
                gs.append(g)
                ts.append(log_time)
                ss.append(c + 22)
                es.append(c + length)
        off = c + length
    if off != end:
        raise ValueError("chunk records do not fill the chunk")
    return gs, ts, ss, es


_MIDX_HEAD = struct.Struct("<QHI")  # MessageIndex: record length, channel_id, records length
_EMPTY_BATCH = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                np.zeros(0, np.int64))
_B8 = np.arange(8)


def _u64_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Little-endian uint64 at arbitrary (unaligned) byte offsets of a uint8 buffer -> uint64."""
    return np.ascontiguousarray(buf[offsets[:, None] + _B8]).view("<u8").ravel()


def _walk_chunk(data: bytes, want: dict[int, int]) -> tuple[np.ndarray, ...]:
    """``_chunk_messages`` as arrays (gid, log_ns, start, end of the payloads): the fallback of
    the batch path for a chunk without a usable message index. Same checks, same errors."""
    return tuple(np.array(x, dtype=np.int64) for x in _walk_records(data, want))


# -----------------------------------------------------------------------------------------------
# ROS1 bag


class BagSource(Source):
    def __init__(self, path: str, gid_base: int = 0) -> None:
        from quadlog.bagio.ros1 import Ros1Bag

        self.path, self.format, self.conns, self.warnings = path, "ros1bag", [], []
        self.size_bytes = os.path.getsize(path)
        try:
            self._bag = Ros1Bag(path)
        except (ValueError, OSError, EOFError, struct.error, KeyError) as err:
            raise SourceError(str(err)) from None
        self._gid: dict[int, int] = {}
        for i, (cid, c) in enumerate(sorted(self._bag.connections.items())):
            g = gid_base + i
            self._gid[cid] = g
            self.conns.append(Conn(gid=g, topic=c.topic, msgtype=normalize_msgtype(c.msgtype),
                                   encoding="ros1", msgdef=c.msgdef, schema_encoding="ros1msg",
                                   count=c.count, file=path))
        if not self._bag.indexed:
            self.warnings.append(f"bag index unusable ({self._bag.index_problem}); read by"
                                 " scanning the file")
        if self._bag.damage is not None:
            self.damage = f"damaged bag: {self._bag.damage}"
            self.recovered = self._bag.damage.recovered

    def span(self) -> tuple[int, int] | None:
        b = self._bag
        if b.indexed and b.chunks and any(c.counts for c in b.chunks):
            return (min(c.start_ns for c in b.chunks), max(c.end_ns for c in b.chunks))
        return None

    def iter_batches(self, gids: set[int]) -> Iterator[Any] | None:
        if not self._bag.indexed:
            return None
        return self._batches(gids)

    def _batches(self, gids: set[int]) -> Iterator[Any]:
        from quadlog.bagio.ros1 import BagDamage

        back = {g: cid for cid, g in self._gid.items()}
        want = {back[g] for g in gids if g in back}
        if not want:
            return
        lut = np.full(max(self._gid) + 1, -1, dtype=np.int64)
        for cid, g in self._gid.items():
            lut[cid] = g
        try:
            for b in self._bag.iter_batches(want, self.skip_damaged, self.warnings):
                b.conn = lut[b.conn]  # bag connection ids -> the log's ids
                yield b
        except BagDamage as dmg:
            raise Damage(f"damaged bag: {dmg}", dmg.recovered, dmg.recoverable) from None

    def iter_raw(self, gids: set[int]) -> Iterator[tuple[int, int, bytes | memoryview]]:
        from quadlog.bagio.ros1 import BagDamage

        back = {g: cid for cid, g in self._gid.items()}
        want = {back[g] for g in gids if g in back}
        if not want:
            return
        fwd = self._gid
        try:
            for cid, t, data in self._bag.iter_raw(want, self.skip_damaged, self.warnings):
                yield fwd[cid], t, data
        except BagDamage as dmg:
            raise Damage(f"damaged bag: {dmg}", dmg.recovered, dmg.recoverable) from None

    def close(self) -> None:
        self._bag.close()


# -----------------------------------------------------------------------------------------------
# rosbag2 sqlite3 storage


class Db3Source(Source):
    def __init__(self, path: str, gid_base: int = 0, fmt: str = "ros2-sqlite3",
                 serialization: dict[str, str] | None = None) -> None:
        self.path, self.format, self.conns, self.warnings = path, fmt, [], []
        self.size_bytes = os.path.getsize(path)
        try:
            self._db = sqlite3.connect(f"file:{Path(path).resolve()}?mode=ro", uri=True)
            tables = {r[0] for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"topics", "messages"} <= tables:
                raise SourceError("not a rosbag2 sqlite3 storage file (no topics/messages tables)")
            defs: dict[str, tuple[str, str]] = {}
            if "message_definitions" in tables:
                for typ, enc, text in self._db.execute(
                        "SELECT topic_type, encoding, encoded_message_definition"
                        " FROM message_definitions"):
                    defs[normalize_msgtype(typ)] = (enc, text)
            counts = dict(self._db.execute(
                "SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
            self._gid: dict[int, int] = {}
            cols = {r[1] for r in self._db.execute("PRAGMA table_info(topics)")}
            qos_col = "offered_qos_profiles" if "offered_qos_profiles" in cols else "''"
            rows = self._db.execute(
                f"SELECT id, name, type, serialization_format, {qos_col} FROM topics"
                " ORDER BY id").fetchall()
        except sqlite3.Error as err:
            raise SourceError(f"not a readable sqlite3 database ({_err_text(err)})") from None
        for i, (tid, name, typ, ser, qos) in enumerate(rows):
            g = gid_base + i
            self._gid[tid] = g
            mt = normalize_msgtype(typ)
            enc, text = defs.get(mt, ("", ""))
            self.conns.append(Conn(gid=g, topic=name, msgtype=mt, encoding=ser, msgdef=text,
                                   schema_encoding=enc, count=int(counts.get(tid, 0)), file=path,
                                   qos=str(qos or "")))

    def span(self) -> tuple[int, int] | None:
        try:
            lo, hi = self._db.execute("SELECT MIN(timestamp), MAX(timestamp) FROM messages"
                                      ).fetchone()
        except sqlite3.Error:
            return None
        return None if lo is None else (int(lo), int(hi))

    def iter_raw(self, gids: set[int]) -> Iterator[tuple[int, int, bytes | memoryview]]:
        back = {g: tid for tid, g in self._gid.items() if g in gids}
        if not back:
            return
        fwd = self._gid
        q = ("SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ("
             + ",".join("?" * len(back)) + ") ORDER BY id")
        n = 0
        try:
            for tid, t, data in self._db.execute(q, list(back.values())):
                n += 1
                yield fwd[tid], int(t), data
        except sqlite3.Error as err:
            raise Damage(f"damaged sqlite3 storage ({_err_text(err)})", n, n) from None

    def close(self) -> None:
        self._db.close()


# -----------------------------------------------------------------------------------------------
# rosbag2 folder and several files


class MultiSource(Source):
    """Several sources read as one log (split bags, or a rosbag2 folder's storage files)."""

    def __init__(self, path: str, fmt: str, parts: list[Source]) -> None:
        self.path, self.format, self.parts = path, fmt, parts
        self.conns = [c for p in parts for c in p.conns]
        self.warnings = [w for p in parts for w in p.warnings]
        self.size_bytes = sum(p.size_bytes for p in parts)
        damaged = [p for p in parts if p.damage]
        if damaged:
            self.damage = "; ".join(f"{Path(p.path).name}: {p.damage}" for p in damaged)
            self.recovered = sum(p.recovered or 0 for p in damaged)

    def span(self) -> tuple[int, int] | None:
        spans = [p.span() for p in self.parts]
        if any(sp is None for sp in spans) and any(c.count for c in self.conns):
            return None  # a part without an index: only a scan knows
        got = [sp for sp in spans if sp is not None]
        return (min(a for a, _ in got), max(b for _, b in got)) if got else None

    def iter_batches(self, gids: set[int]) -> Iterator[Any] | None:
        for p in self.parts:
            p.skip_damaged = self.skip_damaged
            p.warnings = self.warnings
        its = [p.iter_batches(gids) for p in self.parts]
        if any(it is None for it in its):
            return None
        return self._chain(its)  # type: ignore[arg-type]

    def _chain(self, its: list[Iterator[Any]]) -> Iterator[Any]:
        done = 0
        for p, it in zip(self.parts, its, strict=True):
            n = 0
            try:
                for b in it:
                    n += b.conn.size
                    yield b
            except Damage as dmg:
                raise Damage(f"{Path(p.path).name}: {dmg.what}", done + dmg.recovered,
                             None) from None
            done += n

    def iter_raw(self, gids: set[int]) -> Iterator[tuple[int, int, bytes | memoryview]]:
        done = 0
        for p in self.parts:
            p.skip_damaged = self.skip_damaged
            p.warnings = self.warnings
            n = 0
            try:
                for item in p.iter_raw(gids):
                    n += 1
                    yield item
            except Damage as dmg:
                raise Damage(f"{Path(p.path).name}: {dmg.what}", done + dmg.recovered,
                             None) from None
            done += n

    def close(self) -> None:
        for p in self.parts:
            p.close()


def _open_ros2_folder(folder: Path) -> Source:
    import yaml

    meta_path = folder / "metadata.yaml"
    storage = sorted([*folder.glob("*.db3"), *folder.glob("*.mcap")])
    if not meta_path.is_file():
        if not storage:
            bags = sorted(folder.glob("*.bag"))
            hint = (f"; it holds {len(bags)} ROS1 .bag file(s): pass them as the log instead"
                    if bags else "")
            raise SourceError("not a rosbag2 folder: no metadata.yaml and no .db3 or .mcap"
                              " storage files" + hint)
        src = _parts_source(folder, storage, {})
        src.warnings.insert(0, "no metadata.yaml: read the storage files directly")
        return src
    try:
        meta = yaml.safe_load(meta_path.read_text())
        info = meta["rosbag2_bagfile_information"]
    except (yaml.YAMLError, KeyError, TypeError, OSError, UnicodeDecodeError) as err:
        raise SourceError(f"metadata.yaml is not rosbag2 metadata ({_err_text(err)})") from None
    promised: dict[str, int] = {}
    meta_qos: dict[str, Any] = {}
    for t in info.get("topics_with_message_count") or []:
        try:
            promised[t["topic_metadata"]["name"]] = int(t.get("message_count", 0))
            meta_qos[t["topic_metadata"]["name"]] = t["topic_metadata"].get(
                "offered_qos_profiles", "")
        except (KeyError, TypeError, ValueError, AttributeError):
            continue
    files = [folder / p for p in (info.get("relative_file_paths") or [])]
    missing = [f for f in files if not f.is_file()]
    present = [f for f in files if f.is_file()]
    comp = (info.get("compression_format") or "").strip()
    if comp:
        raise SourceError(f"compressed rosbag2 ({comp!r} {info.get('compression_mode')}) is not"
                          " supported; decompress it with `ros2 bag convert` first")
    if not present:
        if storage:
            present = storage
        else:
            raise SourceError("metadata.yaml lists storage files that are not in the folder: "
                              + ", ".join(f.name for f in files))
    src = _parts_source(folder, present, promised)
    # rosbags' folder reader matches the storage's topics to metadata.yaml's including the QoS
    # text, and yields nothing for a topic whose texts differ although the messages are there
    # (../shared/data/README.md, rosbag2_talker_*). We read the storage directly; say so.
    differ = sorted({c.topic for c in src.conns
                     if c.topic in meta_qos and c.qos and meta_qos[c.topic]
                     and _qos_differs(c.qos, meta_qos[c.topic])})
    if differ:
        n = sum(promised.get(t, 0) for t in differ)
        src.warnings.append(
            f"metadata.yaml's QoS text differs from the storage's for {', '.join(differ)}"
            f" (a folder reader matching on it yields none of their {n} messages): read the"
            " storage directly")
    if missing:
        src.warnings.append(DataLoss("storage files listed in metadata.yaml are missing: "
                                     + ", ".join(f.name for f in missing)))
    return src


def _parts_source(folder: Path, files: list[Path], promised: dict[str, int]) -> Source:
    parts: list[Source] = []
    base = 0
    kind = "ros2-sqlite3"
    for f in files:
        if f.suffix == ".db3":
            p: Source = Db3Source(str(f), base)
        else:
            p = McapSource(str(f), base, fmt="ros2-mcap")
            kind = "ros2-mcap"
        base += len(p.conns) + 1
        parts.append(p)
    src = MultiSource(str(folder), kind, parts)
    have: dict[str, int] = {}
    for c in src.conns:
        have[c.topic] = have.get(c.topic, 0) + (c.count or 0)
    short = [(t, n, have.get(t, 0)) for t, n in promised.items() if have.get(t, 0) < n]
    if short:
        src.warnings.append(DataLoss(
            "metadata.yaml promises more messages than the storage holds: "
            + ", ".join(f"{t} {h}/{n}" for t, n, h in short)))
    return src


def _norm_qos(text: str) -> str:
    return " ".join(text.split())


def _qos_differs(storage_text: str, meta_value: Any) -> bool:
    """Whether metadata.yaml's QoS for a topic differs from the storage's. Older metadata
    (version <= 8) stores the QoS as YAML text, compared as text (whitespace-normalised: that is
    what a folder reader matching on it sees); newer metadata stores it as a structure, compared
    with the storage's text parsed, so that equal profiles written in two forms are not flagged."""
    if isinstance(meta_value, str):
        return _norm_qos(storage_text) != _norm_qos(meta_value)
    import yaml

    try:
        return yaml.safe_load(storage_text) != meta_value
    except yaml.YAMLError:
        return True


def open_source(path: Path) -> Source:
    """Open one path: an MCAP file, a ROS1 bag, a rosbag2 folder, a .db3 file or a PX4 ULog."""
    if path.is_dir():
        return _open_ros2_folder(path)
    if not path.exists():
        raise SourceError("no such file or folder")
    size = path.stat().st_size
    if size == 0:
        raise SourceError("empty file (0 bytes)")
    with path.open("rb") as fh:
        head = fh.read(16)
    if head.startswith(b"\x89MCAP"):
        return McapSource(str(path))
    if head.startswith(b"#ROSBAG"):
        return BagSource(str(path))
    if head.startswith(b"SQLite format 3"):
        return Db3Source(str(path))
    from quadlog.bagio.ulog import UlogSource, is_ulog

    if is_ulog(head):
        return UlogSource(str(path))
    ext = path.suffix.lower()
    kinds = {".mcap": "an MCAP file", ".bag": "a ROS1 bag", ".db3": "a sqlite3 database",
             ".ulg": "a PX4 ULog"}
    if ext in kinds:
        raise SourceError(f"not {kinds[ext]}: the file does not start with its magic bytes"
                          f" (starts with {head[:8]!r})")
    raise SourceError("unknown log format: expected an MCAP file, a ROS1 .bag, a rosbag2 folder,"
                      " a .db3 file or a PX4 ULog (.ulg)")
