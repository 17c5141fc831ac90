"""The baseline re-flight's agreement with the logged flight (whatif.json ``fidelity``): the
recorded mocap positions and attitudes at the command stamps, and the RMSE, the largest
distance and the departure time of the re-flown trajectory from them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadlog.whatif.columns import columns_of
from quadlog.whatif.reflight import Reflight

#: the fidelity's departure threshold: the first time the baseline re-flight is this far from
#: the logged position [m]
DEPARTURE_M = 0.05


def _R_at(ns_src: np.ndarray, R_src: np.ndarray, ns: np.ndarray) -> np.ndarray:
    """Attitudes at ``ns`` by element-wise linear interpolation re-projected onto SO(3) (SVD);
    NaN outside the sampled span. Samples with a non-finite attitude (a pose stream whose
    orientation is missing there, e.g. a ULog's local position) are left out."""
    ok = np.isfinite(np.asarray(R_src).reshape(len(R_src), -1)).all(axis=1)
    if int(ok.sum()) < 2:
        return np.full((len(ns), 3, 3), np.nan)
    ns_src, R_src = np.asarray(ns_src)[ok], np.asarray(R_src)[ok]
    x = (ns_src - ns_src[0]) * 1e-9
    q = (ns - ns_src[0]) * 1e-9
    M = np.stack([np.interp(q, x, R_src.reshape(-1, 9)[:, i]) for i in range(9)], axis=1)
    U, _, Vt = np.linalg.svd(M.reshape(-1, 3, 3))
    D = np.ones((len(q), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    R = (U * D[:, None, :]) @ Vt
    R[(q < x[0]) | (q > x[-1])] = np.nan
    return R


#: the fidelity needs at least this much of the flight compared [s]
FIDELITY_MIN_S = 1.0
#: what the fidelity is measured against, when the log's mocap is (the default)
RAW_MOCAP = ("the recorded mocap positions of the vehicle, interpolated at the command "
             "stamps")


def fidelity(base: Reflight, p_log: np.ndarray | None, R_log: np.ndarray | None,
             stamps_ns: np.ndarray, threshold_m: float = DEPARTURE_M,
             reference: str = RAW_MOCAP) -> dict[str, Any]:
    """How closely the baseline re-flight reproduces the logged flight: position RMSE [m] and
    max, attitude RMSE [rad] (geodesic angle between the re-flown and the logged attitude),
    and ``departure_t_s``, the first time [s] the re-flown position is more than
    ``threshold_m`` from the logged one (None: it never departs). ``trusted_until_s``: the
    departure time, else the end of the compared span. ``p_log``: the recorded positions at
    ``stamps_ns`` (the raw mocap, never the reconstruction's own smoothed track), described
    by ``reference``.

    ``status`` "n/a" with the reason in ``note``, and no number, when the baseline diverged
    (its figures up to the divergence describe a re-flight that left the logged one) or less
    than FIDELITY_MIN_S was compared (one row of a run that stopped at once read 0 m)."""
    tr = columns_of(base)  # the arrays, no DataFrame built
    out: dict[str, Any] = {"status": "n/a", "position_rmse_m": None, "position_max_m": None,
                           "attitude_rmse_rad": None, "departure_t_s": None,
                           "departure_threshold_m": threshold_m, "trusted_until_s": None,
                           "compared_s": None, "n_compared": 0, "reference": reference}
    if base.status == "diverged":
        out["note"] = (f"n/a: the baseline re-flight diverged at t = "
                       f"{base.diverged_t_s:.2f} s")
        return out
    if not len(tr) or p_log is None:
        out["note"] = "n/a: nothing to compare (no re-flown rows or no logged trajectory)"
        return out
    idx = np.searchsorted(stamps_ns, np.asarray(tr["stamp_ns"]))
    t = np.asarray(tr["t_s"], dtype=float)
    p = np.column_stack([np.asarray(tr[f"p_vehicle_{a}"], dtype=float) for a in "xyz"])
    d = np.linalg.norm(p - np.asarray(p_log)[idx], axis=1)
    ok = np.isfinite(d)
    if not ok.any():
        out["note"] = "n/a: no logged position at the re-flown stamps"
        return out
    compared = float(t[ok][-1] - t[ok][0])
    out["n_compared"] = int(ok.sum())
    out["compared_s"] = compared
    if compared < FIDELITY_MIN_S:
        out["note"] = (f"n/a: {compared:.2f} s compared, less than {FIDELITY_MIN_S:g} s")
        return out
    out["status"] = "ok"
    out["position_rmse_m"] = math.sqrt(float(np.mean(d[ok] ** 2)))
    out["position_max_m"] = float(d[ok].max())
    far = np.flatnonzero(ok & (d > threshold_m))
    out["departure_t_s"] = float(t[far[0]]) if far.size else None
    out["trusted_until_s"] = out["departure_t_s"] if far.size else float(t[ok][-1])
    if R_log is not None:
        out["attitude_reference"] = ("the logged mocap attitude, interpolated at the command "
                                     "stamps: attitude motion faster than half the mocap rate "
                                     "is not resolved and counts in attitude_rmse_rad")
        R = np.column_stack([np.asarray(tr[f"R_{i}{j}"], dtype=float) for i in range(3)
                             for j in range(3)])
        Rl = np.asarray(R_log)[idx].reshape(-1, 9)
        # trace(R_log^T R) = sum of the element-wise products
        c = np.clip((np.sum(Rl * R, axis=1) - 1.0) / 2.0, -1.0, 1.0)
        ang = np.arccos(c)
        ok2 = np.isfinite(ang)
        if ok2.any():
            out["attitude_rmse_rad"] = math.sqrt(float(np.mean(ang[ok2] ** 2)))
    return out


def recorded_positions(ns_src: np.ndarray, p_src: np.ndarray, ns: np.ndarray,
                       offset_s: float = 0.0) -> np.ndarray:
    """(N, 3) the recorded positions at ``ns``: linear between the raw samples (stamps minus
    the mocap clock offset removed), NaN outside their span and where a sample is not
    finite."""
    o = np.argsort(np.asarray(ns_src), kind="stable")
    ns_src, p_src = np.asarray(ns_src)[o], np.asarray(p_src, dtype=float)[o]
    ok = np.isfinite(p_src).all(axis=1)
    ns_src, p_src = ns_src[ok], p_src[ok]
    out = np.full((len(ns), 3), np.nan)
    if len(ns_src) < 2:
        return out
    x = (ns_src - ns_src[0]) * 1e-9 - offset_s
    q = (np.asarray(ns) - ns_src[0]) * 1e-9
    inside = (q >= x[0]) & (q <= x[-1])
    for i in range(3):
        out[inside, i] = np.interp(q[inside], x, p_src[:, i])
    return out

