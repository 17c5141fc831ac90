"""Where the replay's trace rows go while the loop runs (so that memory stays flat in log length).

The loop hands its rows over in packed chunks (:meth:`TraceSink.add`). The sink gathers them
into segments of about SEGMENT_ROWS rows, adds the truth columns (quadlog.replay.truth) to each
segment, and passes the finished segment to its writers:

- :class:`MemoryTraces` keeps every column in one preallocated array (the library's
  ``replay(out_dir=None)``, which returns the traces as a DataFrame);
- :class:`ParquetTraces` writes the segment as a row group of traces.parquet.

``quadlog replay`` uses both: the rows of a segment are written to traces.parquet, and kept in
a MemoryTraces whose arrays are file-backed (quadlog._spill), from which the summary, the
overlay and the report read them; memory holds one segment and the pages in use, whatever the
log's length.

Truth columns that need context (the centred window of the eta_f reconstruction) are computed
with ``halo_s`` of rows on either side: a segment's last rows wait for the next segment, and the
rows before it are kept as context, so the values do not depend on where segments end beyond
round-off (the window's sums are taken over a different span).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog._heap import trim_heap

#: rows per segment (one parquet row group): ~0.8 kB per row, so ~6.5 MB held at most
SEGMENT_ROWS = 4096


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _take(cols: dict[str, np.ndarray], sl: slice) -> dict[str, np.ndarray]:
    return {k: v[sl] for k, v in cols.items()}


class TraceSink:
    """Rows in, segments with truth columns out to ``writers`` (each with ``write(cols)`` and
    ``close()``). ``truth`` is a :class:`~quadlog.replay.truth.Truth` or None (no truth
    columns)."""

    def __init__(self, truth: Any, writers: list[Any], segment_rows: int | None = None) -> None:
        self.truth = truth
        self.writers = writers
        self.segment_rows = int(segment_rows or SEGMENT_ROWS)
        self.halo_s = float(truth.halo_s) if truth is not None else 0.0
        self._pending: list[dict[str, np.ndarray]] = []
        self._n_pending = 0
        self._context: dict[str, np.ndarray] | None = None  # rows already written, as context
        self.n_rows = 0
        self._dtypes: dict[str, np.dtype] | None = None
        self.errors: list[str] = []
        #: files that could not be written (their writer was dropped)
        self.write_errors: list[str] = []
        #: the log's start [ns]: each row gets ``t_log_s`` = (log_ns - it) s, the clock of
        #: the flight phases and the analysis window (None: no such column)
        self.log_start_ns: int | None = None
        #: ``stamp_ns -> {column: array}``: columns a segment gets from elsewhere (the state
        #: source's Kalman health, quadlog.replay.sources.OnboardSource.health_columns)
        self.side_columns: Any = None

    def add(self, cols: dict[str, np.ndarray]) -> None:
        """Consecutive rows ({column: array}); the first call fixes the columns and dtypes."""
        if self._dtypes is None:
            self._dtypes = {k: np.asarray(v).dtype for k, v in cols.items()}
        else:  # later chunks keep the first chunk's dtypes (a float column stays float)
            cols = {k: np.asarray(cols[k], dtype=dt) for k, dt in self._dtypes.items()}
        n = len(next(iter(cols.values())))
        if not n:
            return
        self._pending.append(cols)
        self._n_pending += n
        if self._n_pending >= self.segment_rows:
            self._flush(final=False)

    def _flush(self, final: bool) -> None:
        if not self._pending:
            return
        pend = _concat(self._pending)
        self._pending, self._n_pending = [], 0
        ctx = self._context
        n_ctx = 0 if ctx is None else len(ctx["t_s"])
        seg = pend if ctx is None or not n_ctx else _concat([ctx, pend])
        t = np.asarray(seg["t_s"], dtype=float)
        n = len(t)
        if final or self.halo_s <= 0:
            cut = n
        else:  # rows closer than halo_s to the newest row wait for the next segment
            cut = max(int(np.searchsorted(t, t[-1] - self.halo_s, side="left")), n_ctx)
        if cut > n_ctx:
            extra = self._truth_columns(seg)
            out = _take(seg, slice(n_ctx, cut))
            out.update(_take(extra, slice(n_ctx, cut)))
            if self.side_columns is not None and "stamp_ns" in out:
                out.update(self.side_columns(out["stamp_ns"]))
            if self.log_start_ns is not None and "log_ns" in out:
                out["t_log_s"] = (np.asarray(out["log_ns"], dtype=np.int64)
                                  - self.log_start_ns) * 1e-9
            for w in list(self.writers):
                self._write(w, out)
            self.n_rows += cut - n_ctx
            del out, extra
            trim_heap()
        if cut < n:  # keep the unwritten rows, and halo_s of written ones before them
            lo = int(np.searchsorted(t, t[cut] - self.halo_s, side="left"))
            lo = min(lo, cut)
            self._context = _take(seg, slice(lo, cut)) if lo < cut else None
            self._pending = [_take(seg, slice(cut, n))]
            self._n_pending = n - cut
        else:
            self._context = None

    def _write(self, w: Any, cols: dict[str, np.ndarray]) -> None:
        """One writer's segment. A file writer that cannot write (a full disk, a file size
        limit) is dropped with its error (``write_errors``, naming the file and the free
        space): the loop goes on, and the rows stay in the other writers (memory)."""
        if not getattr(w, "is_file", False):
            w.write(cols)
            return
        try:
            w.write(cols)
        except OSError as err:
            from quadlog.replay.outputs import write_error_text

            self.write_errors.append(write_error_text(w.path, err))
            self.writers.remove(w)
            w.abort()

    def _truth_columns(self, seg: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.truth is None:
            return {}
        if not self.errors:
            try:
                return self.truth.columns(seg)
            except Exception as err:  # noqa: BLE001 - a figure's input, not the replay's
                self.errors.append(f"truth columns could not be computed: "
                                   f"{type(err).__name__}: {err}")
        from quadlog.replay.truth import nan_columns

        return nan_columns(len(seg["t_s"]))

    def close(self) -> None:
        """Write what is left and close the writers (all of them, even if one fails)."""
        try:
            self._flush(final=True)
        finally:
            err: BaseException | None = None
            for w in list(self.writers):
                try:
                    w.close()
                except OSError as e:
                    if not getattr(w, "is_file", False):
                        err = err or e
                        continue
                    from quadlog.replay.outputs import write_error_text

                    self.write_errors.append(write_error_text(w.path, e))
                    self.writers.remove(w)
                    w.abort()
                except Exception as e:  # noqa: BLE001 - the first error is re-raised below
                    err = err or e
            if err is not None:
                raise err


class MemoryTraces:
    """All rows, one preallocated array per column (capacity ``capacity`` rows: pages never
    written are never touched), for :meth:`frame`. ``alloc(shape, dtype)`` makes the arrays:
    ``np.empty`` (the library's in-memory replay), or a file-backed Spill's (``quadlog
    replay``: the summary and the report read the columns from there, and only the pages
    they touch are resident, quadlog._spill)."""

    def __init__(self, capacity: int, alloc: Any = np.empty) -> None:
        self.capacity = max(int(capacity), 1)
        self.alloc = alloc
        self._cols: dict[str, np.ndarray] = {}
        self.n = 0

    def write(self, cols: dict[str, np.ndarray]) -> None:
        m = len(next(iter(cols.values())))
        if not self._cols:
            self._cols = {k: self.alloc(max(self.capacity, m), dtype=np.asarray(v).dtype)
                          for k, v in cols.items()}
        if self.n + m > len(next(iter(self._cols.values()))):  # more rows than announced
            size = max(2 * self.n, self.n + m)
            for k, a in self._cols.items():
                b = self.alloc(size, dtype=a.dtype)
                b[:self.n] = a[:self.n]
                self._cols[k] = b
        for k, a in self._cols.items():
            a[self.n:self.n + m] = cols[k]
        self.n += m

    def close(self) -> None:
        pass

    def frame(self) -> pd.DataFrame:
        """The rows as a DataFrame (no column copied)."""
        return pd.DataFrame({k: a[:self.n] for k, a in self._cols.items()}, copy=False)


class ParquetTraces:
    """traces.parquet, one row group per segment (pyarrow's schema of the first segment).

    Written under a temporary name in the folder and renamed into place by :meth:`close`: a
    replay killed in the loop never leaves a traces.parquet that cannot be read."""

    is_file = True

    def __init__(self, path: Path) -> None:
        from quadlog.replay.outputs import tmp_name

        self.path = Path(path)
        self.tmp = tmp_name(self.path)
        self._w: Any = None

    def write(self, cols: dict[str, np.ndarray]) -> None:
        from quadlog._parquet import table_of, writer

        # one thread (table_of): pyarrow's worker threads allocate from their own malloc
        # arenas, which the process keeps (its memory grew row group by row group)
        table = table_of(pd.DataFrame(cols, copy=False))
        if self._w is None:
            from quadlog.geometry.so3 import PAPER_FRAMES

            self._w = writer(self.tmp, table.schema, {"quadlog.frames": PAPER_FRAMES})
        self._w.write_table(table)

    def close(self) -> None:
        """Finish the file and rename it into place (nothing written: no file)."""
        from quadlog.replay.outputs import publish

        if self._w is not None:
            w, self._w = self._w, None
            try:
                w.close()
                publish(self.tmp, self.path)
            except BaseException:
                self.abort()
                raise

    def abort(self) -> None:
        """Give up: close what is open and remove the temporary file."""
        from quadlog.replay.outputs import discard

        w, self._w = self._w, None
        if w is not None:
            try:
                w.close()
            except Exception:  # noqa: BLE001 - the file is discarded anyway
                pass
        discard(self.tmp)
