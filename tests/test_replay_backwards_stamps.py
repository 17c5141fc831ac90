"""Header stamps that run backwards are out of order: counted, dropped by default, noted.

Finding: with 10 state messages stamped 0.5 s early, the reader's sort by stamp moved them into
the past, where they replaced the correct samples: the replay used the state from t = 1.40 s at
t = 0.90 s with no warning, and the summary counted duplicate stamps and 0 out of order.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_replay_loop import closed_loop_log

from quadlog.bagio import open_log
from quadlog.bagio.rows import _in_order
from quadlog.bagio.writer import LogWriter
from quadlog.replay import replay


def _write(path, log, early: slice, shift_ns: int):
    with LogWriter(path, fmt="mcap") as w:
        im = log.read("imu")
        for t, R, om, a in zip(im.stamp_ns, im.R, im.omega, im.accel, strict=True):
            w.imu(int(t), R, om, a)
        c = log.read("command")
        for t, f, tau in zip(c.stamp_ns, c.f, c.tau, strict=True):
            w.command(int(t), float(f), tau)
        rs = log.read("relative_state")
        idx = np.arange(len(rs.stamp_ns))[early]
        for i, (t, s, ev) in enumerate(zip(rs.stamp_ns, rs.s, rs.e_v, strict=True)):
            st = int(t) - (shift_ns if i in idx else 0)
            w.relative_state(st, s, ev, log_ns=int(t))  # received at t, stamped early
    return path


def test_backwards_stamps_are_dropped_and_counted(tmp_path):
    log, cfg = closed_loop_log(duration_s=2.0)
    rs = log.read("relative_state")
    i0 = int(np.searchsorted(rs.stamp_ns, rs.stamp_ns[0] + 1_400_000_000))
    path = _write(tmp_path / "b.mcap", log, slice(i0, i0 + 10), 500_000_000)
    with open_log(str(path)) as lg:
        got = lg.read("relative_state")
        # no sample of t = 1.40 s sits at t = 0.90 s: the early-stamped ones are gone
        assert len(got.stamp_ns) == len(rs.stamp_ns) - 10
        np.testing.assert_array_equal(got.stamp_ns, np.delete(rs.stamp_ns,
                                                              range(i0, i0 + 10)))
    r = replay(path, config=cfg, state_source="logged")
    s = r.summary
    assert s.skipped["relative_state_out_of_order"] == 10
    assert s.skipped["out_of_order"] >= 10
    assert s.skipped.get("duplicate_stamps", 0) == 0
    assert any("runs backwards" in w and "10 messages" in w for w in s.warnings)
    # the state held at 0.90 s is the correct one (ZOH of the true 0.90 s sample)
    tr = r.traces
    k = int(np.searchsorted(tr["stamp_ns"].to_numpy(), rs.stamp_ns[0] + 900_000_000))
    j = int(np.searchsorted(rs.stamp_ns, tr["stamp_ns"].iloc[k], side="right")) - 1
    assert tr["s_x"].iloc[k] == pytest.approx(rs.s[j, 0], abs=1e-9)


def test_one_sample_far_ahead_drops_only_itself():
    a = np.array([0, 1, 2, 100, 3, 4, 5, 6])
    assert _in_order(a, 10).tolist() == [True, True, True, False, True, True, True, True]
    b = np.array([0, 1, 2, 3, -50, -40, 4, 5])
    assert (~_in_order(b, 10)).sum() == 2
    assert _in_order(np.array([1, 1, 2]), 10).all()  # equal stamps are not backwards


def test_transport_reordering_is_kept():
    """Messages received a little out of order (log time = stamp + a few ms of jitter, more
    than the period) are not wrong stamps: kept and sorted into place, as before."""
    rng = np.random.default_rng(0)
    stamp = np.arange(1000, dtype=np.int64) * 2_000_000  # 500 Hz
    recv = stamp + rng.integers(0, 3_000_000, stamp.size)
    a = stamp[np.argsort(recv, kind="stable")]
    assert not np.all(np.diff(a) >= 0)
    assert _in_order(a).all()
    a[500:510] -= 500_000_000  # ten stamped 0.5 s early
    assert (~_in_order(a)).sum() == 10
