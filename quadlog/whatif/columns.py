"""A run's traces as named columns (numpy arrays of one length) before any DataFrame.

A re-flight's rows come out of the compiled loop as arrays; the figures (quadlog.whatif.figures)
are computed from those arrays. The DataFrame (pandas: consolidating ~80 columns of a 60 s run
costs about as much as the re-flight itself) is built only when someone asks for ``traces``:
the files written (``--traces all|decimated``), the report, the overlay, a library caller. A
summary-only sweep builds none for its candidates.

:class:`Columns` is that store; :class:`LazyFrame` is the ``traces`` attribute of
:class:`quadlog.whatif.reflight.Reflight` and :class:`quadlog.whatif.api.RunResult`: it holds a
DataFrame or a Columns and gives a DataFrame (built once) when read; :func:`columns_of` gives
the columns of either without building one.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pandas as pd


class Columns:
    """Named 1-D arrays of ``n`` rows each, in column order; ``frame()`` the DataFrame (built
    once, the same columns and values)."""

    def __init__(self, cols: dict[str, np.ndarray], n: int | None = None) -> None:
        self._cols = cols
        self.n = int(n if n is not None else (len(next(iter(cols.values()))) if cols else 0))
        self._frame: pd.DataFrame | None = None

    def __len__(self) -> int:  # rows, as len(DataFrame)
        return self.n

    def __contains__(self, name: object) -> bool:
        return name in self._cols

    def __getitem__(self, name: str) -> np.ndarray:
        return self._cols[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._cols)

    @property
    def names(self) -> list[str]:
        return list(self._cols)

    def frame(self) -> pd.DataFrame:
        if self._frame is None:
            self._frame = pd.DataFrame(self._cols) if self._cols else pd.DataFrame()
        return self._frame


def columns_of(traces: Any) -> Columns:
    """The columns of a DataFrame (views of its arrays), a Columns as it is, or of an object
    with a LazyFrame ``traces`` (what it holds, without building a DataFrame)."""
    held = getattr(traces, "__dict__", {}).get(LazyFrame.KEY) if not isinstance(
        traces, (pd.DataFrame, Columns)) else traces
    if held is not None:
        traces = held
    if isinstance(traces, Columns):
        return traces
    if traces is None:
        return Columns({}, 0)
    df = traces
    return Columns({str(c): df[c].to_numpy() for c in df.columns}, len(df))


class LazyFrame:
    """The ``traces`` attribute: set to a DataFrame or a :class:`Columns`; reads as a DataFrame
    (a Columns' frame, built on the first read). A dataclass field with no default."""

    KEY = "_traces_held"

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        if obj is None:
            raise AttributeError("traces")  # a dataclass field without a default
        v = obj.__dict__.get(self.KEY)
        return v.frame() if isinstance(v, Columns) else v

    def __set__(self, obj: Any, value: Any) -> None:
        obj.__dict__[self.KEY] = value
