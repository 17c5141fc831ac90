"""Time: stamp diagnostics per topic, and a synchronised view of a stream on a time grid.

Diagnostics are computed on the stamps in log-time (receive) order, which is the order a live
system saw them:
- out_of_order: a stamp smaller than the one before it;
- duplicates: a stamp equal to the one before it;
- gaps: a forward step longer than ``GAP_FACTOR`` times the nominal period (the larger of
  the median step and the mean step without jumps) (a dropout) but shorter
  than a jump;
- jumps: a step, either way, of at least ``JUMP_S`` seconds and more than ``JUMP_FACTOR``
  median steps (a clock reset or a recording pause).

Sampling (LOG_FORMAT.md "Time"): zero-order hold takes the newest sample with stamp <= t; linear
interpolation interpolates vectors linearly and attitudes along the geodesic (slerp), and holds
the last sample past the end. Before the first sample nothing is known: ``valid`` is False there
and the values are NaN.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, TypeVar

import numpy as np

GAP_FACTOR = 3.0
JUMP_S = 1.0
JUMP_FACTOR = 20.0


@dataclass
class StampDiagnostics:
    """Stamp problems of one topic. Times in seconds."""

    count: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    gaps: int = 0
    jumps: int = 0
    median_dt_s: float = float("nan")
    max_gap_s: float = 0.0
    source: str = "header"  # "header" | "px4" | "log"

    @property
    def problems(self) -> int:
        return self.out_of_order + self.duplicates + self.gaps + self.jumps

    def summary(self) -> str:
        """Short text: "ok" or e.g. "3 out-of-order, 1 gap (max 0.52 s)"."""
        parts = []
        if self.out_of_order:
            parts.append(f"{self.out_of_order} out-of-order")
        if self.duplicates:
            parts.append(f"{self.duplicates} duplicate{'s' if self.duplicates > 1 else ''}")
        if self.gaps:
            parts.append(f"{self.gaps} gap{'s' if self.gaps > 1 else ''}"
                         f" (max {self.max_gap_s:.3g} s)")
        if self.jumps:
            parts.append(f"{self.jumps} jump{'s' if self.jumps > 1 else ''}")
        return ", ".join(parts) if parts else "ok"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["problems"] = self.problems
        if not np.isfinite(d["median_dt_s"]):
            d["median_dt_s"] = None
        return d


def diagnose(stamps_ns: np.ndarray, source: str = "header") -> StampDiagnostics:
    """Count stamp problems in ``stamps_ns`` (int64, in receive order)."""
    t = np.asarray(stamps_ns, dtype=np.int64)
    d = StampDiagnostics(count=int(t.size), source=source)
    if t.size < 2:
        return d
    dt = np.diff(t)
    fwd = dt[dt > 0]
    med = float(np.median(fwd)) if fwd.size else 0.0
    d.median_dt_s = med * 1e-9
    # the nominal period: the median step, or the mean step when several publishers interleave
    # on one topic (then the median step is the tiny offset between them)
    jump_ns = max(JUMP_S * 1e9, JUMP_FACTOR * med)
    steady = dt[(dt >= 0) & (dt < jump_ns)]
    if steady.size:
        med = max(med, float(steady.mean()))
        jump_ns = max(JUMP_S * 1e9, JUMP_FACTOR * med)
    is_jump = np.abs(dt) >= jump_ns
    d.jumps = int(np.count_nonzero(is_jump))
    d.out_of_order = int(np.count_nonzero((dt < 0) & ~is_jump))
    d.duplicates = int(np.count_nonzero(dt == 0))
    is_gap = (dt > GAP_FACTOR * med) & ~is_jump if med > 0 else np.zeros(dt.shape, bool)
    d.gaps = int(np.count_nonzero(is_gap))
    if d.gaps:
        d.max_gap_s = float(dt[is_gap].max()) * 1e-9
    return d


# -----------------------------------------------------------------------------------------------
# rotations, vectorised (geometry.so3's log/quat helpers loop in Python; a grid can be long)


def rotmat_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions [w, x, y, z], w >= 0."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    # the four candidate squared components; the largest is computed without cancellation
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    k = np.argmax(cand, axis=1)
    s = np.sqrt(np.maximum(cand[np.arange(len(k)), k], 1e-300)) * 2.0  # 4 |q_k|
    q = np.empty((R.shape[0], 4))
    r21, r12 = R[:, 2, 1], R[:, 1, 2]
    r02, r20 = R[:, 0, 2], R[:, 2, 0]
    r10, r01 = R[:, 1, 0], R[:, 0, 1]
    rows = [
        (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s),
        ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s),
        ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s),
        ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s),
    ]
    for j, comps in enumerate(rows):
        sel = k == j
        for c in range(4):
            q[sel, c] = comps[c][sel]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q


def quat_wxyz_to_rotmat(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions [w, x, y, z] (normalised here) -> (N, 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def slerp_rotmats(R0: np.ndarray, R1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Geodesic interpolation between (N,3,3) stacks, u in [0, 1]: R0 exp(u log(R0^T R1))."""
    q0 = rotmat_to_quat_wxyz(R0)
    q1 = rotmat_to_quat_wxyz(R1)
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)  # shortest arc
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    a = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    b = np.where(small, u, np.sin(u * theta) / safe)
    return quat_wxyz_to_rotmat(a[:, None] * q0 + b[:, None] * q1)


S = TypeVar("S")


@dataclass(frozen=True)
class Sampled:
    """A stream sampled on a grid: ``stream`` (same class, ``stamp_ns`` = the grid),
    ``valid`` (False before the first sample), ``index`` (the ZOH source sample, -1 if none) and
    ``age_s`` (grid time minus the stamp of the held sample; NaN where invalid)."""

    stream: Any
    valid: np.ndarray
    index: np.ndarray
    age_s: np.ndarray


def sample(stream: S, t_ns: np.ndarray, mode: str = "zoh") -> Sampled:
    """Sample ``stream`` at grid times ``t_ns`` (int64 ns, any order).

    mode "zoh": newest sample with stamp <= t (LOG_FORMAT.md "Time"; duplicated stamps resolve
    to the last one received). mode "linear": linear in vectors, slerp in rotation fields
    (``R``), between the samples bracketing t; the last sample is held after the end.
    """
    if mode not in ("zoh", "linear"):
        raise ValueError(f"mode must be 'zoh' or 'linear', got {mode!r}")
    st: Any = stream
    t = np.asarray(t_ns, dtype=np.int64)
    stamps = np.asarray(st.stamp_ns, dtype=np.int64)
    n = stamps.shape[0]
    idx = np.searchsorted(stamps, t, side="right") - 1
    valid = idx >= 0
    safe = np.clip(idx, 0, max(n - 1, 0))
    out: dict[str, Any] = {}
    nxt = np.minimum(safe + 1, n - 1) if n else safe
    if mode == "linear" and n >= 2:
        t0 = stamps[safe]
        t1 = stamps[nxt]
        span = (t1 - t0).astype(float)
        u = np.where((span > 0) & valid, (t - t0) / np.where(span > 0, span, 1.0), 0.0)
        u = np.clip(u, 0.0, 1.0)
    else:
        u = None
    for name in st.data_fields():
        arr = getattr(st, name)
        if n == 0:
            shape = (t.shape[0],) + arr.shape[1:]
            out[name] = (np.full(shape, np.nan) if arr.dtype.kind == "f"
                         else np.zeros(shape, arr.dtype))
            continue
        a0 = arr[safe]
        if u is not None and arr.dtype.kind == "f":
            a1 = arr[nxt]
            if name == "R":
                val = slerp_rotmats(a0, a1, u)
            else:
                uu = u.reshape((-1,) + (1,) * (arr.ndim - 1))
                val = a0 + uu * (a1 - a0)
        else:
            val = a0.copy()
        if val.dtype.kind == "f":
            val[~valid] = np.nan
        out[name] = val
    log_ns = st.log_ns[safe] if n else np.zeros(t.shape, np.int64)
    header_ns = st.header_ns[safe] if n else np.zeros(t.shape, np.int64)
    res = replace(st, stamp_ns=t.copy(), log_ns=log_ns, header_ns=header_ns, **out)
    age = np.where(valid, (t - (stamps[safe] if n else t)) * 1e-9, np.nan)
    return Sampled(stream=res, valid=valid, index=np.where(valid, idx, -1), age_s=age)
