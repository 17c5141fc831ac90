"""The container formats' writers behind :class:`quadlog.bagio.writer.LogWriter`: one backend per
format (MCAP, ROS1 bag, rosbag2 folder with MCAP storage). They receive serialised payloads in
write order (quadlog.bagio.writer owns the order, the frames and the serialisation)."""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from quadlog import __version__
from quadlog.bagio.msgdefs import MsgFactory


class _Backend:
    ros_version = 2

    def add_connection(self, topic: str, msgtype: str, factory: MsgFactory) -> Any:
        raise NotImplementedError

    def write(self, conn: Any, log_ns: int, data: bytes, seq: int) -> None:
        raise NotImplementedError

    def write_many(self, msgs: Sequence[tuple[Any, int, bytes, int]]) -> None:
        """``write(*m)`` for each ``m`` of ``msgs`` (conn, log_ns, data, seq), in order."""
        for m in msgs:
            self.write(*m)

    def write_block(self, conns: Sequence[Any], log_ns: np.ndarray, seqs: np.ndarray,
                    datas: Sequence[bytes]) -> None:
        """:meth:`write_many` of the messages given as columns (log times and sequence
        numbers as int64 arrays)."""
        self.write_many(list(zip(conns, log_ns.tolist(), datas, seqs.tolist(), strict=True)))

    def close(self) -> None:
        raise NotImplementedError


class _McapBackend(_Backend):
    def __init__(self, path: Path, compression: str, chunk_size: int) -> None:
        from mcap.writer import CompressionType, Writer

        self._fh = path.open("xb")
        self._w = Writer(self._fh, chunk_size=chunk_size,
                         compression={"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                                      "none": CompressionType.NONE}[compression])
        self._w.start(profile="ros2", library=f"quadlog {__version__}")
        self._schemas: dict[str, int] = {}

    def add_connection(self, topic: str, msgtype: str, factory: MsgFactory) -> int:
        if msgtype not in self._schemas:
            text, _ = factory.ts.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self._w.register_schema(
                name=msgtype, encoding="ros2msg", data=text.encode())
        return self._w.register_channel(topic=topic, message_encoding="cdr",
                                        schema_id=self._schemas[msgtype])

    def write(self, conn: int, log_ns: int, data: bytes, seq: int) -> None:
        # publish_time = log_time: the simulator has no separate publish clock
        self._w.add_message(channel_id=conn, log_time=log_ns, data=data, publish_time=log_ns,
                            sequence=seq)

    def write_many(self, msgs: Sequence[tuple[Any, int, bytes, int]]) -> None:
        """What ``write`` does message by message, with the same bytes, at ~1/5 of the cost:
        Writer.add_message -> ChunkBuilder.add_message -> Message.write, inlined (statistics,
        the chunk's times and message index, one packed record header, the chunk-size check).
        It reaches into the mcap Writer's private state, so it checks for it and falls back
        to ``write`` when it is not there (another mcap version); a test compares the files
        byte for byte."""
        w = self._w
        st = getattr(w, "_Writer__statistics", None)
        cb = getattr(w, "_Writer__chunk_builder", None)
        fin = getattr(w, "_Writer__maybe_finalize_chunk", None)
        if (st is None or fin is None or cb is None
                or not all(hasattr(cb, a) for a in _CHUNK_BUILDER_ATTRS)
                or not hasattr(cb.record_writer, "_buffer")):
            super().write_many(msgs)
            return
        from mcap.records import MessageIndex

        pack = _MCAP_MESSAGE_HEAD.pack
        counts = st.channel_message_counts
        for conn, lt, data, seq in msgs:
            # the file's Statistics, then the chunk's times: the same update on two mcap
            # objects, written out twice on purpose (a helper call per message costs ~10 %)
            if st.message_count == 0:
                st.message_start_time = lt
            elif lt < st.message_start_time:
                st.message_start_time = lt
            if lt > st.message_end_time:
                st.message_end_time = lt
            counts[conn] += 1
            st.message_count += 1
            if cb.num_messages == 0:
                cb.message_start_time = lt
            elif lt < cb.message_start_time:
                cb.message_start_time = lt
            if lt > cb.message_end_time:
                cb.message_end_time = lt
            idx = cb.message_indices.get(conn)
            if not idx:
                idx = cb.message_indices[conn] = MessageIndex(channel_id=conn, records=[])
            buf = cb.record_writer._buffer  # a new one after each chunk: fetched per message
            idx.records.append((lt, buf.tell()))
            cb.num_messages += 1
            # opcode MESSAGE, record length, channel, sequence, log time, publish time = log
            buf.write(pack(0x05, 22 + len(data), conn, seq, lt, lt))
            buf.write(data)
            fin()

    def write_block(self, conns: Sequence[Any], log_ns: np.ndarray, seqs: np.ndarray,
                    datas: Sequence[bytes]) -> None:
        """What :meth:`write_many` does, the records of a chunk built at once with numpy: the
        messages up to the one after which the chunk is over its size (the check the mcap
        Writer makes after each message) are laid out as one buffer (record heads from a
        packed structured array, the payloads between them), their message index entries,
        the chunk's and the file's times and counts updated together; same bytes (tests
        compare the files with the per-message path)."""
        w = self._w
        st = getattr(w, "_Writer__statistics", None)
        fin = getattr(w, "_Writer__maybe_finalize_chunk", None)
        limit = getattr(w, "_Writer__chunk_size", None)
        cb = getattr(w, "_Writer__chunk_builder", None)
        if (st is None or fin is None or cb is None or limit is None
                or not all(hasattr(cb, a) for a in _CHUNK_BUILDER_ATTRS)
                or not hasattr(cb.record_writer, "_buffer")):
            super().write_block(conns, log_ns, seqs, datas)
            return
        from mcap.records import MessageIndex

        n = len(datas)
        ch = np.asarray(conns, dtype=np.int64)
        lt = np.asarray(log_ns, dtype=np.int64)
        sizes = np.fromiter((len(d) for d in datas), dtype=np.int64, count=n) + _HEAD.itemsize
        pos = 0
        while pos < n:
            cb = getattr(w, "_Writer__chunk_builder")  # noqa: B009  (a new one after each chunk)
            buf = cb.record_writer._buffer
            start = buf.tell()
            ends = start + np.cumsum(sizes[pos:])
            over = np.flatnonzero(ends > limit)
            end = pos + (int(over[0]) + 1 if over.size else n - pos)
            k = end - pos
            offs = np.concatenate([[start], ends[:k - 1]])  # each record's offset in the chunk
            head = np.zeros(k, dtype=_HEAD)
            head["op"] = 0x05
            head["len"] = sizes[pos:end] - 9
            head["ch"], head["seq"] = ch[pos:end], seqs[pos:end]
            head["lt"] = head["pt"] = lt[pos:end]
            out = np.empty(int(ends[k - 1] - start), dtype=np.uint8)
            at = (offs - start)[:, None] + np.arange(_HEAD.itemsize)
            out[at] = head.view(np.uint8).reshape(k, _HEAD.itemsize)
            body = np.ones(out.shape[0], dtype=bool)
            body[at] = False
            out[body] = np.frombuffer(b"".join(datas[pos:end]), dtype=np.uint8)
            buf.write(out.data)
            seg_lt = lt[pos:end]
            lo, hi = int(seg_lt.min()), int(seg_lt.max())
            uniq, first = np.unique(ch[pos:end], return_index=True)
            for c in uniq[np.argsort(first)].tolist():  # as first seen (the index's order)
                m = ch[pos:end] == c
                idx = cb.message_indices.get(c)
                if not idx:
                    idx = cb.message_indices[c] = _message_index(MessageIndex)(channel_id=c,
                                                                                records=[])
                idx.records.extend(zip(seg_lt[m].tolist(), offs[m].tolist(), strict=True))
                st.channel_message_counts[c] += int(m.sum())
            st.message_start_time = lo if st.message_count == 0 else min(
                st.message_start_time, lo)
            st.message_end_time = max(st.message_end_time, hi)
            st.message_count += k
            cb.message_start_time = lo if cb.num_messages == 0 else min(
                cb.message_start_time, lo)
            cb.message_end_time = max(cb.message_end_time, hi)
            cb.num_messages += k
            fin()
            pos = end

    def close(self) -> None:
        try:
            self._w.finish()
        finally:
            self._fh.close()


#: a Message record's head: opcode, length, channel_id, sequence, log_time, publish_time
_MCAP_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_FAST_INDEX: list[Any] = []


def _message_index(base: Any) -> Any:
    """mcap's MessageIndex whose write packs its (log time, offset) pairs at once (the same
    bytes as its per-pair write8 calls, which took most of a chunk's finishing time)."""
    if not _FAST_INDEX:
        class FastMessageIndex(base):
            def write(self, stream: Any) -> None:
                stream.start_record(0x07)  # Opcode.MESSAGE_INDEX
                stream.write2(self.channel_id)
                stream.write4(len(self.records) * 16)
                stream.write(np.array(self.records, dtype="<u8").reshape(-1).tobytes())
                stream.finish_record()
        _FAST_INDEX.append(FastMessageIndex)
    return _FAST_INDEX[0]


#: the same head as a packed numpy record (31 bytes)
_HEAD = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"),
                  ("pt", "<u8")])
_CHUNK_BUILDER_ATTRS = ("num_messages", "message_start_time", "message_end_time",
                        "message_indices", "record_writer")


class _Ros1Backend(_Backend):
    ros_version = 1

    def __init__(self, path: Path, compression: str, chunk_size: int) -> None:
        from rosbags.rosbag1 import Writer

        self._w = Writer(path)
        if compression != "none":
            self._w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
        self._w.chunk_threshold = int(chunk_size)
        self._w.open()

    def add_connection(self, topic: str, msgtype: str, factory: MsgFactory) -> Any:
        return self._w.add_connection(topic, msgtype, typestore=factory.ts,
                                      callerid="/quadlog_sim")

    def write(self, conn: Any, log_ns: int, data: bytes, seq: int) -> None:
        self._w.write(conn, log_ns, data)

    def close(self) -> None:
        self._w.close()


class _CrcMcapStorage:
    """rosbag2's MCAP storage (rosbags' storage-writer protocol) through the mcap library's
    Writer, so that the chunks and the summary carry CRCs like every MCAP quadlog writes
    (rosbags' own McapWriter hard-codes a zero chunk CRC: a changed byte went undetected and
    flipped a verdict). Same records otherwise: the ros2 profile, one schema per type, channels
    with their offered_qos_profiles, and the "rosbag2" metadata record with the serialized
    metadata; zstd chunks for CompressionMode.STORAGE."""

    def __init__(self, path: Path, compression: Any) -> None:
        from mcap.writer import CompressionType, Writer
        from rosbags.rosbag2.enums import CompressionMode

        self.path = path / f"{path.name}.mcap"
        self.bio = self.path.open("xb")
        zstd = compression == CompressionMode.STORAGE
        self._w = Writer(self.bio, chunk_size=1 << 20,
                         compression=CompressionType.ZSTD if zstd else CompressionType.NONE)
        self._w.start(profile="ros2", library=f"quadlog {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, int] = {}

    def add_msgtype(self, connection: Any) -> None:
        from rosbags.interfaces import MessageDefinitionFormat

        d = connection.msgdef
        enc = "ros2msg" if d.format == MessageDefinitionFormat.MSG else "ros2idl"
        data = d.data.encode() if isinstance(d.data, str) else bytes(d.data)
        self._schemas[connection.msgtype] = self._w.register_schema(
            name=connection.msgtype, encoding=enc, data=data)

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        self._channels[connection.id] = self._w.register_channel(
            topic=connection.topic, message_encoding=connection.ext.serialization_format,
            schema_id=self._schemas[connection.msgtype],
            metadata={"offered_qos_profiles": offered_qos_profiles})

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        self._w.add_message(channel_id=self._channels[connection.id], log_time=timestamp,
                            publish_time=timestamp, data=bytes(data))

    def close(self, version: int, metadata: str) -> None:
        try:
            self._w.add_metadata("rosbag2", {"serialized_metadata": metadata})
            self._w.finish()
        finally:
            self.bio.close()

    def abort(self) -> None:
        self.bio.close()


class _Ros2Backend(_Backend):
    def __init__(self, path: Path, compression: str, chunk_size: int) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        class CrcWriter(Writer):  # rosbag2 folders with the mcap library's storage writer
            STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS,
                               StoragePlugin.MCAP: _CrcMcapStorage}

        self._w = CrcWriter(path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._w.set_custom_data("quadlog_version", __version__)
        self._w.open()

    def add_connection(self, topic: str, msgtype: str, factory: MsgFactory) -> Any:
        # No offered QoS is recorded (an empty list, valid in metadata v9; `ros2 bag play` then
        # uses its defaults). Recording one makes quadlog's folder reader (bagio/formats.py)
        # compare metadata.yaml's structured v9 QoS list with the storage's YAML text and warn
        # that they differ although they agree, so it stays off until that check parses both.
        return self._w.add_connection(topic, msgtype, typestore=factory.ts)

    def write(self, conn: Any, log_ns: int, data: bytes, seq: int) -> None:
        self._w.write(conn, log_ns, data)

    def close(self) -> None:
        self._w.close()


_BACKENDS: dict[str, Callable[[Path, str, int], _Backend]] = {
    "mcap": _McapBackend, "bag": _Ros1Backend, "ros2": _Ros2Backend}
