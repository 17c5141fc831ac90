"""PX4 ULog files (``.ulg``), read through pyulog (PX4's own ULog parser): the source.

A ULog holds uORB topics as fixed-layout records; pyulog parses the whole file into one numpy
array per field and topic instance. Here each (topic, multi-instance) is one connection; the
topic's name is the uORB name (``vehicle_attitude``), or ``name.N`` per instance for a topic
logged in several (``sensor_accel.1``), its type ``px4_ulog/<name>`` (encoding ``ulog``), its
count pyulog's ``len(data['timestamp'])``. Log time is the record's ``timestamp`` [us, PX4
boot clock] in ns; the log's span is its data's (:func:`data_span`). Frames are PX4's: NED
world, FRD body. Everything pyulog prints is captured and becomes a warning. The roles are
read from the arrays by quadlog.bagio.ulog_roles.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from quadlog.bagio.formats import Conn, Source, SourceError
from quadlog.errors import DataLoss

ULOG_MAGIC = b"ULog\x01\x12\x35"
TYPE_PREFIX = "px4_ulog/"


def is_ulog(head: bytes) -> bool:
    return head.startswith(ULOG_MAGIC)


def cut_short_bytes(path: str) -> int:
    """How many bytes at the end of a ULog file belong to a record the file cuts short (0: it
    ends on a record boundary). After the 16-byte file header every record, definitions and
    data alike, is a 3-byte header (uint16 size, little-endian; uint8 type) and ``size``
    bytes; a file cut while being written (power loss, a full card) ends inside one. pyulog
    stops there without a word, so the log just reads as a shorter flight."""
    with open(path, "rb") as fh:
        data = fh.read()
    n, pos = len(data), 16
    while pos + 3 <= n:
        end = pos + 3 + (data[pos] | (data[pos + 1] << 8))
        if end > n:
            break
        pos = end
    return max(0, n - pos)


#: a leading or trailing group of records separated from the rest by a gap longer than this
#: [ns], holding few records (below LONE_SHARE of the log's and at most LONE_MAX), is a stray
#: record (a mission item stamped at another boot time), not part of the log's span
LONE_GAP_NS = 5_000_000_000
LONE_SHARE = 0.01
LONE_MAX = 20


def data_span(stamps: dict[str, np.ndarray], header_us: int) -> tuple[int, int, list[str]] | None:
    """(first, last) [us] of a ULog's data and what was left out, from each topic's record
    stamps [us]: records stamped 0 are no time; the start is the file header's logging start
    (the logger also writes each topic's latest message at subscription, whose stamp may be
    long before it); a lone group of records far outside the rest (LONE_GAP_NS, LONE_SHARE,
    LONE_MAX) is left out with a note naming it. None when no record has a stamp."""
    parts = [(n, t[t > 0]) for n, t in stamps.items()]
    parts = [(n, t) for n, t in parts if t.size]
    if not parts:
        return None
    allt = np.sort(np.concatenate([t for _, t in parts]))
    lo_i, hi_i = 0, allt.size  # [lo_i, hi_i): the records kept
    budget = min(LONE_MAX, int(LONE_SHARE * allt.size))
    gaps = np.flatnonzero(np.diff(allt) > LONE_GAP_NS // 1000)
    for g in gaps[::-1]:  # trailing groups
        if allt.size - (g + 1) <= budget:
            hi_i = int(g) + 1
    for g in gaps:  # leading groups
        if g + 1 <= budget and g + 1 < hi_i:
            lo_i = int(g) + 1
    lo, hi = int(allt[lo_i]), int(allt[hi_i - 1])
    notes = []
    for name, t in parts:
        for out, where in ((t[t > hi], "after"), (t[t < lo], "before")):
            if not out.size:
                continue
            when = ", ".join(f"{x * 1e-6:.3f} s" for x in out[:3]) + (" ..." if out.size > 3
                                                                        else "")
            why = (f"{(out[0] - hi) * 1e-6:.0f} s after the rest of the log's data (a stray "
                   "stamp: another boot's clock, a stored item)" if where == "after" else
                   f"long before the rest of the log's data (from {lo * 1e-6:.3f} s; "
                   "published before logging started)")
            notes.append(f"{name}: {out.size} record(s) stamped at {when}, {why}: left out "
                         "of the log's span")
    if 0 < header_us <= hi:
        lo = max(lo, header_us)  # the logging start (the latched records before it are older)
    return lo, hi, notes


def _capture_pyulog(path: str) -> tuple[Any, list[str]]:
    """pyulog's ULog(path), with everything it prints (to stdout or stderr: "File corruption
    detected ...", "Found sync at ...") captured and returned as lines, so that quadlog's
    stdout carries only quadlog's output (``info -j`` stays JSON)."""
    import contextlib
    import io

    from pyulog import ULog

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        u = ULog(path)
    return u, [ln.strip() for ln in buf.getvalue().splitlines() if ln.strip()]


def pyulog_warnings(lines: list[str]) -> list[str]:
    """pyulog's printed lines as quadlog warnings (repeats counted, at most 5 kinds)."""
    counts: dict[str, int] = {}
    for ln in lines:
        counts[ln] = counts.get(ln, 0) + 1
    out = [f"pyulog: {ln}" + (f" ({n} times)" if n > 1 else "")
           for ln, n in list(counts.items())[:5]]
    if len(counts) > 5:
        out.append(f"pyulog: {len(counts) - 5} more kinds of message")
    return out


class UlogSource(Source):
    """A ULog file through pyulog (parsed whole at open: ULogs are small, tens of MB).

    Each (topic, multi-instance) is one connection. A topic logged in one instance keeps its
    uORB name (``vehicle_attitude``); one logged in several is one topic per instance,
    ``sensor_accel.0``, ``sensor_accel.1``, ... (kept apart in info, roles and stamp
    diagnostics: the instances are different sensors with their own clocks and rates); a
    profile or [topics] name without the suffix means instance 0 (profiles.match_topic)."""

    def __init__(self, path: str, gid_base: int = 0) -> None:
        from pyulog.exceptions import ULogException

        self.path, self.format, self.conns, self.warnings = path, "ulog", [], []
        self.notes: list[str] = []
        self.size_bytes = os.path.getsize(path)
        try:
            self.ulog, printed = _capture_pyulog(path)
        except ULogException as err:
            raise SourceError(f"not a valid ULog file ({err})") from None
        except (OSError, ValueError, IndexError, KeyError, TypeError, UnicodeDecodeError,
                MemoryError) as err:
            raise SourceError(f"not a valid ULog file ({type(err).__name__}: {err})") from None
        self.warnings.extend(pyulog_warnings(printed))
        self._data: dict[int, Any] = {}
        ds = sorted(self.ulog.data_list, key=lambda d: (d.name, d.multi_id))
        n_inst: dict[str, int] = {}
        for d in ds:
            n_inst[d.name] = n_inst.get(d.name, 0) + 1
        for i, d in enumerate(ds):
            n = int(len(d.data.get("timestamp", ())))
            gid = gid_base + i
            self._data[gid] = d
            fields = ";".join(f"{f.type_str} {f.field_name}" for f in d.field_data)
            topic = d.name if n_inst[d.name] == 1 else f"{d.name}.{d.multi_id}"
            self.conns.append(Conn(gid=gid, topic=topic, msgtype=TYPE_PREFIX + d.name,
                                   encoding="ulog", msgdef=fields, count=n, file=path))
        got = data_span({c.topic: self.timestamps_ns(c.gid) // 1000 for c in self.conns},
                        int(getattr(self.ulog, "start_timestamp", 0) or 0))
        self._span = None if got is None else (got[0] * 1000, got[1] * 1000)
        if got is not None:
            self.notes.extend(got[2])
        cut = cut_short_bytes(path)
        if cut:
            stop = (self._span[1] - self._span[0]) * 1e-9 if self._span else 0.0
            self.warnings.append(DataLoss(
                f"the file is cut short: it ends inside a record (the last {cut} bytes), as a "
                "log cut while being written does (power loss, a full card); its data stop at "
                f"t = {stop:.3f} s, the rest of the flight is not in it"))
        if getattr(self.ulog, "file_corruption", False):
            self.warnings.append(DataLoss("pyulog found corrupt data in the file and skipped "
                                          "it (the counts are what it could parse)"))
        dropouts = getattr(self.ulog, "dropouts", [])
        if dropouts:
            lost = sum(int(getattr(d, "duration", 0)) for d in dropouts)
            self.warnings.append(DataLoss(f"{len(dropouts)} logging dropouts ({lost} ms of data "
                                          "lost)"))

    # -------------------------------------------------------------------------------------

    def arrays(self, gid: int) -> dict[str, np.ndarray]:
        """The connection's fields as numpy arrays (pyulog's names: ``q[0]``, ``xyz[2]``)."""
        return self._data[gid].data

    def multi_id(self, gid: int) -> int:
        return int(self._data[gid].multi_id)

    def uorb_name(self, gid: int) -> str:
        return str(self._data[gid].name)

    def timestamps_ns(self, gid: int) -> np.ndarray:
        return np.asarray(self._data[gid].data["timestamp"], dtype=np.int64) * 1000

    def parameter(self, name: str) -> float | None:
        """A parameter's value at the start of the log (``initial_parameters``), or None."""
        v = getattr(self.ulog, "initial_parameters", {}).get(name)
        return None if v is None else float(v)

    def span(self) -> tuple[int, int] | None:
        """The data's span [ns] (:func:`data_span`): from the logging start to the last
        record, records stamped 0 and lone stray records left out (a mission item stamped
        at 1194 s had made a 6.5 s log span 1174 s)."""
        return self._span

    def iter_raw(self, gids: set[int]) -> Iterator[tuple[int, int, bytes | memoryview]]:
        """(gid, log_ns, b"") in time order: ULog records are read as arrays (see ``arrays``);
        the raw pass only serves counts and stamps."""
        parts = [(np.full(self.timestamps_ns(g).size, g, dtype=np.int64), self.timestamps_ns(g))
                 for g in sorted(gids) if g in self._data]
        if not parts:
            return
        g = np.concatenate([p[0] for p in parts])
        t = np.concatenate([p[1] for p in parts])
        order = np.argsort(t, kind="stable")
        for gi, ti in zip(g[order].tolist(), t[order].tolist(), strict=True):
            yield gi, ti, b""

    def close(self) -> None:
        self._data = {}
