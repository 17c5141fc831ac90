"""Resident memory around each phase of one replay: where does the peak sit?

    python benchmarks/mem_stages.py LOG [--source logged] [--out DIR]

Prints VmRSS / VmHWM (Linux /proc/self/status, MB) before and after the read and setup, the
loop, the summary, the outputs, the overlay and the report of ``replay(LOG, out_dir=DIR)``,
with pyarrow on the system allocator as the CLI runs it. A diagnostic, not a benchmark: run it
on logs of several lengths (bench_replay.make_log) and compare the phases.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from typing import Any


def _mem() -> str:
    d = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            k, v = line.split(":", 1)
            if k in ("VmRSS", "VmHWM"):
                d[k] = int(v.split()[0]) / 1024
    return f"rss {d['VmRSS']:.0f} hwm {d['VmHWM']:.0f}"


def _wrap(owner: Any, name: str) -> None:
    f = getattr(owner, name)

    def g(*a: Any, **k: Any) -> Any:
        print(f"  before {name:<15} {_mem()}", flush=True)
        r = f(*a, **k)
        print(f"  after  {name:<15} {_mem()}", flush=True)
        return r

    setattr(owner, name, g)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("log")
    ap.add_argument("--source", default="logged")
    ap.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    a = ap.parse_args()
    os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")  # as quadlog.cli.main does
    import quadlog.bagio.overlay as overlay
    import quadlog.replay.api as api
    import quadlog.report as report

    for n in ("_setup", "run_loop", "_summarise", "_write_outputs"):
        _wrap(api, n)
    _wrap(report, "write_report")
    _wrap(overlay.OverlayWriter, "close")
    print("start", _mem())
    with tempfile.TemporaryDirectory() as tmp:
        api.replay(a.log, state_source=a.source, out_dir=a.out or tmp)
    print("end  ", _mem())


if __name__ == "__main__":
    main()
