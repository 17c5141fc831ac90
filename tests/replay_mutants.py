"""Mutated logs for the replay fuzz (tests/test_replay_fuzz.py, and the longer
benchmarks/fuzz_replay.py): a small closed-loop flight in every format, then bytes flipped,
float fields set to NaN/Inf/huge values, and cuts, each replayed end to end.

The contract checked on every mutant: the replay either returns a summary whose numbers are
strict JSON and whose verdicts have known statuses, or raises a one-line QuadlogError (exit 2);
never another exception (the CLI's exit 3, an internal bug) and never a hang.
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np

STATUSES = {"pass", "pass-assumed", "fail", "n/a", "partial", "diverged", "info"}
FORMATS = ("mcap", "bag", "ros2")
_SPECIAL = [float("nan"), float("inf"), -float("inf"), 1e300, -1e300, 0.0, 5e-324]


def base_logs(d: Path, duration_s: float = 0.25) -> dict[str, Path]:
    """One small flight with commands, state, mocap and truth in each format."""
    import test_replay_files as trf
    from test_replay_loop import closed_loop_log

    from quadlog.bagio.writer import LogWriter

    log, cfg = closed_loop_log(duration_s=duration_s)
    out = {}
    try:
        for fmt in FORMATS:
            p = d / {"mcap": "b.mcap", "bag": "b.bag", "ros2": "b_ros2"}[fmt]
            # half the mutants' logs uncompressed, so that value mutations reach the fields
            # (through the CRCs where the format has them) instead of the compressed stream
            trf.LogWriter = lambda path, fmt, image_encoding: LogWriter(  # type: ignore
                path, fmt=fmt, image_encoding=image_encoding, compression="none")
            out[fmt] = trf.write_flight(p, fmt, log, cfg, images=False)
    finally:
        trf.LogWriter = LogWriter
    return out


def _data_file(p: Path) -> Path:
    return next(f for f in sorted(p.iterdir()) if f.suffix in (".mcap", ".db3")) \
        if p.is_dir() else p


def mutate(base: Path, dst: Path, rng: np.random.Generator) -> str:
    """Write one mutant of ``base`` at ``dst``; returns what was done (for failure messages)."""
    if base.is_dir():
        shutil.copytree(base, dst)
    else:
        shutil.copy(base, dst)
    f = _data_file(dst)
    data = bytearray(f.read_bytes())
    n = len(data)
    kind = rng.choice(["flip", "float", "cut", "zero_run"], p=[0.35, 0.4, 0.1, 0.15])
    if kind == "flip":
        k = int(rng.integers(1, 6))
        offs = rng.integers(0, n, size=k)
        for o in offs:
            data[int(o)] ^= 1 << int(rng.integers(0, 8))
        what = f"flip {k} bits at {sorted(int(o) for o in offs)}"
    elif kind == "float":
        # an 8-byte aligned float64 somewhere in the payloads set to a special value (most
        # chunks are compressed: with no compression at the offset this hits message fields)
        o = int(rng.integers(0, max(n - 8, 1)))
        v = _SPECIAL[int(rng.integers(0, len(_SPECIAL)))]
        data[o:o + 8] = struct.pack("<d", v)
        what = f"float64 {v!r} at {o}"
    elif kind == "cut":
        o = int(rng.integers(n // 4, n))
        del data[o:]
        what = f"cut at {o} of {n}"
    else:
        o = int(rng.integers(0, n))
        k = int(rng.integers(1, 64))
        data[o:o + k] = bytes(min(k, n - o))
        what = f"{k} zero bytes at {o}"
    f.write_bytes(bytes(data))
    return str(what)


def check_one(path: Path, cfg, state_source: str, recover: bool) -> str:
    """Replay one mutant; returns "ok" or "error" (a QuadlogError), raises on a broken
    contract."""
    from quadlog.errors import QuadlogError
    from quadlog.replay import replay

    try:
        r = replay(path, config=cfg, state_source=state_source, recover=recover)
    except QuadlogError as err:
        assert "\n" not in str(err), f"multi-line error: {err!r}"
        return "error"
    d = r.summary.to_dict()
    json.dumps(d, allow_nan=False)  # strict JSON
    for k, v in d["verdicts"].items():
        assert v["status"] in STATUSES, (k, v)
    cov = d.get("coverage") or {}
    assert 0.0 <= float(cov.get("share", 0.0)) <= 1.0
    assert d["n_steps"] == len(r.traces)
    return "ok"


def config():
    from quadlog.config import load_config

    return load_config().with_overrides({"controller": {"s_d": [0.0, 0.0, -0.5]}})
