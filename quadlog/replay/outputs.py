"""The replay's files: the trace sink (traces.parquet written while the loop runs) and,
after the loop, replay.mcap, report.html and summary.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog._heap import trim_heap
from quadlog._spill import Spill, allocator
from quadlog.errors import UsageError
from quadlog.replay.results import ReplayResult


def _make_sink(truth: Any, out: Path | None, n_grid: int, errors: list[str],
               spill: Spill | None = None) -> tuple[Any, dict[str, Path], Any]:
    """The trace sink of a replay: (sink, files it writes, the column store). The rows go to
    a MemoryTraces (file-backed arrays with ``spill``) and, with ``out``, to traces.parquet
    while the loop runs. A folder or file that cannot be created leaves the traces to be
    written after the loop (_write_outputs), with a warning."""
    from quadlog.replay import sink as S

    memory = S.MemoryTraces(n_grid, alloc=allocator(spill))
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            path = out / "traces.parquet"
            path.unlink(missing_ok=True)  # an older replay's file is not mistaken for this one's
            return S.TraceSink(truth, [S.ParquetTraces(path), memory]), {"traces": path}, memory
        except OSError as err:
            errors.append(f"cannot write to {out}: {err.strerror or err}; traces kept in memory")
    return S.TraceSink(truth, [memory]), {}, memory


#: rows handed to the overlay writer at a time
OVERLAY_BLOCK_ROWS = 4096


def _write_outputs(result: ReplayResult, out: Path, report: bool, overlay: bool,
                   traces: pd.DataFrame, extras: dict[str, Any] | None = None,
                   phases: Any = None) -> None:
    """What the loop did not write (traces.parquet when the traces stayed in memory), then
    replay.mcap, report.html and summary.json; failures become warnings. ``traces``: the
    sink's columns as a DataFrame (file-backed in ``quadlog replay``: what a block of rows or
    a report panel reads is resident, and released after it)."""
    result.out_dir = out
    warnings = result.summary.warnings
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        warnings.append(f"cannot create {out}: {err.strerror or err}")
    if phases is None:
        from quadlog.replay.progress import Phases

        phases = Phases(False)
    if "traces" not in result.files:
        p = out / "traces.parquet"
        try:
            with phases.phase("writing traces.parquet"):
                traces.to_parquet(p, engine="pyarrow", index=False)
            result.files["traces"] = p
        except Exception as err:  # noqa: BLE001
            warnings.append(f"traces.parquet not written: {type(err).__name__}: {err}")
    if overlay and len(traces):
        # after the loop, not during it: the loop shares the cores with the detection workers
        p = out / "replay.mcap"
        try:
            from quadlog.bagio.overlay import OverlayWriter

            log_ns = traces["log_ns"].to_numpy(dtype=np.int64) if "log_ns" in traces else None
            n_rows = len(traces)
            with OverlayWriter(p) as w, phases.phase("writing replay.mcap", n_rows):
                # a block of rows at a time (the overlay is the same for any blocks)
                for i in range(0, n_rows, OVERLAY_BLOCK_ROWS):
                    w.add(traces.iloc[i:i + OVERLAY_BLOCK_ROWS],
                          None if log_ns is None else log_ns[i:i + OVERLAY_BLOCK_ROWS])
                    trim_heap()
                    phases.update("writing replay.mcap", min(i + OVERLAY_BLOCK_ROWS, n_rows))
            result.files["overlay"] = p
        except Exception as err:  # noqa: BLE001
            warnings.append(f"replay.mcap not written: {type(err).__name__}: {err}")
    summary = result.summary.to_dict()
    if report:
        try:
            from quadlog.report import write_report

            with phases.phase("writing report.html"):
                result.files["report"] = Path(write_report(out, summary, traces,
                                                           extras=extras))
        except Exception as err:  # noqa: BLE001
            warnings.append(f"report.html not written: {type(err).__name__}: {err}")
            summary = result.summary.to_dict()
    p = out / "summary.json"
    try:
        p.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
        result.files["summary"] = p
    except OSError as err:
        raise UsageError(f"cannot write the summary: {err.strerror or err}", path=p) from None
