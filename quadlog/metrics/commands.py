"""Logged vs recomputed command comparison per channel (f, tau_x, tau_y, tau_z). Pure numpy.

Conventions: the error is ``recomputed - logged``, so ``bias > 0`` means the replayed controller
asks for more than the onboard one did. ``lag_s > 0`` means the logged command lags the
recomputed one: ``logged(t) ~ recomputed(t - lag_s)``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ChannelComparison:
    """Figures for one command channel; ``None`` where a figure is undefined."""

    n: int
    rmse: float | None
    max_abs: float | None
    bias: float | None
    corr: float | None
    lag_s: float | None
    first_divergence_s: float | None
    rel_rmse: float | None

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def _f(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    """Pearson correlation of two equal-length arrays; ``None`` when either is constant."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.size < 2:
        return None
    da = a - a.mean()
    db = b - b.mean()
    na = math.sqrt(float(da @ da))
    nb = math.sqrt(float(db @ db))
    # a constant signal (relative spread at round-off level) has no defined correlation
    scale = max(float(np.max(np.abs(a))), float(np.max(np.abs(b))), 1e-300)
    if na <= 1e-12 * scale * math.sqrt(a.size) or nb <= 1e-12 * scale * math.sqrt(b.size):
        return None
    return float(np.clip((da @ db) / (na * nb), -1.0, 1.0))


def best_lag(t_s: np.ndarray, logged: np.ndarray, recomputed: np.ndarray,
             max_lag_s: float) -> float | None:
    """The shift [s] within +-max_lag_s minimising the RMS of ``logged[i] - recomputed[i-k]``.

    The search is over whole samples of the (median) step, so the answer is a multiple of it;
    ties go to the smallest |shift|. ``None`` with fewer than 3 samples.
    """
    n = len(t_s)
    if n < 3:
        return None
    dt = float(np.median(np.diff(t_s)))
    if not (dt > 0):
        return None
    kmax = min(int(math.floor(max_lag_s / dt + 1e-9)), n // 2)
    best_k, best = 0, math.inf
    for k in sorted(range(-kmax, kmax + 1), key=abs):
        if k >= 0:
            d = logged[k:] - recomputed[: n - k]
        else:
            d = logged[: n + k] - recomputed[-k:]
        r = float(np.mean(d * d))
        if r < best * (1 - 1e-12):
            best_k, best = k, r
    return best_k * dt


def compare_channel(t_s: np.ndarray, logged: np.ndarray, recomputed: np.ndarray, *,
                    tol: float, max_lag_s: float) -> ChannelComparison:
    """Compare one channel sampled at the same stamps ``t_s`` [s].

    Steps where either value is not finite are left out. ``first_divergence_s`` is the first
    ``t_s`` at which ``|recomputed - logged| > tol`` (units of the channel), ``None`` if never.
    ``rel_rmse`` is the RMSE over the RMS of the logged channel (``None`` if that is zero and the
    RMSE is not).
    """
    t_s = np.asarray(t_s, dtype=float)
    logged = np.asarray(logged, dtype=float)
    recomputed = np.asarray(recomputed, dtype=float)
    ok = np.isfinite(logged) & np.isfinite(recomputed) & np.isfinite(t_s)
    t, a, b = t_s[ok], logged[ok], recomputed[ok]
    n = int(ok.sum())
    if n == 0:
        return ChannelComparison(0, None, None, None, None, None, None, None)
    err = b - a
    rmse = math.sqrt(float(np.mean(err * err)))
    rms_log = math.sqrt(float(np.mean(a * a)))
    if rms_log > 0:
        rel = rmse / rms_log
    else:
        rel = 0.0 if rmse == 0 else math.inf
    div = np.flatnonzero(np.abs(err) > tol)
    return ChannelComparison(
        n=n,
        rmse=rmse,
        max_abs=float(np.max(np.abs(err))),
        bias=float(np.mean(err)),
        corr=pearson(a, b),
        lag_s=best_lag(t, a, b, max_lag_s),
        first_divergence_s=float(t[div[0]]) if div.size else None,
        rel_rmse=_f(rel),
    )


def compare_commands(t_s: np.ndarray, f_log: np.ndarray, tau_log: np.ndarray, f: np.ndarray,
                     tau: np.ndarray, *, thrust_tol_N: float, torque_tol_Nm: float,
                     max_lag_s: float) -> dict:
    """The summary.json ``commands`` section (without ``present``) from aligned arrays.

    ``f_log``, ``f`` are thrust [N] (N,); ``tau_log``, ``tau`` torque [N m] (N, 3) body FRD.
    A log that carries no torque (``tau_log`` all NaN) is compared on its thrust: ``n_compared``
    counts the finite thrust pairs, the torque entries are None.
    """
    tau_log = np.asarray(tau_log, dtype=float).reshape(-1, 3)
    tau = np.asarray(tau, dtype=float).reshape(-1, 3)
    th = compare_channel(t_s, f_log, f, tol=thrust_tol_N, max_lag_s=max_lag_s)
    tq = [compare_channel(t_s, tau_log[:, i], tau[:, i], tol=torque_tol_Nm, max_lag_s=max_lag_s)
          for i in range(3)]
    ok = (np.isfinite(np.asarray(f_log, dtype=float)) & np.isfinite(np.asarray(f, dtype=float)))
    if np.isfinite(tau_log).any():
        ok &= np.all(np.isfinite(tau_log), axis=1) & np.all(np.isfinite(tau), axis=1)
    # else the log carries no torque (mavros AttitudeTarget: thrust and body rates): the
    # thrust is compared alone, the torque figures are None
    return {
        "n_compared": int(ok.sum()),
        "thrust": {"rmse_N": th.rmse, "max_abs_N": th.max_abs, "bias_N": th.bias,
                   "corr": th.corr, "lag_s": th.lag_s,
                   "first_divergence_s": th.first_divergence_s, "rel_rmse": th.rel_rmse},
        "torque": {"rmse_Nm": [c.rmse for c in tq], "max_abs_Nm": [c.max_abs for c in tq],
                   "bias_Nm": [c.bias for c in tq], "corr": [c.corr for c in tq],
                   "lag_s": [c.lag_s for c in tq],
                   "first_divergence_s": [c.first_divergence_s for c in tq],
                   "rel_rmse": [c.rel_rmse for c in tq]},
    }
