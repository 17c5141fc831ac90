"""The long replay fuzz: many mutated small logs (flipped bits, NaN/Inf/huge float fields, zero
runs, cuts; MCAP, ROS1 bag, rosbag2), each replayed end to end, in-process, for every state
source the base log has. The suite runs 300 of these (tests/test_replay_fuzz.py); this runs as
many as asked and prints what happened.

    python benchmarks/fuzz_replay.py [--n 2000] [--seed 0]

Exit 0 when every mutant either replayed (strict-JSON summary, known verdict statuses) or
failed with a one-line QuadlogError; 1 with the first broken contract (and the mutant kept).
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]


def main() -> int:
    import numpy as np
    import replay_mutants as M

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="mutants in all (default 2000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, help="where to keep a failing mutant")
    a = ap.parse_args()
    d = Path(tempfile.mkdtemp(prefix="quadlog-fuzz-"))
    bases = M.base_logs(d)
    cfg = M.config()
    rng = np.random.default_rng(a.seed)
    counts: collections.Counter[str] = collections.Counter()
    t0 = time.perf_counter()
    sources = ("logged", "mocap", "auto")
    for i in range(a.n):
        fmt = M.FORMATS[i % len(M.FORMATS)]
        src = sources[(i // len(M.FORMATS)) % len(sources)]
        recover = bool(i % 2)
        base = bases[fmt]
        dst = d / f"m{i}{'' if base.is_dir() else base.suffix}"
        what = M.mutate(base, dst, rng)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)
                counts[f"{fmt} {M.check_one(dst, cfg, src, recover)}"] += 1
        except Exception as err:  # noqa: BLE001 - a broken contract: report and stop
            keep = a.keep or d
            print(f"mutant {i} ({fmt}, {src}, recover={recover}; {what}) broke the contract: "
                  f"{type(err).__name__}: {err}\n  kept at {dst} (folder {keep})")
            return 1
        finally:
            if dst.exists() and a.keep is None:
                import shutil

                shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
    dt = time.perf_counter() - t0
    print(f"{a.n} mutants in {dt:.1f} s ({a.n / dt:.1f}/s), no broken contract")
    for k in sorted(counts):
        print(f"  {k}: {counts[k]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
