"""IMU stamps put back on the sensor's regular clock (docs/equations.md, "What-if
reconstruction"): a driver stamps samples late by a varying latency; when they sit on a
regular grid the times are taken from it."""

from __future__ import annotations

import numpy as np

#: IMU stamps are put back on a regular clock when their jitter about it is below this share
#: of the period (and no two samples fall on one tick)
REGULAR_MAX_JITTER = 0.2
#: the block [s] over which the regular clock's slow drift against the log's is followed
REGULAR_BLOCK_S = 1.0
#: the percentile of the stamps' residual about the regular clock taken as zero latency
#: (header stamps are when a sample was taken plus a driver's latency, which is >= 0)
REGULAR_LATENCY_PCT = 2.0


def regular_stamps(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float | None]:
    """(sample times, kept, jitter std [s] or None): an IMU samples on its own regular clock
    and a driver stamps the samples late by a varying latency. When the stamps sit on a regular
    grid t = a + T n_k (n_k whole, gaps allowed) to within REGULAR_MAX_JITTER T, the times are
    put back on it: a + T n_k plus the low percentile REGULAR_LATENCY_PCT of the residual per
    block of REGULAR_BLOCK_S (the stamp of the least delayed samples: latency ~ 0), which also
    follows a slow drift of the two clocks. Samples whose tick is
    ambiguous (a latency beyond half a period puts two on one tick) are dropped (``kept``
    False; at most 1 %). Else the stamps are unchanged (None)."""
    keep = np.ones(len(t), dtype=bool)
    if len(t) < 50:
        return t, keep, None
    T = float(np.median(np.diff(t)))
    if not T > 0:
        return t, keep, None
    # the period from long baselines (the median over k of (t_k+m - t_k) over the ticks
    # between them, a drop counted as two), then the ticks from the phase of t/T, followed
    # block by block (unwrapped) so that a period a little off does not slip a tick, and the
    # clock (a, T) by least squares on them
    m_ = min(100, len(t) // 4)
    inc = np.maximum(1, np.round(np.diff(t) / T))  # ticks per step (2: a drop)
    cum = np.r_[0.0, np.cumsum(inc)]
    T = float(np.median((t[m_:] - t[:-m_]) / (cum[m_:] - cum[:-m_])))
    if not T > 0:
        return t, keep, None
    x = (t - t[0]) / T
    z = np.exp(2j * np.pi * (x - np.round(x)))
    nb = max(1, len(t) // 200)
    edges = np.linspace(0, len(t), nb + 1).astype(int)
    psi = np.unwrap([float(np.angle(np.mean(z[edges[i]:edges[i + 1]]))) for i in range(nb)])
    centres = np.array([0.5 * (edges[i] + edges[i + 1] - 1) for i in range(nb)])
    phase = np.interp(np.arange(len(t)), centres, psi) / (2 * np.pi)
    n = np.round(x - phase).astype(np.int64)
    bad = np.zeros(len(t), dtype=bool)
    clash = np.diff(n) <= 0
    bad[1:] |= clash
    bad[:-1] |= clash
    if float(np.mean(bad)) > 0.01:
        return t, keep, None
    keep = ~bad
    tk, nk = t[keep], n[keep].astype(float)
    A = np.column_stack([np.ones(len(nk)), nk])
    coef, *_ = np.linalg.lstsq(A, tk, rcond=None)
    grid = A @ coef
    r = tk - grid
    jit = float(1.4826 * np.median(np.abs(r - np.median(r))))
    if jit > REGULAR_MAX_JITTER * T or jit == 0.0:
        return t, np.ones(len(t), dtype=bool), None
    blk = np.floor((tk - tk[0]) / REGULAR_BLOCK_S).astype(np.int64)
    ub = np.unique(blk)
    centres = np.array([float(np.mean(tk[blk == b_])) for b_ in ub])
    lows = np.array([float(np.percentile(r[blk == b_], REGULAR_LATENCY_PCT)) for b_ in ub])
    slow = np.interp(tk, centres, lows)
    return grid + slow, keep, jit
