"""Trace tables on disk: what is read back is what was written, and only the columns that
repeat values (bools, integers, strings) carry a dictionary."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from quadlog._parquet import table_of, write_frame, writer


def _frame(n: int = 5000) -> pd.DataFrame:
    rng = np.random.default_rng(3)
    return pd.DataFrame({"stamp_ns": np.arange(n, dtype=np.int64) * 5_000_000,
                         "s_z": rng.normal(size=n), "f": rng.normal(20.0, 1.0, n),
                         "cbf_active": rng.random(n) > 0.5,
                         "qp_status": np.where(rng.random(n) > 0.9, "solved", "inactive")})


def _dict_encoded(path: object) -> dict[str, bool]:
    md = pq.ParquetFile(str(path)).metadata
    rg = md.row_group(0)
    return {rg.column(i).path_in_schema: any("DICTIONARY" in e for e in rg.column(i).encodings)
            for i in range(rg.num_columns)}


def test_write_frame_round_trips_and_skips_dictionaries_for_floats(tmp_path) -> None:
    df = _frame()
    p = tmp_path / "t.parquet"
    write_frame(df, p)
    back = pd.read_parquet(p)
    pd.testing.assert_frame_equal(back, df, check_dtype=False)
    assert back["s_z"].to_numpy().tobytes() == df["s_z"].to_numpy().tobytes()  # same bits
    enc = _dict_encoded(p)
    assert not enc["s_z"] and not enc["f"]
    assert enc["qp_status"] and enc["stamp_ns"]  # (parquet bit-packs bools: no dictionary)


def test_the_streaming_writer_uses_the_same_rule(tmp_path) -> None:
    df = _frame()
    p = tmp_path / "s.parquet"
    t = table_of(df)
    w = writer(p, t.schema)
    w.write_table(t)
    w.write_table(t)
    w.close()
    back = pd.read_parquet(p)
    assert len(back) == 2 * len(df)
    pd.testing.assert_frame_equal(back.iloc[len(df):].reset_index(drop=True), df,
                                  check_dtype=False)
    assert not _dict_encoded(p)["s_z"] and _dict_encoded(p)["qp_status"]
