"""report.html's build holds one series at a time, not a copy of every drawn series at once.

Finding: on a 60 min logged replay (720k steps) writing report.html raised the process's
resident memory by 626 MB (benchmarks/mem_stages.py): pass 1 of quadlog.report.panels kept the
full-resolution copy of every series until pass 2 had packed them all. Now pass 1 keeps only
whether each series is drawn and pass 2 evaluates it again; the page is the same byte for byte.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "landing_flyable_cbf_on.mcap"


def test_report_build_memory_is_a_few_columns_not_every_series():
    if not SAMPLE.exists() or SAMPLE.stat().st_size < 1000:
        pytest.skip("data_samples not present")
    from quadlog.replay import replay
    from quadlog.report.html import render_report

    r = replay(SAMPLE, state_source="logged", report=False, overlay=False)
    tr = r.traces
    k = 60  # a 10 min flight's worth of rows
    big = pd.concat([tr] * k, ignore_index=True)
    n = len(big)
    dt = float(np.median(np.diff(tr["t_s"].to_numpy())))
    big["t_s"] = np.arange(n) * dt
    if "t_log_s" in big:
        big["t_log_s"] = big["t_s"] + float(tr["t_log_s"].iloc[0])
    big["stamp_ns"] = (big["t_s"].to_numpy() * 1e9).astype(np.int64)
    summary = r.summary.to_dict()
    tracemalloc.start()
    try:
        render_report(summary, big)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    col = n * 8
    assert peak < 40 * col, f"peak {peak / 1e6:.0f} MB = {peak / col:.0f} columns of {n} rows"
