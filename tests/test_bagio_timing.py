"""Stamp diagnostics and grid sampling (ZOH rule of LOG_FORMAT.md "Time", slerp for attitude)."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.bagio.streams import ImuStream, VectorStream
from quadlog.bagio.timing import diagnose, quat_wxyz_to_rotmat, rotmat_to_quat_wxyz, sample
from quadlog.geometry import so3

MS = 1_000_000


def test_diagnose_counts_each_problem_once() -> None:
    t = list(np.arange(100) * 10 * MS)
    t[10] = t[9]  # a duplicate
    t[20], t[21] = t[21], t[20]  # out of order (one backward step)
    t = t[:50] + [x + 60 * MS for x in t[50:]]  # one gap of 70 ms (7x the period)
    t = t[:80] + [x + 5000 * MS for x in t[80:]]  # one forward jump of 5 s
    d = diagnose(np.array(t, dtype=np.int64))
    assert (d.duplicates, d.out_of_order, d.gaps, d.jumps) == (1, 1, 1, 1)
    assert d.max_gap_s == pytest.approx(0.07)
    assert d.median_dt_s == pytest.approx(0.01)
    assert "1 out-of-order" in d.summary()


def test_diagnose_clean_and_tiny() -> None:
    assert diagnose(np.arange(50, dtype=np.int64) * 5 * MS).problems == 0
    assert diagnose(np.zeros(0, np.int64)).count == 0
    assert diagnose(np.array([3], np.int64)).summary() == "ok"
    # two publishers interleaved on one topic: not gaps
    t = np.sort(np.concatenate([np.arange(100) * 16 * MS, np.arange(100) * 16 * MS + MS // 10]))
    assert diagnose(t).gaps == 0


def _imu(t_ns: np.ndarray, R: np.ndarray, w: np.ndarray) -> ImuStream:
    return ImuStream(stamp_ns=t_ns, log_ns=t_ns, header_ns=t_ns, R=R, omega=w,
                     accel=np.zeros_like(w))


def test_zoh_takes_newest_sample_at_or_before_t() -> None:
    t = np.array([0, 10, 10, 30], dtype=np.int64) * MS
    v = np.arange(12, dtype=float).reshape(4, 3)
    s = VectorStream(stamp_ns=t, log_ns=t, header_ns=t, v=v)
    grid = np.array([-1, 0, 5, 10, 29, 30, 100], dtype=np.int64) * MS
    out = sample(s, grid, "zoh")
    assert out.valid.tolist() == [False, True, True, True, True, True, True]
    assert out.index.tolist() == [-1, 0, 0, 2, 2, 3, 3]  # duplicate stamps: the last one
    assert np.all(np.isnan(out.stream.v[0]))
    assert np.array_equal(out.stream.v[1:], v[[0, 0, 2, 2, 3, 3]])
    assert out.age_s[2] == pytest.approx(0.005) and out.age_s[6] == pytest.approx(0.07)
    assert np.array_equal(out.stream.stamp_ns, grid)


def test_linear_and_slerp() -> None:
    axis = np.array([0.0, 0.0, 1.0])
    R0, R1 = np.eye(3), so3.exp_so3(axis * 1.0)
    t = np.array([0, 100], dtype=np.int64) * MS
    s = _imu(t, np.stack([R0, R1]), np.array([[0.0, 0, 0], [2.0, 4, 6]]))
    grid = np.array([0, 25, 50, 100, 150], dtype=np.int64) * MS
    out = sample(s, grid, "linear")
    assert np.allclose(out.stream.omega[1], [0.5, 1.0, 1.5])
    for k, u in ((1, 0.25), (2, 0.5)):  # geodesic: the angle grows linearly about the axis
        assert np.allclose(out.stream.R[k], so3.exp_so3(axis * u), atol=1e-12)
    assert np.allclose(out.stream.R[4], R1) and np.allclose(out.stream.omega[4], [2, 4, 6])
    with pytest.raises(ValueError):
        sample(s, grid, "cubic")


def test_quaternion_helpers_roundtrip() -> None:
    rng = np.random.default_rng(5)
    R = so3.exp_so3(rng.normal(size=(200, 3)) * 2)
    R = np.concatenate([R, so3.exp_so3(np.array([[np.pi, 0, 0], [0, np.pi - 1e-9, 0]]))])
    q = rotmat_to_quat_wxyz(R)
    assert np.allclose(np.linalg.norm(q, axis=1), 1) and np.all(q[:, 0] >= 0)
    assert np.allclose(quat_wxyz_to_rotmat(q), R, atol=1e-9)


def test_stream_to_frame_columns() -> None:
    t = np.array([0, 5], dtype=np.int64)
    R = np.stack([np.eye(3), so3.exp_so3(np.array([0.0, 0.0, 0.5]))])
    df = _imu(t, R, np.array([[1.0, 2, 3], [4, 5, 6]])).to_frame()
    assert list(df["omega_y"]) == [2.0, 5.0]
    assert df["R_01"].iloc[1] == pytest.approx(-np.sin(0.5))
    assert len(df) == 2 and "stamp_ns" in df
