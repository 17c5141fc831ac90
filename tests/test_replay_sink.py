"""The replay's trace sink (quadlog.replay.sink): rows handed over in chunks, truth columns
added a segment at a time, written while the loop runs (memory flat in log length)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from quadlog.config import load_config
from quadlog.replay.sink import MemoryTraces, ParquetTraces, TraceSink
from quadlog.replay.truth import NAMES, Truth, interp

NS = 1_000_000_000


class _Reads:
    """Mocap of a vehicle on a smooth 3-D path over a target moving at constant speed, at
    120 Hz with slightly irregular stamps: read(role) like a Log."""

    def __init__(self, duration_s: float = 3.0) -> None:
        rng = np.random.default_rng(1)
        t = np.arange(0.0, duration_s, 1 / 120) + rng.uniform(-1e-4, 1e-4, int(duration_s * 120))
        t.sort()
        self.ns = (1_700_000_000 * NS + np.round(t * NS)).astype(np.int64)
        self.pv = np.column_stack([np.sin(1.3 * t), 0.5 * np.cos(0.7 * t), -2 + 0.3 * t])
        self.pt = np.column_stack([0.1 * t, 0 * t, 0 * t])

    def read(self, role: str, stamps: str = "header") -> SimpleNamespace:
        p = {"mocap_vehicle": self.pv, "mocap_target": self.pt}[role]
        return SimpleNamespace(stamp_ns=self.ns, log_ns=self.ns, p=p)


def _rows(reads: _Reads, n: int, rate: float = 200.0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2)
    stamp = reads.ns[0] + (np.arange(n) * (NS / rate)).astype(np.int64) + NS // 10
    rows: dict[str, np.ndarray] = {"stamp_ns": stamp, "t_s": (stamp - stamp[0]) * 1e-9}
    for a in "xyz":
        rows[f"s_{a}"] = rng.normal(size=n)
        rows[f"eta_hat_{a}"] = rng.normal(scale=0.1, size=n)
    for i in range(3):
        for j in range(3):
            rows[f"R_{i}{j}"] = np.full(n, float(i == j))
    rows["f_log"] = 14.0 + rng.normal(scale=0.2, size=n)
    rows["qp_status"] = np.array(["solved"] * n, dtype=object)
    rows["cbf_active"] = rng.random(n) > 0.5
    return rows


def _truth(reads: _Reads) -> Truth:
    roles = {"mocap_vehicle": "/mocap/v", "mocap_target": "/mocap/t"}
    return Truth(reads, roles, load_config(), "header", int(reads.ns[0]), has_cmd=True)


def _feed(sink: TraceSink, rows: dict[str, np.ndarray], chunk: int) -> None:
    n = len(rows["t_s"])
    for a in range(0, n, chunk):
        sink.add({k: v[a:a + chunk] for k, v in rows.items()})
    sink.close()


@pytest.mark.parametrize(("segment", "chunk"), [(7, 3), (50, 13), (333, 64), (10_000, 64)])
def test_segments_with_halo_give_the_whole_series_columns(segment, chunk):
    """eta_f reconstructed from mocap needs a centred window (ETA_F_WINDOW_S): a segment's
    last rows wait for the next one and the rows before it are kept as context, so the columns
    are those of the whole series (to round-off: the window sums span other rows), for any
    segment and chunk size, even segments shorter than the window."""
    reads = _Reads()
    truth = _truth(reads)
    assert truth.eta_src == "mocap" and truth.halo_s > 0
    rows = _rows(reads, 500)
    ref = truth.columns(rows)
    mem = MemoryTraces(10)  # fewer rows announced than come: it grows
    sink = TraceSink(truth, [mem], segment_rows=segment)
    _feed(sink, rows, chunk)
    got = mem.frame()
    assert sink.n_rows == len(got) == 500
    assert list(got.columns) == [*rows, *NAMES]
    for k, v in rows.items():
        assert np.array_equal(got[k].to_numpy(), v), k
    for k in NAMES:
        a, b = got[k].to_numpy(), ref[k]
        if k.startswith("eta_f_true") or k == "e_eta_norm":
            assert np.allclose(a, b, rtol=0, atol=1e-9, equal_nan=True), k
            assert np.isfinite(a).all()
        else:
            assert np.array_equal(a, b, equal_nan=True), k


def test_without_halo_segments_are_exact():
    reads = _Reads()
    truth = _truth(reads)
    truth.eta_src = None  # no reconstruction: every column is a function of its row
    rows = _rows(reads, 300)
    ref = truth.columns(rows)
    mem = MemoryTraces(300)
    _feed(TraceSink(truth, [mem], segment_rows=17), rows, 5)
    got = mem.frame()
    for k in NAMES:
        assert np.array_equal(got[k].to_numpy(), ref[k], equal_nan=True), k


def test_later_chunks_keep_the_first_chunks_dtypes():
    mem = MemoryTraces(4)
    sink = TraceSink(None, [mem], segment_rows=1)
    sink.add({"t_s": np.array([0.0, 1.0]), "n": np.array([1, 2]), "x": np.array([0.5, 1.5])})
    sink.add({"t_s": np.array([2.0]), "n": np.array([3.0]), "x": np.array([2])})
    sink.close()
    df = mem.frame()
    assert df["n"].dtype == np.int64 and df["x"].dtype == np.float64
    assert df["x"].tolist() == [0.5, 1.5, 2.0]


def test_truth_failure_gives_nan_columns_and_an_error():
    class Broken:
        halo_s = 0.0

        def columns(self, seg):
            raise ValueError("bad truth")

    mem = MemoryTraces(8)
    sink = TraceSink(Broken(), [mem], segment_rows=2)
    _feed(sink, {"t_s": np.arange(5.0), "s_z": np.ones(5)}, 2)
    df = mem.frame()
    assert len(df) == 5 and list(df.columns) == ["t_s", "s_z", *NAMES]
    assert df[NAMES].isna().all().all()
    assert sink.errors == ["truth columns could not be computed: ValueError: bad truth"]


def test_parquet_writer_and_file_backed_memory_traces(tmp_path: Path):
    """Segments go to traces.parquet (a row group each) and to a MemoryTraces on file-backed
    arrays (what quadlog replay does): both hold the rows."""
    import pyarrow.parquet as pq

    from quadlog._spill import Spill

    reads = _Reads()
    rows = _rows(reads, 230)
    path = tmp_path / "t.parquet"
    sp = Spill(tmp_path / "spill", release_every=1)
    mem = MemoryTraces(100, alloc=sp.empty)  # announced too few rows: grown on the spill
    _feed(TraceSink(None, [ParquetTraces(path), mem], segment_rows=50), rows, 20)
    assert pq.ParquetFile(path).metadata.num_row_groups == 4  # 60, 60, 60, 50 rows
    want = pd.DataFrame(rows)
    pd.testing.assert_frame_equal(pd.read_parquet(path), want, check_dtype=False)
    sp.release()
    got = mem.frame()
    pd.testing.assert_frame_equal(got, want)
    assert sp.n_files >= len(rows) - 1  # every column but the strings is file-backed


def _interp_whole(t_ns, base, x_ns, x):
    """The interpolation over the whole stream (what interp computed before it took only the
    samples around the queries)."""
    tx = (x_ns - base) * 1e-9
    tq = (t_ns - base) * 1e-9
    out = np.stack([np.interp(tq, tx, x[:, i]) for i in range(x.shape[1])], axis=1)
    out[(tq < tx[0]) | (tq > tx[-1])] = np.nan
    return out


def test_interp_on_the_samples_around_a_block_is_the_whole_streams():
    rng = np.random.default_rng(5)
    x_ns = np.sort(rng.integers(0, 10_000_000_000, 3000))
    x_ns[100:103] = x_ns[100]  # repeated stamps
    x = rng.normal(size=(x_ns.size, 3))
    base = int(x_ns[0]) + 123
    q = np.sort(np.concatenate([rng.integers(-500_000_000, 10_500_000_000, 4000),
                                x_ns[::7], x_ns[[0, 100, -1]]]))  # exact hits, both ends
    for size in (1, 2, 37, 500, q.size):
        got = np.concatenate([interp(q[i:i + size], base, x_ns, x)
                              for i in range(0, q.size, size)])
        np.testing.assert_array_equal(got, _interp_whole(q, base, x_ns, x))


def test_truth_mode_columns_of_no_rows_are_empty_not_an_error():
    """With /sim truth streams, a block of no rows gets empty columns: at() gives None for it,
    and s_true = p_v - p_t must not subtract two Nones (TypeError, found by mypy)."""
    reads = _Reads()
    z = np.zeros_like(reads.pv)

    def read(role: str, stamps: str = "header") -> SimpleNamespace:
        p = reads.pv if role == "truth_vehicle" else reads.pt
        return SimpleNamespace(stamp_ns=reads.ns, log_ns=reads.ns, p=p, v=z)

    roles = {"truth_vehicle": "/sim/v", "truth_target": "/sim/t"}
    truth = Truth(SimpleNamespace(read=read), roles, load_config(), "header", int(reads.ns[0]),
                  has_cmd=True)
    cols = truth.columns({k: v[:0] for k, v in _rows(reads, 4).items()})
    assert set(cols) >= set(NAMES) and all(len(v) == 0 for v in cols.values())
    full = truth.columns(_rows(reads, 4))
    np.testing.assert_allclose(full["s_true_z"], full["p_vehicle_z"] - full["p_target_z"])
