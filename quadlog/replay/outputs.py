"""The replay's files: the trace sink (traces.parquet written while the loop runs) and,
after the loop, replay.mcap, report.html and summary.json."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from quadlog._heap import trim_heap
from quadlog._parquet import write_frame
from quadlog._spill import Spill, allocator
from quadlog.errors import UsageError
from quadlog.geometry.so3 import PAPER_FRAMES
from quadlog.replay.results import ReplayResult


def _make_sink(truth: Any, out: Path | None, n_grid: int, errors: list[str],
               spill: Spill | None = None, write_errors: list[str] | None = None
               ) -> tuple[Any, dict[str, Path], Any]:
    """The trace sink of a replay: (sink, files it writes, the column store). The rows go to
    a MemoryTraces (file-backed arrays with ``spill``) and, with ``out``, to traces.parquet
    while the loop runs. A folder or file that cannot be created leaves the traces to be
    written after the loop (_write_outputs), with a warning."""
    from quadlog.replay import sink as S

    write_errors = write_errors if write_errors is not None else []
    memory = S.MemoryTraces(n_grid, alloc=allocator(spill))
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            path = out / "traces.parquet"
            path.unlink(missing_ok=True)  # an older replay's file is not mistaken for this one's
            return S.TraceSink(truth, [S.ParquetTraces(path), memory]), {"traces": path}, memory
        except OSError as err:
            errors.append(f"cannot write to {out}: {err.strerror or err}; traces kept in memory")
            write_errors.append(write_error_text(out, err))
    return S.TraceSink(truth, [memory]), {}, memory


# ---------------------------------------------------------------------------------------------
# what quadlog promises about a results folder (README "What quadlog promises"):
# - every file is written under a temporary name in the folder and renamed into place, so a
#   file that has its name is complete, and a planted symlink is replaced, never followed;
# - summary.json is written last, as the completion marker, listing this run's files with
#   their sizes and sha256 (``outputs``): a folder without it is incomplete (quadlog check);
# - at the start, the outputs of a previous run are removed, summary.json first.

#: the files a replay writes (summary.json first: it is removed first and written last)
OUTPUT_NAMES = ("summary.json", "traces.parquet", "replay.mcap", "report.html")
#: what a killed run leaves behind: temporary names of the files above, the report's, and
#: the spill's (quadlog._spill)
STALE_PATTERNS = (".summary.json.*.tmp", ".traces.parquet.*.tmp", ".replay.mcap.*.tmp",
                  ".report-*.html", ".quadlog-spill-*")


def tmp_name(final: Path) -> Path:
    """The temporary name of ``final`` while it is written (same folder: the rename is atomic)."""
    return final.with_name(f".{final.name}.{os.getpid()}.tmp")


def publish(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` into place (replacing a symlink at ``final``, never following it)."""
    os.replace(tmp, final)


def discard(tmp: Path) -> None:
    with contextlib.suppress(OSError):
        tmp.unlink()


def write_atomic(final: Path, data: bytes) -> None:
    """``data`` to ``final`` through a temporary name; the temporary file is opened with
    O_EXCL | O_NOFOLLOW (a link planted at the temporary name is not followed either)."""
    tmp = tmp_name(final)
    discard(tmp)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0),
                 0o644)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        publish(tmp, final)
    except BaseException:
        discard(tmp)
        raise


def free_space(path: Path) -> str:
    """Free space where ``path`` is, e.g. "12.0 kB free" (or "free space unknown")."""
    d = path if path.is_dir() else path.parent
    try:
        free = shutil.disk_usage(d).free
    except OSError:
        return "free space unknown"
    text = _size(free) + " free"
    try:
        import resource

        lim = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if lim != resource.RLIM_INFINITY:
            text += f", file size limit {_size(lim)}"
    except (ImportError, OSError, ValueError):  # pragma: no cover - not POSIX
        pass
    return text


def _size(n: int) -> str:
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} bytes"


def write_error_text(path: Path, err: BaseException) -> str:
    """One line naming the file that could not be written, why, and the free space there."""
    why = getattr(err, "strerror", None) or f"{type(err).__name__}: {err}"
    return f"cannot write {path}: {why} ({free_space(path)})"


def os_cause(err: BaseException) -> OSError | None:
    """The OSError behind a failed write: the error itself, or the one that a writer wrapped
    (its cause or context), else None (a bug or bad data, not the disk)."""
    if isinstance(err, OSError):
        return err
    cause = err.__cause__ or err.__context__
    return cause if isinstance(cause, OSError) else None


def write_through_tmp(final: Path, write: Callable[[Path], Any],
                      failed: Callable[[Path, OSError], None],
                      warn: Callable[[str], None]) -> bool:
    """``write(tmp)`` to the temporary name of ``final`` (:func:`tmp_name`), then rename it
    into place: True when ``final`` was published. On failure the temporary file is removed
    and, for a write the disk refused (:func:`os_cause`), ``failed(final, oserror)`` is
    called (the run's write error: exit 2), for anything else ``warn("NAME not written:
    ...")``."""
    tmp = tmp_name(final)
    discard(tmp)
    try:
        write(tmp)
        publish(tmp, final)
        return True
    except Exception as err:  # noqa: BLE001 - one file lost, not the results
        discard(tmp)
        oserr = os_cause(err)
        if oserr is not None:
            failed(final, oserr)
        else:
            warn(f"{final.name} not written: {type(err).__name__}: {err}")
        return False


def clear_previous(out: Path, names: Sequence[str] = OUTPUT_NAMES,
                   patterns: Sequence[str] = STALE_PATTERNS) -> None:
    """Remove what a previous run left in ``out``: its summary.json first (so that the folder
    is never taken for complete meanwhile), its other outputs (also those this run will not
    write: ``--no-report`` over an old folder kept the old report.html), and the temporary
    files of a killed run. Links are removed, not followed. ``names``, ``patterns``: another
    kind of run's files, its completion marker first, and glob patterns (a what-if's)."""
    if not out.is_dir():
        return
    for name in names:
        p = out / name
        if p.is_symlink() or p.is_file():
            p.unlink()
    for pat in patterns:
        for p in out.glob(pat):
            if p.is_symlink() or p.is_file():
                discard(p)


def file_record(path: Path) -> dict[str, Any]:
    """{"size_bytes", "sha256"} of a written output (summary.json's ``outputs``)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
    return {"size_bytes": path.stat().st_size, "sha256": h.hexdigest()}


#: rows handed to the overlay writer at a time
OVERLAY_BLOCK_ROWS = 4096


def _write_outputs(result: ReplayResult, out: Path, report: bool, overlay: bool,
                   traces: pd.DataFrame, traces_errors: list[str] | None = None,
                   extras: dict[str, Any] | None = None, phases: Any = None) -> None:
    """What the loop did not write (traces.parquet when the traces stayed in memory), then
    replay.mcap, report.html and, last, summary.json (the completion marker, listing the files
    of this run and their hashes). Each is written under a temporary name and renamed. A file
    that cannot be written is a warning and a write error (``result.write_error``: the CLI
    exits 2, naming it and the free space); the summary is still written if it fits.
    ``traces``: the sink's columns as a DataFrame (file-backed in ``quadlog replay``: what a
    block of rows or a report panel reads is resident, and released after it)."""
    result.out_dir = out
    warnings = result.summary.warnings
    errors: list[str] = []

    #: outputs asked for but not written for another reason than the disk (a fault of the
    #: writer): a warning each, and the folder is not complete
    lost: list[str] = []

    def failed(path: Path, err: BaseException, what: str) -> None:
        line = write_error_text(path, err)
        errors.append(line)
        warnings.append(f"{what} not written: {line}")

    def lost_warn(name: str) -> Callable[[str], None]:
        def warn(line: str) -> None:
            lost.append(name)
            warnings.append(line)
        return warn

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        failed(out, err, "the output folder")
    if phases is None:
        from quadlog.replay.progress import Phases

        phases = Phases(False)
    if "traces" not in result.files and len(traces):
        p = out / "traces.parquet"

        def write_traces(tmp: Path) -> None:
            with phases.phase("writing traces.parquet"):
                write_frame(traces, tmp, {"quadlog.frames": PAPER_FRAMES})

        if write_through_tmp(p, write_traces, lambda q, e: failed(q, e, q.name),
                             lost_warn("traces.parquet")):
            result.files["traces"] = p
        if traces_errors and "traces" not in result.files:
            # while the loop ran: the first error is the one that names the cause
            errors[-1:] = [traces_errors[0]]
        elif traces_errors:
            warnings.append(f"traces.parquet written after the loop ({traces_errors[0]} "
                            "while it ran)")
    if overlay and len(traces):
        # after the loop, not during it: the loop shares the cores with the detection workers
        p = out / "replay.mcap"

        def write_overlay(tmp: Path) -> None:
            from quadlog.bagio.overlay import OverlayWriter
            from quadlog.bagio.overlay_meta import replay_metadata

            log_ns = traces["log_ns"].to_numpy(dtype=np.int64) if "log_ns" in traces else None
            n_rows = len(traces)
            meta = replay_metadata(result.summary)
            with OverlayWriter(tmp, metadata=meta) as w, \
                    phases.phase("writing replay.mcap", n_rows):
                # a block of rows at a time (the overlay is the same for any blocks)
                for i in range(0, n_rows, OVERLAY_BLOCK_ROWS):
                    w.add(traces.iloc[i:i + OVERLAY_BLOCK_ROWS],
                          None if log_ns is None else log_ns[i:i + OVERLAY_BLOCK_ROWS])
                    trim_heap()
                    phases.update("writing replay.mcap", min(i + OVERLAY_BLOCK_ROWS, n_rows))

        if write_through_tmp(p, write_overlay, lambda q, e: failed(q, e, q.name),
                             lost_warn("replay.mcap")):
            result.files["overlay"] = p
    if report:
        try:
            from quadlog.report import write_report

            with phases.phase("writing report.html"):
                result.files["report"] = Path(write_report(out, result.summary.to_dict(), traces,
                                                           extras=extras))
        except Exception as err:  # noqa: BLE001
            oserr = os_cause(err)
            if oserr is not None or "cannot write" in str(err):
                failed(out / "report.html", oserr or err, "report.html")
            else:
                lost_warn("report.html")(f"report.html not written: {type(err).__name__}: "
                                         f"{err}")
        for q in out.glob(".report-*.html"):  # what a failed report write left
            discard(q)
    if errors:
        result.write_error = errors[0] + (f" (and {len(errors) - 1} more)"
                                          if len(errors) > 1 else "")
    summary = result.summary.to_dict()
    names = {"traces": "traces.parquet", "overlay": "replay.mcap", "report": "report.html"}
    files: dict[str, Any] = {}
    for key in ("traces", "overlay", "report"):
        f = result.files.get(key)
        if f is not None and Path(f).is_file():
            files[names[key]] = file_record(Path(f))
    summary["outputs"] = {"complete": not errors and not lost and not result.stopped,
                          "files": files}
    if lost:
        summary["outputs"]["not_written"] = lost
    p = out / "summary.json"
    try:
        write_atomic(p, (json.dumps(summary, indent=2, allow_nan=False) + "\n").encode())
        result.files["summary"] = p
    except OSError as err:
        why = getattr(err, "strerror", None) or f"{type(err).__name__}: {err}"
        line = f"cannot write the summary {p}: {why} ({free_space(p)})"
        raise UsageError(line
                         + (f"; also: {result.write_error}" if result.write_error else "")
                         ) from None


def verify_manifest(d: Path, marker: str, present: list[str], what: str, *,
                    hashes: bool = True) -> tuple[dict[str, Any] | None, list[str]]:
    """Read the completion marker ``marker`` of folder ``d`` (summary.json of a replay,
    whatif.json of a what-if: written last, its ``outputs.files`` listing the run's other
    files with their size and sha256) and check the files against it: (its document, []) when
    every listed file is there as listed and no other output (``present``: relative names of
    the outputs found) lies beside them, else (the document or None, the reasons). ``what``
    names the run in the messages ("run", "what-if")."""
    p = d / marker
    if not p.is_file():
        left = f" ({', '.join(present)} left without it)" if present else ""
        return None, [f"no {marker}: the {what} did not finish{left}"]
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        return None, [f"{marker} cannot be read: {err}"]
    if not isinstance(doc, dict):
        return None, [f"{marker} is not a JSON object"]
    outs = doc.get("outputs")
    if not isinstance(outs, dict) or not isinstance(outs.get("files"), dict):
        return None, [f"{marker} lists no files (written by an older quadlog, or not by "
                      "quadlog): the folder cannot be verified"]
    problems: list[str] = []
    files = outs["files"]
    for name, rec in sorted(files.items()):
        f = d / str(name)
        if not isinstance(rec, dict) or f.is_symlink() or not f.is_file():
            problems.append(f"{name} is listed in {marker} but missing")
            continue
        if f.stat().st_size != rec.get("size_bytes"):
            problems.append(f"{name} has {f.stat().st_size} bytes, {marker} says "
                            f"{rec.get('size_bytes')}")
        elif hashes and file_record(f)["sha256"] != rec.get("sha256"):
            problems.append(f"{name} does not match its sha256 in {marker}")
    problems += [f"{name} is not one of this {what}'s files (a stale or foreign file)"
                 for name in present if name not in files]
    return doc, problems


def check_run_dir(d: Path, *, hashes: bool = True) -> tuple[str, list[str]]:
    """Whether ``d`` holds the complete results of one replay: ("complete" | "partial" |
    "incomplete", reasons). Complete: summary.json (written last) parses and lists this run's
    files, each present with its size (and, with ``hashes``, its sha256), and no other output
    lies beside them. Partial: complete, but the replay stopped early or a file could not be
    written (the figures are flagged). Incomplete: anything else (a run killed or failed)."""
    present = [n for n in OUTPUT_NAMES[1:] if (d / n).is_file()]
    doc, problems = verify_manifest(d, "summary.json", present, "run", hashes=hashes)
    if doc is None or problems:
        return "incomplete", problems
    outs = doc["outputs"]
    why = []
    stopped = (doc.get("coverage") or {}).get("stopped")
    if stopped:
        why.append(f"the replay stopped early: {stopped}")
    lost = (doc.get("coverage") or {}).get("partial")
    if lost:
        why.append(f"the figures cover part of the flight: {lost}")
    if outs.get("not_written"):
        why.append(f"not written by a fault of the writer: {', '.join(outs['not_written'])} "
                   "(see the summary's warnings)")
    elif outs.get("complete") is False and not stopped:
        why.append("a file could not be written (see the summary's warnings)")
    return ("partial", why) if why else ("complete", [])


def drop_outputs(d: Path, names: list[str]) -> None:
    """Remove some of a finished run's files (a batch's ``[outputs] keep``) and take them off
    summary.json's list (rewritten atomically), so that the folder stays complete."""
    gone = [n for n in names if n != "summary.json"]
    for n in gone:
        q = d / n
        if q.is_symlink() or q.is_file():
            q.unlink()
    p = d / "summary.json"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    files = (doc.get("outputs") or {}).get("files") if isinstance(doc, dict) else None
    if not isinstance(files, dict) or not any(n in files for n in gone):
        return
    for n in gone:
        files.pop(n, None)
    doc["outputs"]["not_kept"] = sorted(set(doc["outputs"].get("not_kept", [])) | set(gone))
    write_atomic(p, (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode())


def default_out_dir(log_path: Path, root: Path = Path("reports")) -> Path:
    """``root/<log name>``, the default output folder of a replay, always inside ``root``: a
    log named ``...mcap`` (name ``..``) went to ``reports/..``, the working directory."""
    from quadlog.replay.summary import log_base_name, log_stem

    name = log_stem(log_path)
    if name in ("", ".", "..") or "/" in name or "\\" in name:
        name = log_base_name(log_path)  # the whole name, suffix included: "...mcap"
    return root / name
