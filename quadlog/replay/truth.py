"""The replay's truth columns (docs/INTERFACES.md "Traces"): clearance on the estimate and on
truth, s and e_v from truth or mocap, the bodies' positions, eta_f (logged by the simulator, or
reconstructed from mocap by (7)) and the observer error ||eta_hat - eta_f||.

:class:`Truth` reads the truth streams once; :meth:`Truth.columns` then computes the columns
for any consecutive run of trace rows, so that the replay can add them a block of rows at a
time while it runs (memory flat in the log's length). Every column is a function of its own
row, except the reconstruction of eta_f from mocap, whose centred window (ETA_F_WINDOW_S) needs
the rows within half a window on either side: ``halo_s`` says how much context a block needs
(the trace sink, quadlog.replay.sink, hands it over).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadlog.config import Config
from quadlog.replay import sources as src

#: centred window of the derivative that turns mocap s into e_v [s]
MOCAP_DIFF_WINDOW_S = 0.05
#: centred window of the eta_f reconstruction from mocap (7) [s]
ETA_F_WINDOW_S = 0.2

_R_COLS = [f"R_{i}{j}" for i in range(3) for j in range(3)]

#: the columns :meth:`Truth.columns` adds, in trace order
NAMES = (["clearance_m"] + [f"{v}_{a}" for v in ("s_true", "e_v_true", "p_vehicle", "p_target")
                            for a in "xyz"]
         + ["clearance_true_m"] + [f"eta_f_true_{a}" for a in "xyz"] + ["e_eta_norm"]
         + [f"{v}_{a}" for v in ("q_vehicle", "q_target") for a in "xyzw"])


def nan_columns(n: int) -> dict[str, np.ndarray]:
    """The truth columns for ``n`` rows where they could not be computed."""
    return {k: np.full(n, np.nan) for k in NAMES}


def _stamps(stream: Any, which: str) -> np.ndarray:
    return np.asarray(stream.log_ns if which == "log" else stream.stamp_ns, dtype=np.int64)


def attitude_quats(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) attitudes -> (N, 4) quaternions xyzw, sign-continuous along the series (q and
    -q are one attitude; the flips make the linear interpolation between neighbours take the
    short way). A non-finite matrix gives a NaN row and does not break the continuity."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    q = np.full((len(R), 4), np.nan)
    ok = np.isfinite(R).all(axis=(1, 2))
    if ok.any():
        from quadlog.geometry.so3 import matrix_to_quat_xyzw

        qo = np.asarray(matrix_to_quat_xyzw(R[ok])).reshape(-1, 4)
        if len(qo) > 1:
            d = np.einsum("ij,ij->i", qo[1:], qo[:-1])
            qo[1:] *= np.cumprod(np.where(d < 0, -1.0, 1.0))[:, None]
        q[ok] = qo
    return q


def interp(t_ns: np.ndarray, base: int, x_ns: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Linear interpolation of (N, k) samples to t_ns; NaN outside the sampled span. Times are
    taken relative to ``base`` [ns] (a fixed stamp, so that a block of rows gets the values
    the whole series would).

    Only the samples from the last one before min(t_ns) to the first one after max(t_ns) take
    part (a block of rows reads a block of samples, not the stream: memory flat in the log's
    length). A query's value depends only on its two bracketing samples, which are among
    them, so the values are the whole stream's, bit for bit."""
    x_ns = np.asarray(x_ns)
    if t_ns.size and x_ns.size:
        lo = max(int(np.searchsorted(x_ns, t_ns.min(), side="left")) - 1, 0)
        hi = int(np.searchsorted(x_ns, t_ns.max(), side="right")) + 1
    else:
        lo, hi = 0, x_ns.size
    first, last = ((x_ns[[0, -1]] - base) * 1e-9).tolist() if x_ns.size else (0.0, 0.0)
    tx = (x_ns[lo:hi] - base) * 1e-9
    xs = x[lo:hi]
    tq = (t_ns - base) * 1e-9
    out = np.stack([np.interp(tq, tx, xs[:, i]) for i in range(x.shape[1])], axis=1)
    outside = (tq < first) | (tq > last)
    out[outside] = np.nan
    return out


def _att(stream: Any) -> np.ndarray:
    """A pose stream's attitudes (N, 3, 3); NaN where the stream has none."""
    n = len(np.asarray(stream.p))
    R = getattr(stream, "R", None)
    R = None if R is None else np.asarray(R, dtype=float)
    return R if R is not None and R.shape == (n, 3, 3) else np.full((n, 3, 3), np.nan)


def _quat_pair(ns: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(stamps, quaternions) of the finite attitudes of a pose stream; None without any."""
    q = attitude_quats(R)
    ok = np.isfinite(q).all(axis=1)
    return (ns[ok], q[ok]) if ok.any() else None


class Truth:
    """Truth streams of one replay and the columns they give.

    Args:
        reads: anything with ``read(role, stamps=...)`` (the Log, or the replay's _Streams).
        roles: the log's roles; cfg: the replay's config; which: "header" | "log" stamps.
        base_ns: the time base of the interpolation (the replay grid's first stamp).
        has_cmd: the traces carry the logged thrust ``f_log`` (else eta_f is reconstructed
            with the recomputed ``f``, and a warning says so).
        mocap_offset_s: the mocap clock's offset removed from the mocap stamps (a sample
            stamped s was taken at s - offset; quadlog.replay.clock decides it by the
            what-if's rule); the simulator's truth is never shifted.
    """

    def __init__(self, reads: Any, roles: dict[str, str], cfg: Config, which: str,
                 base_ns: int, has_cmd: bool, mocap_offset_s: float = 0.0) -> None:
        self.gamma = cfg.requirements.gamma_m  # clearance above the required gamma
        self.m, self.g = cfg.vehicle.m, cfg.vehicle.g
        self.base = int(base_ns)
        self.warnings: list[str] = []
        #: (stamps, p_vehicle, p_target, s, e_v) as (stamp, values) pairs per quantity; the
        #: bodies' attitudes as quaternions (q_vehicle, q_target: replay.mcap's /tf)
        self._pv = self._pt = self._s = self._ev = None
        self._qv: tuple[np.ndarray, np.ndarray] | None = None
        self._qt: tuple[np.ndarray, np.ndarray] | None = None
        self._eta: tuple[np.ndarray, np.ndarray] | None = None
        self.eta_src: str | None = None
        self.f_col = "f_log" if has_cmd else "f"
        if "truth_vehicle" in roles and "truth_target" in roles:
            tv = reads.read("truth_vehicle", stamps=which)
            tt = reads.read("truth_target", stamps=which)
            vns, vp, vv, vR, _ = src.sorted_stream(_stamps(tv, which), tv.p, tv.v, _att(tv))
            tns, tp, tvv, tR, _ = src.sorted_stream(_stamps(tt, which), tt.p, tt.v, _att(tt))
            self._pv, self._pt = (vns, vp), (tns, tp)
            self._qv, self._qt = _quat_pair(vns, vR), _quat_pair(tns, tR)
            self._vv, self._tv = (vns, vv), (tns, tvv)
            self._mode: str | None = "truth"
        elif "mocap_vehicle" in roles and "mocap_target" in roles:
            pv = reads.read("mocap_vehicle", stamps=which)
            pt = reads.read("mocap_target", stamps=which)
            shift = int(round(mocap_offset_s * 1e9))
            sv, st = _stamps(pv, which) - shift, _stamps(pt, which) - shift
            ns, s, e_v = src.mocap_relative(sv, pv.p, st, pt.p, MOCAP_DIFF_WINDOW_S)
            self._s, self._ev = (ns, s), (ns, np.nan_to_num(e_v))
            vns, vp, vR, _ = src.sorted_stream(sv, pv.p, _att(pv))
            tns, tp, tR, _ = src.sorted_stream(st, pt.p, _att(pt))
            okv, okt = np.isfinite(vp).all(axis=1), np.isfinite(tp).all(axis=1)
            # non-finite mocap samples are dropped one by one (mocap_relative), here too
            self._pv, self._pt = (vns[okv], vp[okv]), (tns[okt], tp[okt])
            self._qv, self._qt = _quat_pair(vns[okv], vR[okv]), _quat_pair(tns[okt], tR[okt])
            self._mode = "mocap"
        else:
            self._mode = None
            self.warnings.append("no mocap of both vehicle and target: truth figures (true "
                                 "clearance, vision error, true tracking error) are null")
        if "truth_eta_f" in roles:
            te = reads.read("truth_eta_f", stamps=which)
            ens, ev, _ = src.sorted_stream(_stamps(te, which), te.v)
            self._eta = (ens, np.asarray(ev, dtype=float))
            self.eta_src = "truth"
        elif self._mode is not None:
            self.eta_src = "mocap"
            if not has_cmd:
                self.warnings.append("eta_f reconstructed with the recomputed thrust (the log "
                                     "has no applied commands)")
        else:
            self.warnings.append("no eta_f reference (neither /sim/eta_f nor mocap of both "
                                 "bodies): observer bound figures are null")

    @property
    def mode(self) -> str | None:
        """Where the truth columns come from: "truth" (the simulator's), "mocap", or None."""
        return self._mode

    @property
    def halo_s(self) -> float:
        """Context [s] a block of rows needs on either side for its columns to be those of
        the whole series (the eta_f reconstruction's window; 0 when not reconstructing)."""
        return ETA_F_WINDOW_S if self.eta_src == "mocap" else 0.0

    def columns(self, tr: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The truth columns for the trace rows ``tr`` ({column: array}, consecutive rows,
        with at least stamp_ns, t_s, s_*, R_*, eta_hat_* and f_log or f), in trace order."""
        t_ns = np.asarray(tr["stamp_ns"], dtype=np.int64)
        n = len(t_ns)
        out: dict[str, np.ndarray] = {}
        out["clearance_m"] = (np.abs(np.asarray(tr["s_z"], dtype=float)) - self.gamma
                              if n else np.zeros(0))
        b = self.base

        def at(pair: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
            return None if pair is None or not n else interp(t_ns, b, pair[0], pair[1])

        p_v, p_t = at(self._pv), at(self._pt)
        s_true = e_v_true = None
        if self._mode == "truth":
            v_v, v_t = at(self._vv), at(self._tv)
            if p_v is not None and p_t is not None and v_v is not None and v_t is not None:
                s_true, e_v_true = p_v - p_t, v_v - v_t  # else no rows: all are None
        elif self._mode == "mocap":
            s_true, e_v_true = at(self._s), at(self._ev)
        nan3 = np.full((n, 3), np.nan)
        for name, arr in (("s_true", s_true), ("e_v_true", e_v_true), ("p_vehicle", p_v),
                          ("p_target", p_t)):
            a = nan3 if arr is None else arr
            for i, ax in enumerate("xyz"):
                out[f"{name}_{ax}"] = a[:, i]
        out["clearance_true_m"] = (np.abs(s_true[:, 2]) - self.gamma) if s_true is not None \
            else np.full(n, np.nan)
        eta = None
        if n and self._eta is not None:
            ens, ev = self._eta
            # linear interpolation between the simulator's instants (a ZOH lags eta_f by up to
            # one truth period: 0.036 m/s^2, 7 % of the steady bound, at 100 Hz)
            eta = interp(t_ns, b, ens, ev)
        elif n and self.eta_src == "mocap" and e_v_true is not None:
            from quadlog.metrics.observer import reconstruct_eta_f

            R = np.column_stack([np.asarray(tr[c], dtype=float) for c in _R_COLS])
            eta = reconstruct_eta_f(np.asarray(tr["t_s"], dtype=float), e_v_true,
                                    np.asarray(tr[self.f_col], dtype=float),
                                    R.reshape(-1, 3, 3), self.m, self.g, ETA_F_WINDOW_S)
        a = nan3 if eta is None else eta
        for i, ax in enumerate("xyz"):
            out[f"eta_f_true_{ax}"] = a[:, i]
        if eta is not None and "eta_hat_x" in tr:
            eh = np.column_stack([np.asarray(tr[f"eta_hat_{c}"], dtype=float) for c in "xyz"])
            out["e_eta_norm"] = np.linalg.norm(eh - eta, axis=1)
        else:
            out["e_eta_norm"] = np.full(n, np.nan)
        for name, pair in (("q_vehicle", self._qv), ("q_target", self._qt)):
            q = at(pair)
            if q is None:
                q = np.full((n, 4), np.nan)
            else:  # the linear interpolation between two unit quaternions, normalised
                q = q / np.linalg.norm(q, axis=1, keepdims=True)
            for i, ax in enumerate("xyzw"):
                out[f"{name}_{ax}"] = q[:, i]
        return out
