"""Run ids: the folder name of a log's runs (``OUT/runs/<run id>/...``) and the key that
``quadlog regress`` matches baselines on (docs/batch.md "Run ids").

The rule (``RUN_ID_RULE``), the same on every machine and in every clone:

1. the log's file name with its format suffix (``flight.mcap``, ``flight.bag``); a rosbag2
   folder's name (``flight``): two logs that differ only in their format never share an id;
2. where two logs of one batch still have the same name (``day1/run.mcap``, ``day2/run.mcap``),
   each gets ``-`` and the first 8 hex digits of the sha256 of its content
   (:func:`quadlog.batch.cache.hash_log`): ``run.mcap-3f2a9c1e``. A log that cannot be read is
   hashed by its normalised path instead. Two byte-identical copies get ``-2``, ``-3`` ... in
   path order after the hash.

An id is always one path component inside ``runs/``: never empty, ``.`` or ``..`` (a log named
``...mcap`` keeps its name, which escapes nothing; a folder given as ``..`` takes its real name).

Baselines and indexes written before this rule (ids were the bare stem, which lost one of
``x.mcap`` and ``x.bag``) carry no ``run_ids`` marker: :func:`migrate_rows` re-keys their rows
from the log paths they list when that is unambiguous and rejects them otherwise.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from quadlog.errors import QuadlogError

#: the marker written into index.json and manifest.json (absent: the old stem-only rule)
RUN_ID_RULE = "name+suffix/1"


def base_name(log_path: str | Path) -> str:
    """Step 1 of the rule: the name with its format suffix, always one safe path component
    (:func:`quadlog.replay.summary.log_base_name`)."""
    from quadlog.replay.summary import log_base_name

    return log_base_name(log_path)


def _content_tag(p: Path) -> str:
    from quadlog.batch.cache import hash_log

    try:
        return hash_log(p)[:8]
    except OSError:  # missing or unreadable: a failed row, keyed by its path
        return hashlib.sha256(os.path.normpath(str(p)).encode()).hexdigest()[:8]


def run_ids(all_paths: Sequence[str | Path]) -> list[str]:
    """The run id of every log of one batch (same order): see the module's rule."""
    paths = [Path(p) for p in all_paths]
    names = [base_name(p) for p in paths]
    counts: dict[str, int] = {}
    for n in names:
        counts[n] = counts.get(n, 0) + 1
    out = list(names)
    clash = [i for i, n in enumerate(names) if counts[n] > 1]
    tagged = {i: f"{names[i]}-{_content_tag(paths[i])}" for i in clash}
    seen: dict[str, int] = {}
    for i in sorted(clash, key=lambda i: os.path.normpath(str(paths[i]))):
        t = tagged[i]
        seen[t] = seen.get(t, 0) + 1
        out[i] = t if seen[t] == 1 else f"{t}-{seen[t]}"
    return out


def run_id(log_path: str | Path, all_paths: Sequence[str | Path]) -> str:
    """The run id of ``log_path`` in a batch over ``all_paths`` (which includes it)."""
    key = os.path.normpath(str(log_path))
    norm = [os.path.normpath(str(p)) for p in all_paths]
    if key not in norm:
        norm.append(key)
    return run_ids(norm)[norm.index(key)]


def migrate_rows(doc: Mapping[str, Any], rows: Sequence[Mapping[str, Any]],
                 where: str | Path) -> list[dict[str, Any]]:
    """Rows of an index.json or manifest.json keyed by the current rule.

    A document with ``run_ids == RUN_ID_RULE`` is returned as it is. An older one (stem ids)
    is re-keyed from each row's ``log`` (the log's path as the index showed it) when the new
    ids need no content hash; otherwise it is rejected with a clear error, because matching it
    would compare runs of different logs."""
    rule = doc.get("run_ids")
    if rule == RUN_ID_RULE:
        return [dict(r) for r in rows]
    if rule is not None:
        raise QuadlogError(f"written with run-id rule {rule!r}, this quadlog uses "
                           f"{RUN_ID_RULE!r}: recreate it with this version", path=where)
    keys = [(r.get("log_id"), r.get("variant"), r.get("state_source")) for r in rows]
    if len(set(keys)) != len(keys):
        raise QuadlogError(
            "keyed by the old run-id rule, under which two of its logs shared a run folder "
            "(one's results overwrote the other's): it cannot be trusted or migrated; recreate "
            "it (quadlog batch, then quadlog baseline update)", path=where)
    logs = sorted({str(r.get("log", "")) for r in rows})
    names = {lg: base_name(lg) for lg in logs}
    if len(set(names.values())) != len(names) or not all(logs):
        raise QuadlogError(
            "keyed by the old run-id rule (the log's stem), and two of its logs share a name "
            "under the new rule (docs/batch.md \"Run ids\"): it cannot be migrated; recreate it "
            "(quadlog batch, then quadlog baseline update)", path=where)
    return [{**dict(r), "log_id": names[str(r.get("log", ""))]} for r in rows]
