"""Up-to-date checks: a run is skipped when its inputs have not changed.

The key of a run hashes what determines its outputs: the log's bytes, the effective config
(with the execution-only keys ``vision.workers`` and ``vision.threads`` neutralised: they change
speed, not results), the state source, profile and rate, which output files are kept, and the
quadlog version (a new version may compute differently). The key is stored beside the outputs in
``.quadlog-run.json``; ``--force`` ignores it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from quadlog import __version__
from quadlog.config import Config, result_dict

STAMP_FILE = ".quadlog-run.json"
_CHUNK = 1 << 20


def hash_log(path: str | Path) -> str:
    """sha256 (hex) of a log's content; a folder (ROS 2 bag) hashes its files in name order.

    Raises FileNotFoundError / OSError: the caller turns them into a failed row.
    """
    p = Path(path)
    h = hashlib.sha256()
    if p.is_dir():
        files = sorted(q for q in p.rglob("*") if q.is_file())
        if not files:
            raise FileNotFoundError(f"{p} is an empty folder")
        for q in files:
            h.update(q.relative_to(p).as_posix().encode() + b"\0")
            _update_file(h, q)
    else:
        _update_file(h, p)
    return h.hexdigest()


def _update_file(h: Any, p: Path) -> None:
    with p.open("rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)


def result_config_dict(cfg: Config) -> dict[str, Any]:
    """The config as data, without keys that cannot change a result (speed-only keys, unset
    role overrides: quadlog.config.result_dict), so they do not bust the cache."""
    return result_dict(cfg)


def run_key(log_sha256: str, cfg: Config, *, state_source: str, profile: str,
            rate_hz: float | None, keep: tuple[str, ...]) -> str:
    """The cache key of one log x config x state source run (sha256 hex)."""
    payload = {
        "log_sha256": log_sha256,
        "config": result_config_dict(cfg),
        "state_source": state_source,
        "profile": profile,
        "rate_hz": rate_hz,
        "keep": sorted(keep),
        "quadlog_version": __version__,
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def is_up_to_date(out_dir: str | Path, key: str) -> bool:
    """True when ``out_dir`` holds a completed run with this key and the files that run wrote
    (listed in the stamp: replay may legitimately skip one, e.g. the overlay) still exist."""
    d = Path(out_dir)
    stamp = read_stamp(d)
    if stamp is None or stamp.get("key") != key or stamp.get("status") != "ok":
        return False
    files = stamp.get("files") or ["summary.json"]
    return all((d / f).exists() for f in files)


def read_stamp(out_dir: str | Path) -> dict[str, Any] | None:
    """The stored stamp of a run folder, or None when absent or unreadable."""
    try:
        with (Path(out_dir) / STAMP_FILE).open() as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def write_stamp(out_dir: str | Path, key: str, *, status: str, reason: str | None = None,
                extra: dict[str, Any] | None = None) -> None:
    """Record a finished run atomically (a crash mid-write must not leave a valid-looking key)."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    data = {"key": key, "status": status, "reason": reason, "quadlog_version": __version__,
            **(extra or {})}
    tmp = d / (STAMP_FILE + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
    os.replace(tmp, d / STAMP_FILE)


def invalidate(out_dir: str | Path) -> None:
    """Forget a run (before re-running it, so that a half-written folder is never 'up to date')."""
    try:
        (Path(out_dir) / STAMP_FILE).unlink()
    except FileNotFoundError:
        pass
