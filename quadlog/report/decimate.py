"""Decimation for drawing: min/max per bin (every extreme kept), the mean/min/max envelope,
intervals of a mask, and the base64 packing of the embedded series."""

from __future__ import annotations

import base64
import math

import numpy as np


def intervals(t: np.ndarray, mask: np.ndarray, *, max_count: int = 300
              ) -> list[tuple[float, float]]:
    """[start, end] times where ``mask`` is true (NaN = false); an interval ends at the first
    false sample after it. Neighbours are merged (the gap doubled) until at most ``max_count``
    remain: a chart cannot show more."""
    m = np.asarray(mask, dtype=float)
    m = np.where(np.isfinite(m), m, 0.0) > 0.5
    if len(m) == 0 or not m.any():
        return []
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    t_end = t[np.minimum(ends, len(t) - 1)]
    spans = list(zip(t[starts].tolist(), t_end.tolist(), strict=True))
    span = float(t[-1] - t[0]) if len(t) > 1 else 1.0
    gap = span / 2000.0
    while True:
        merged: list[tuple[float, float]] = []
        for a, b in spans:
            if merged and a - merged[-1][1] <= gap:
                merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
            else:
                merged.append((a, b))
        if len(merged) <= max_count:
            return merged
        gap *= 2.0
        spans = merged


def bins_for(n: int, bins: int) -> tuple[int, int]:
    """(bin width, number of bins) of ``n`` samples in at most ``bins`` bins."""
    w = max(1, math.ceil(n / max(bins, 1)))
    return w, math.ceil(n / w)


def minmax_grid(t: np.ndarray, w: int) -> np.ndarray:
    """The x of :func:`minmax`: each bin's first and last sample time."""
    n = len(t)
    nb = math.ceil(n / w)
    start = np.arange(nb) * w
    end = np.minimum(start + w - 1, n - 1)
    return np.stack([t[start], t[end]], axis=1).ravel()


def _binned(y: np.ndarray, w: int) -> np.ndarray:
    n = len(y)
    nb = math.ceil(n / w)
    return np.concatenate([y.astype(np.float64, copy=False),
                           np.full(nb * w - n, np.nan)]).reshape(nb, w)


def minmax(y: np.ndarray, w: int) -> np.ndarray:
    """Min/max decimation on :func:`minmax_grid`: two values per bin of ``w`` samples, its
    smallest and largest finite value in the order they occur (NaN for an all-NaN bin, so the
    line breaks there). Every extreme of ``y`` is kept."""
    yp = _binned(y, w)
    finite = np.isfinite(yp)
    lo = np.where(finite, yp, np.inf).argmin(axis=1)
    hi = np.where(finite, yp, -np.inf).argmax(axis=1)
    rows = np.arange(len(yp))
    first = yp[rows, np.minimum(lo, hi)]
    second = yp[rows, np.maximum(lo, hi)]
    out = np.stack([first, second], axis=1)
    out[~finite.any(axis=1)] = np.nan
    return out.ravel()


def envelope(y: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, min, max) per bin, each repeated twice to sit on :func:`minmax_grid`."""
    yp = _binned(y, w)
    finite = np.isfinite(yp)
    cnt = finite.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(finite, yp, 0.0).sum(axis=1) / cnt
    lo = np.where(finite, yp, np.inf).min(axis=1)
    hi = np.where(finite, yp, -np.inf).max(axis=1)
    none = cnt == 0
    mean[none] = lo[none] = hi[none] = np.nan
    return tuple(np.repeat(a, 2) for a in (mean, lo, hi))  # type: ignore[return-value]


def b64(a: np.ndarray, dtype: str = "<f4") -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")

