"""Which paths are one log: a folder of logs is not one flight, and several files are one log
only where they are the parts of one recording.

- A rosbag2 folder (it holds a ``metadata.yaml``) is one log, its storage files its parts.
- A folder without ``metadata.yaml`` holds logs (:func:`logs_in_folder`: .mcap, .bag, .db3,
  .ulg files and rosbag2 sub-folders). Given to a command that reads one log, it is that log
  only when its logs form one recording; else the command stops (exit 2) listing them.
  ``quadlog batch`` expands it into one row per log.
- Several files given to one command are one log where they form one recording
  (:func:`one_recording`): the storage files one rosbag2 folder's metadata.yaml lists (a split
  bag), or files with the same topics whose time spans abut (each starting within ABUT_S of the
  previous one's end; ``rosbag record --split`` and ``ros2 bag record -b`` write such parts).
  Otherwise the reason is an error: nothing is merged silently.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from quadlog.bagio.formats import LIB_ERRORS, Source, SourceError, open_source
from quadlog.errors import LogReadError

#: the suffixes of log files
LOG_SUFFIXES = (".mcap", ".bag", ".db3", ".ulg")
#: the parts of one recording abut: each starts within this of the previous one's end [s]
ABUT_S = 1.0


def is_rosbag2_folder(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def logs_in_folder(folder: Path) -> list[Path]:
    """The logs a folder without metadata.yaml holds, sorted: its log files and its rosbag2
    sub-folders (not recursing further)."""
    out = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in LOG_SUFFIXES:
            out.append(p)
        elif is_rosbag2_folder(p):
            out.append(p)
    return out


def _names(paths: Sequence[Path], at_most: int = 8) -> str:
    names = [p.name + ("/" if p.is_dir() else "") for p in paths]
    return ", ".join(names[:at_most]) + (f", ... ({len(names)} in all)" if len(names) > at_most
                                         else "")


def folder_error(folder: Path, logs: Sequence[Path], reason: str) -> str:
    """The one line for a folder of logs given where one log is expected."""
    return (f"holds {len(logs)} logs and no metadata.yaml (not a rosbag2 folder): "
            f"{_names(logs)}; not one recording: {reason}; give one of them, or the folder "
            "to quadlog batch (one row per log)")


def files_error(paths: Sequence[Path], reason: str) -> str:
    return (f"{len(paths)} files given as one log, but not one recording: {reason}; give "
            "one log, or several files only when they are the parts of one (a split bag)")


def _listed_by_one_metadata(paths: Sequence[Path]) -> bool:
    """All the paths are storage files of one rosbag2 folder that lists them."""
    folders = {p.resolve().parent for p in paths}
    if len(folders) != 1:
        return False
    folder = folders.pop()
    meta = folder / "metadata.yaml"
    if not meta.is_file():
        return False
    import yaml

    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        listed = {(folder / f).resolve() for f in info.get("relative_file_paths") or []}
    except (yaml.YAMLError, KeyError, TypeError, OSError, UnicodeDecodeError):
        return False
    return {p.resolve() for p in paths} <= listed


def source_span(src: Any) -> tuple[int, int] | None:
    """(first, last) log time [ns] of a source: its index's, else from a pass over its
    messages (raw bytes only); None when it holds none."""
    sp = src.span()
    if sp is not None:
        return (int(sp[0]), int(sp[1]))
    lo = hi = None
    try:
        for _g, t, _d in src.iter_raw({c.gid for c in src.conns}):
            lo = t if lo is None or t < lo else lo
            hi = t if hi is None or t > hi else hi
    except Exception:  # noqa: BLE001 - a damaged part: what was read before it counts
        pass
    return None if lo is None else (int(lo), int(hi))  # type: ignore[arg-type]


def _topics(src: Any) -> set[str]:
    """The topics of a part that carry more than one message (a latched topic written once,
    into the first part of a split recording only, does not make the parts differ)."""
    counts: dict[str, int | None] = {}
    for c in src.conns:
        n = counts.get(c.topic, 0)
        counts[c.topic] = None if n is None or c.count is None else n + c.count
    return {t for t, n in counts.items() if n is None or n > 1}


def one_recording(paths: Sequence[Path], srcs: Sequence[Any]) -> tuple[str, list[int]]:
    """("", the parts' order by start time) when the opened sources ``srcs`` (of ``paths``)
    form one recording, else (the reason, []) naming the files."""
    n = len(srcs)
    if n < 2:
        return "", list(range(n))
    spans = [source_span(s) for s in srcs]
    order = sorted(range(n), key=lambda i: (spans[i] or (0, 0))[0])
    if _listed_by_one_metadata(paths):
        return "", order
    empty = [paths[i].name for i in range(n) if spans[i] is None]
    if empty:
        return f"{', '.join(empty)} holds no messages", []
    tops = [_topics(s) for s in srcs]
    for a, b in zip(order, order[1:], strict=False):
        pa, pb = paths[a].name, paths[b].name
        if tops[a] != tops[b]:
            only_a = sorted(tops[a] - tops[b])
            only_b = sorted(tops[b] - tops[a])
            what = "; ".join(x for x in (
                f"only in {pa}: {', '.join(only_a[:4])}" if only_a else "",
                f"only in {pb}: {', '.join(only_b[:4])}" if only_b else "") if x)
            return f"{pa} and {pb} have different topics ({what})", []
        gap = (spans[b][0] - spans[a][1]) * 1e-9  # type: ignore[index]
        if gap > ABUT_S:
            return (f"{pb} starts {gap:.3g} s after {pa} ends (parts of one recording abut "
                    f"within {ABUT_S:g} s)"), []
        if gap < -ABUT_S:
            return (f"{pa} and {pb} overlap by {-gap:.3g} s (two recordings of the same "
                    "time)"), []
    return "", order


def open_sources(paths: Sequence[Path], recover: bool) -> list[Source]:
    """Each path's source, the connection ids made unique across them; LogReadError naming
    the file that cannot be read (or is damaged, without ``recover``)."""
    srcs: list[Source] = []
    try:
        for i, p in enumerate(paths):
            try:
                src = open_source(p)
            except SourceError as err:
                raise LogReadError(str(err), path=p) from None
            except (*LIB_ERRORS,) as err:
                raise LogReadError(f"cannot be read ({type(err).__name__}: {err})",
                                   path=p) from None
            if src.damage and not recover:
                hint = "; --recover reads them" if src.recovered else ""
                src.close()
                raise LogReadError(src.damage + hint, path=p, recovered=src.recovered or 0)
            if i and srcs:
                base = max((c.gid for s in srcs for c in s.conns), default=-1) + 1
                for c in src.conns:
                    c.gid += base
                _rebase(src, base)
            srcs.append(src)
    except BaseException:
        for s in srcs:
            s.close()
        raise
    return srcs


def _rebase(src: Source, base: int) -> None:
    """Shift a source's connection ids (used when several files form one log)."""
    parts = getattr(src, "parts", None)
    if parts is not None:
        for p in parts:
            _rebase(p, base)
        return
    gid = getattr(src, "_gid", None)
    if gid is not None:
        for k in list(gid):
            gid[k] += base
