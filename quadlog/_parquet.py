"""Parquet writing of trace tables: dictionary encoding only where it pays.

pyarrow dictionary-encodes every column by default and falls back to plain encoding page by
page once a dictionary grows too large. A trace's float columns (states, commands, errors)
almost never repeat a value, so that attempt is wasted work: on a re-flight's 12001 x 101
table, writing took 0.076 s and 10.6 MB with the default, 0.018 s and 8.7 MB with dictionaries
for the non-float columns only (bools, integers, strings such as qp_status, which do repeat).
The bytes read back are the same: only the encoding inside the file differs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd


def dictionary_columns(schema: Any) -> list[str]:
    """The columns of a pyarrow schema worth a dictionary: every one that is not a float."""
    import pyarrow as pa

    return [f.name for f in schema if not pa.types.is_floating(f.type)]


def table_of(df: pd.DataFrame) -> Any:
    """The frame as a pyarrow Table without its index, on one thread (pyarrow's worker threads
    allocate from their own malloc arenas, which the process keeps)."""
    import pyarrow as pa

    return pa.Table.from_pandas(df, preserve_index=False, nthreads=1)


def with_metadata(schema: Any, metadata: dict[str, Any] | None) -> Any:
    """``schema`` with the file-level key-value ``metadata`` added (values as JSON): what the
    traces' frames and units are (key ``quadlog.frames``) travels with the file."""
    if not metadata:
        return schema
    import json

    return schema.with_metadata({**(schema.metadata or {}),
                                 **{k.encode(): json.dumps(v).encode()
                                    for k, v in metadata.items()}})


def writer(path: str | Path, schema: Any, metadata: dict[str, Any] | None = None) -> Any:
    """A pyarrow ParquetWriter for ``schema`` at ``path`` (row groups added by the caller)."""
    import pyarrow.parquet as pq

    return pq.ParquetWriter(str(path), with_metadata(schema, metadata),
                            use_dictionary=dictionary_columns(schema))


def write_frame(df: pd.DataFrame, path: str | Path,
                metadata: dict[str, Any] | None = None) -> None:
    """Write ``df`` (no index) to ``path`` as one Parquet file, with the file-level
    ``metadata`` (see :func:`with_metadata`)."""
    import pyarrow.parquet as pq

    table = table_of(df)
    table = table.replace_schema_metadata(with_metadata(table.schema, metadata).metadata)
    pq.write_table(table, str(path), use_dictionary=dictionary_columns(table.schema))
