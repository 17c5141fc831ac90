"""The replay loop: one ControllerStack step per grid stamp (the log's command stamps, or a fixed
rate when the log has none).

Per step k at stamp t_k (integer ns):
- attitude R and body rates Omega from the IMU sample with the newest stamp <= t_k (ZOH,
  LOG_FORMAT.md "Time");
- s, e_v from the state source at t_k;
- dt_k = t_{k+1} - t_k, the period this step's integrator update covers (ERRATA "Discretisation
  for replay"); the last step reuses the previous dt;
- t = seconds since the first replayed step (the controller's time origin; M_b counts from it).

Steps whose inputs are not finite are skipped (counted, the controller is not stepped). A step
followed by a gap longer than ``max_dt_s`` is a time jump: its integrator update uses the
previous dt instead of integrating across the gap, and the controller is reset at the next step
(so the observer bound M_b restarts with it). Both are reported. If a step raises, the loop stops
and the rows computed so far are returned with the error, so that partial results are written.

With the compiled ControllerStack (the default; not the OSQP variant, whose QP runs in Python,
nor a stack that replaces its step) these steps run compiled (quadlog.replay.kloop) a block of
CHUNK_ROWS steps at a time: the IMU and held-state sample choices are found by searchsorted for
the block beforehand, and a source that is not a held stream (the onboard estimator of the
detections and vision sources) is asked for each step's state from Python. Other stacks are
stepped by the Python loop of :func:`run_loop`; both give the same rows (tests/
test_replay_compiled_loop.py).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from quadlog.controllers.stack import ControllerStack
from quadlog.replay.sources import StateAt

_R_NAMES = [f"R_{i}{j}" for i in range(3) for j in range(3)]


#: rows are packed into columns and handed to the sink every this many steps (Python rows
#: cost ~2 kB each, a packed row ~0.8 kB)
CHUNK_ROWS = 2048


_IN_COLS = (["stamp_ns", "t_s", "log_ns"] + [f"s_{a}" for a in "xyz"]
            + [f"e_v_{a}" for a in "xyz"] + _R_NAMES + [f"Omega_{a}" for a in "xyz"]
            + ["input_age_s", "vision_stale", "n_tags", "dt_s"])
_CMD_COLS = ["f_log", "tau_log_x", "tau_log_y", "tau_log_z"]


def _column(values: tuple[Any, ...]) -> np.ndarray:
    """One trace column from its per-step values (float, int, bool; str as object)."""
    if isinstance(values[0], str):
        return np.array(values, dtype=object)
    return np.array(values)


@dataclass
class LoopOutput:
    # the newest rows, not yet packed: inputs as flat lists (columns ``in_cols``), the
    # StepOutput.as_values() tuples (columns ROW_KEYS) beside them (as_row() dicts for a
    # stack whose outputs have no as_values)
    rows: list[list[Any]] = field(default_factory=list)
    out_rows: list[Any] = field(default_factory=list)
    in_cols: list[str] = field(default_factory=lambda: list(_IN_COLS))
    skipped: collections.Counter = field(default_factory=collections.Counter)
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    interrupted: bool = False
    t0_ns: int | None = None
    n_grid: int = 0
    #: where packed rows go (quadlog.replay.sink.TraceSink); None: kept in memory for frame()
    sink: Any = None
    _memory: Any = field(default=None, repr=False)
    _n_packed: int = 0

    def __post_init__(self) -> None:
        if self.sink is None:
            from quadlog.replay.sink import MemoryTraces, TraceSink

            self._memory = MemoryTraces(self.n_grid)
            self.sink = TraceSink(None, [self._memory])

    def pack(self) -> None:
        """Hand the buffered rows to the sink as columns (one array each; the first chunk
        fixes the dtypes). Column order: the inputs, the stack's outputs (``ROW_KEYS``), then
        the logged commands."""
        if not self.rows:
            return
        from quadlog.controllers.stack import ROW_KEYS

        cols: dict[str, Any] = {}
        ins = dict(zip(self.in_cols, zip(*self.rows, strict=True), strict=True))
        for name in self.in_cols:
            if name not in _CMD_COLS:
                cols[name] = _column(ins[name])
        if isinstance(self.out_rows[0], dict):  # a stack whose outputs have only as_row()
            outs = pd.DataFrame.from_records(self.out_rows)
            cols.update((name, outs[name].to_numpy()) for name in outs.columns)
        else:
            cols.update((k, _column(v)) for k, v in
                        zip(ROW_KEYS, zip(*self.out_rows, strict=True), strict=True))
        for name in _CMD_COLS:
            if name in ins:
                cols[name] = _column(ins[name])
        n = len(self.rows)
        self.rows = []
        self.out_rows = []
        self._n_packed += n
        self.sink.add(cols)

    @property
    def n_rows(self) -> int:
        return self._n_packed + len(self.rows)

    def frame(self) -> pd.DataFrame:
        """All rows as one DataFrame (the default in-memory sink only; empty when no step
        ran). No column is copied."""
        if self._memory is None:
            raise RuntimeError("the rows went to a sink; frame() needs the in-memory one")
        self.pack()
        self.sink.close()
        return self._memory.frame()


class Resync:
    """``--resync S``: every ``period_s`` seconds of replay time (from the first step, t = 0
    included) set the replayed stack's internal states z, x1-x3, V_T to the onboard
    controller's, as the log records them before each control step (the simulator's
    /sim/controller/state), so that the command comparison stays a k-step-ahead error over
    long inexact replays. ``stamps_ns`` (sorted) and ``states`` (n, 33: z, x1, x2, x3 row-major,
    V_T) come from the log. A step without a recorded state at its stamp waits for the next
    step that has one. ``n`` counts the resyncs done."""

    def __init__(self, period_s: float, stamps_ns: np.ndarray, states: np.ndarray) -> None:
        self.period_s = float(period_s)
        self.stamps = np.asarray(stamps_ns, dtype=np.int64)
        self.states = np.asarray(states, dtype=np.float64).reshape(-1, 33)
        self.next_t = 0.0
        self.n = 0
        self.times_s: list[float] = []

    def __call__(self, t_ns: int, t_s: float, stack: Any) -> None:
        """The schedule at step (t_ns, t_s) on ``stack`` (a ControllerStack: its state array),
        by the compiled loop's rule (quadlog.replay.kloop.resync_at)."""
        from quadlog.replay import kloop as _kl

        C = np.zeros(_kl.NC)
        self.put(C)
        if _kl.resync_at(self.stamps, self.states, C, int(t_ns), float(t_s), stack.S):
            self.take(C)
            self.times_s.append(t_s)

    def put(self, C: np.ndarray) -> None:
        """The schedule into the compiled loop's carry (quadlog.replay.kloop C_RS_*)."""
        from quadlog.replay import kloop as _kl

        C[_kl.C_RS_ON], C[_kl.C_RS_NEXT] = 1.0, self.next_t
        C[_kl.C_RS_PERIOD], C[_kl.C_RS_N] = self.period_s, float(self.n)

    def take(self, C: np.ndarray) -> None:
        """The schedule back from the compiled loop's carry."""
        from quadlog.replay import kloop as _kl

        self.next_t, self.n = float(C[_kl.C_RS_NEXT]), int(C[_kl.C_RS_N])


def _floats(x: Any) -> list[float]:
    return x if type(x) is list else x.tolist()


def _block_dts(grid_ns: np.ndarray, k: int, default_dt_s: float) -> list[float]:
    """dt of the steps k .. k+CHUNK_ROWS-1 [s]: to the next stamp; the last step reuses the
    one before (a single-step grid: ``default_dt_s``)."""
    n = grid_ns.size
    if n == 1:
        return [default_dt_s]
    d = (np.diff(grid_ns[k:k + CHUNK_ROWS + 1]) * 1e-9).tolist()
    if k + CHUNK_ROWS >= n:  # the block holding the last step
        d.append(d[-1] if d else (int(grid_ns[-1]) - int(grid_ns[-2])) * 1e-9)
    return d


def run_loop(grid_ns: np.ndarray, imu_ns: np.ndarray, imu_R: np.ndarray, imu_omega: np.ndarray,
             source: Any, stack: Any, *, max_dt_s: float, default_dt_s: float,
             grid_log_ns: np.ndarray | None = None, f_log: np.ndarray | None = None,
             tau_log: np.ndarray | None = None,
             progress: Callable[[int], None] | None = None,
             observer_drive: tuple[float, float] | None = None, sink: Any = None,
             on_block: Callable[[], None] | None = None,
             resync: Resync | None = None) -> LoopOutput:
    """Drive ``stack`` over ``grid_ns`` (sorted, unique int64 stamps). Returns the trace rows.

    ``f_log`` (N,) and ``tau_log`` (N, 3) are the logged commands at the grid stamps (copied
    into the rows as ``f_log``, ``tau_log_*``); ``grid_log_ns`` the log time of each grid
    stamp's input (kept as ``log_ns`` for the overlay).

    ``observer_drive=(m, alpha)`` drives the EEQ observer (13) with the command that was applied
    on board, U_applied = -(f_log/m) R e3, instead of the replayed U_c (ERRATA (13): the
    observer takes the applied command). Needed whenever the replay's inputs differ from the
    onboard ones: open loop, d(eta_hat)/dt = alpha (de_v/dt + b1 tanh(.) + b2 tanh(.)) does not
    depend on eta_hat, so any difference between replayed and onboard commands is integrated
    without bound. It is passed as ``ControllerStack.step(..., U_applied=U)`` (either scheme).

    ``resync`` (:class:`Resync`) sets the stack's states to the onboard ones on its schedule.

    ``on_block`` is called before each block of CHUNK_ROWS steps (the replay releases its
    file-backed input streams there, quadlog._spill). The per-step inputs are taken a block at
    a time, so that nothing of the grid's length is allocated here.
    """
    out = LoopOutput(n_grid=int(grid_ns.size), sink=sink)
    if f_log is not None:
        out.in_cols = list(_IN_COLS) + _CMD_COLS
    n = int(grid_ns.size)
    if n == 0:
        return out
    glog = grid_log_ns if grid_log_ns is not None else grid_ns
    f_all = np.asarray(f_log, dtype=float) if f_log is not None else None
    tau_all = np.asarray(tau_log, dtype=float) if f_log is not None else None
    if _compiled(stack):
        return _run_compiled(grid_ns, imu_ns, imu_R, imu_omega, source, stack, out,
                             max_dt_s=max_dt_s, default_dt_s=default_dt_s, glog=glog,
                             f_all=f_all, tau_all=tau_all, progress=progress,
                             observer_drive=observer_drive, on_block=on_block, resync=resync)
    f_l = tau_l = None
    need_reset = True
    last_dt = default_dt_s
    k = 0
    try:
        for k in range(n):
            j = k % CHUNK_ROWS
            if j == 0:
                # the next block's per-step values as Python numbers (indexing numpy arrays
                # per step costs more; a block at a time keeps memory flat)
                if on_block is not None:
                    on_block()
                blk = slice(k, k + CHUNK_ROWS)
                g_blk = grid_ns[blk]
                grid_l, dts_l, glog_l = (g_blk.tolist(), _block_dts(grid_ns, k, default_dt_s),
                                         glog[blk].tolist())
                idx_l = (np.searchsorted(imu_ns, g_blk, side="right") - 1).tolist()
                if f_all is not None and tau_all is not None:  # both or neither
                    f_l, tau_l = f_all[blk].tolist(), tau_all[blk].tolist()
            if progress is not None and k % 256 == 0:
                progress(k)
            t_ns = grid_l[j]
            dt = dts_l[j]
            jump = dt > max_dt_s
            dt_use = last_dt if jump else dt
            i = idx_l[j]
            if i < 0:
                out.skipped["no_imu_yet"] += 1
                continue
            st: StateAt | None = source.at(t_ns, dt)
            if st is None:
                out.skipped["no_state_yet"] += 1
                continue
            R = imu_R[i]
            s_l = _floats(st.s)
            ev_l = _floats(st.e_v)
            R_l = R.ravel().tolist()
            Om_l = imu_omega[i].tolist()
            # one finiteness test on the sum (NaN/inf anywhere makes it non-finite)
            if not math.isfinite(sum(s_l) + sum(ev_l) + sum(R_l) + sum(Om_l)):
                out.skipped["nan_steps"] += 1
                continue
            if out.t0_ns is None:
                out.t0_ns = t_ns
            t_s = (t_ns - out.t0_ns) * 1e-9
            if need_reset:
                stack.reset(s_l, ev_l, R_l, t=t_s)
                need_reset = False
            if resync is not None:
                resync(t_ns, t_s, stack)
            if observer_drive is not None and f_l is not None and math.isfinite(f_l[j]):
                # the observer (13) takes the command applied on board (ERRATA (13))
                U_app = -(f_l[j] / observer_drive[0]) * R[:, 2]
                so = stack.step(t_s, dt_use, s_l, ev_l, R_l, Om_l, U_applied=U_app)
            else:
                so = stack.step(t_s, dt_use, s_l, ev_l, R_l, Om_l)
            vals = [t_ns, t_s, glog_l[j], *s_l, *ev_l, *R_l, *Om_l, float(st.age_s),
                    bool(st.stale), int(st.n_tags), dt_use]
            if f_l is not None and tau_l is not None:  # both or neither
                vals.append(f_l[j])
                vals.extend(tau_l[j])
            out.rows.append(vals)
            out.out_rows.append(so.as_values() if hasattr(so, "as_values") else so.as_row())
            if len(out.rows) >= CHUNK_ROWS:
                out.pack()
            if jump:
                out.skipped["time_jumps"] += 1
                out.warnings.append(
                    f"time jump of {dt:.3f} s after t = {t_s:.3f} s (> max_dt_s "
                    f"{max_dt_s:g} s): not integrated across, controller reset after it")
                need_reset = True
            else:
                last_dt = dt
    except KeyboardInterrupt:
        out.interrupted = True
        out.error = f"interrupted at step {k} of {n}"
    except Exception as err:  # noqa: BLE001 - partial results must still be written
        out.error = f"replay stopped at step {k} of {n}: {type(err).__name__}: {err}"
    if progress is not None:
        progress(n)
    return out


# ---------------------------------------------------------------------------------------------
# the compiled loop (quadlog.replay.kloop): the same steps, a block at a time


def _compiled(stack: Any) -> bool:
    """Whether ``stack`` is the compiled ControllerStack itself (not the OSQP variant, whose QP
    runs in Python, nor a class that overrides its step or reset): the loop then runs compiled;
    other stacks are stepped from the Python loop above."""
    cls = type(stack)
    return (isinstance(stack, ControllerStack) and getattr(stack, "_osqp", None) is None
            and (cls.step, cls.reset) == _PLAIN_STACK)


#: ControllerStack's own step and reset (a class or a test that replaces them is stepped from
#: Python, so that what it does happens)
_PLAIN_STACK = (ControllerStack.step, ControllerStack.reset)


def _f64(a: Any, shape: tuple[int, ...]) -> np.ndarray:
    """A C-contiguous float64 ndarray (not a memmap subclass) of ``a`` in ``shape``."""
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).reshape(shape)


def _run_compiled(grid_ns: np.ndarray, imu_ns: np.ndarray, imu_R: np.ndarray,
                  imu_omega: np.ndarray, source: Any, stack: Any, out: LoopOutput, *,
                  max_dt_s: float, default_dt_s: float, glog: np.ndarray,
                  f_all: np.ndarray | None, tau_all: np.ndarray | None,
                  progress: Callable[[int], None] | None,
                  observer_drive: tuple[float, float] | None,
                  on_block: Callable[[], None] | None, resync: Resync | None) -> LoopOutput:
    """:func:`run_loop` with the steps compiled (quadlog.replay.kloop.run); a source that is
    not a held sample stream (ZohSource) is asked for each step's state from here."""
    from quadlog.controllers import kernel as _k
    from quadlog.replay import kloop as K
    from quadlog.replay.sources import ZohSource

    n = int(grid_ns.size)
    zoh = type(source) is ZohSource
    C = np.zeros(K.NC)
    C[K.C_LAST_DT], C[K.C_NEED_RESET], C[K.C_MAX_DT] = default_dt_s, 1.0, max_dt_s
    if observer_drive is not None and f_all is not None:
        C[K.C_DRIVE], C[K.C_MASS] = 1.0, float(observer_drive[0])
    T0 = np.zeros(1, dtype=np.int64)
    n_imu = int(np.asarray(imu_ns).size)
    IR, IW = _f64(imu_R, (n_imu, 9)), _f64(imu_omega, (n_imu, 3))
    if zoh:
        C[K.C_ZOH], C[K.C_STALE_AFTER] = 1.0, float(source.stale_after_s)
        ZN = np.ascontiguousarray(source.stamp_ns, dtype=np.int64)
        ZS, ZE = _f64(source.s, (ZN.size, 3)), _f64(source.e_v, (ZN.size, 3))
    else:
        ZN, ZS, ZE = np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    if resync is not None:
        resync.put(C)
        RN = np.ascontiguousarray(resync.stamps, dtype=np.int64)
        RV = _f64(resync.states, (RN.size, 33))
    else:
        RN, RV = np.zeros(0, dtype=np.int64), np.zeros((0, 33))
    P, S, W = stack.P, stack.S, stack._W
    X, O, SRC = np.zeros(_k.NX), np.zeros(_k.NO), np.zeros(3)
    from quadlog._jit import compiling_notice

    compiling_notice(K.run)
    status_text = np.array(_cbf_status_text(), dtype=object)
    step = 256 if progress is not None else CHUNK_ROWS
    k0 = 0
    j = 0
    pending: tuple[np.ndarray, ...] | None = None
    try:
        for k0 in range(0, n, CHUNK_ROWS):
            if on_block is not None:
                on_block()
            blk = slice(k0, k0 + CHUNK_ROWS)
            G = np.ascontiguousarray(grid_ns[blk], dtype=np.int64)
            B = int(G.size)
            GL = np.ascontiguousarray(glog[blk], dtype=np.int64)
            DT = np.asarray(_block_dts(grid_ns, k0, default_dt_s), dtype=np.float64)
            II = np.searchsorted(imu_ns, G, side="right").astype(np.int64) - 1
            ZI = (np.searchsorted(ZN, G, side="right").astype(np.int64) - 1 if zoh
                  else np.zeros(0, dtype=np.int64))
            if f_all is not None and tau_all is not None:
                FL, TL = _f64(f_all[blk], (B,)), _f64(tau_all[blk], (B, 3))
            else:
                FL, TL = np.full(B, np.nan), np.full((B, 3), np.nan)
            RI = np.empty((4, B), dtype=np.int64)
            RF = np.empty((K.NRF, B))
            RB = np.empty((3, B), dtype=np.bool_)
            RO = np.empty((_k.NO, B))
            pending = (RI, RF, RB, RO, DT)
            C[K.C_NROWS] = 0.0
            j = 0
            resume = K.RESUME_NONE
            while j < B:
                if progress is not None and j % step == 0 and resume == K.RESUME_NONE:
                    progress(k0 + j)
                j_end = min(B, (j // step + 1) * step)
                code, j = K.run(j, j_end, resume, C, T0, G, GL, DT, II, ZI, FL, TL, IR, IW, ZN,
                                ZS, ZE, RN, RV, P, S, W, X, O, SRC, RI, RF, RB, RO)
                resume = K.RESUME_NONE
                if code == K.NEED_STATE:
                    st: StateAt | None = source.at(int(G[j]), float(DT[j]))
                    if st is None:
                        C[K.C_SK_STATE] += 1.0
                        j += 1
                        continue
                    X[_k.X_S:_k.X_S + 3] = st.s
                    X[_k.X_EV:_k.X_EV + 3] = st.e_v
                    SRC[:] = (float(st.age_s), 1.0 if st.stale else 0.0, float(int(st.n_tags)))
                    resume = K.RESUME_STATE
                elif code == K.REFUSED:
                    pending = None
                    _emit(out, RI, RF, RB, RO, int(C[K.C_NROWS]), DT, f_all is not None,
                          status_text, max_dt_s, resync)
                    try:
                        stack._raise(int(C[K.C_ERR]), float(C[K.C_ERR_T]), float(C[K.C_ERR_DT]))
                    except Exception as err:  # noqa: BLE001 - the message is the stack's
                        out.error = (f"replay stopped at step {k0 + j} of {n}: "
                                     f"{type(err).__name__}: {err}")
                    return _finish(out, C, T0, resync, progress, n)
            pending = None
            _emit(out, RI, RF, RB, RO, int(C[K.C_NROWS]), DT, f_all is not None, status_text,
                  max_dt_s, resync)
    except KeyboardInterrupt:
        out.interrupted = True
        out.error = f"interrupted at step {k0 + j} of {n}"
    except Exception as err:  # noqa: BLE001 - partial results must still be written
        out.error = f"replay stopped at step {k0 + j} of {n}: {type(err).__name__}: {err}"
    if pending is not None:  # the rows of the block the loop stopped in
        pRI, pRF, pRB, pRO, pDT = pending
        _emit(out, pRI, pRF, pRB, pRO, int(C[K.C_NROWS]), pDT, f_all is not None,
              status_text, max_dt_s, resync)
    return _finish(out, C, T0, resync, progress, n)


def _cbf_status_text() -> tuple[str, ...]:
    from quadlog.controllers.cbf_qp import STATUS_TEXT

    return tuple(STATUS_TEXT)


def _finish(out: LoopOutput, C: np.ndarray, T0: np.ndarray, resync: Resync | None,
            progress: Callable[[int], None] | None, n: int) -> LoopOutput:
    from quadlog.replay import kloop as K

    for key, c in (("no_imu_yet", K.C_SK_IMU), ("no_state_yet", K.C_SK_STATE),
                   ("nan_steps", K.C_SK_NAN), ("time_jumps", K.C_SK_JUMP)):
        if C[c]:
            out.skipped[key] += int(C[c])
    if C[K.C_HAS_T0]:
        out.t0_ns = int(T0[0])
    if resync is not None:
        resync.take(C)
    if progress is not None:
        progress(n)
    return out


def _emit(out: LoopOutput, RI: np.ndarray, RF: np.ndarray, RB: np.ndarray, RO: np.ndarray,
          m: int, DT: np.ndarray, with_cmd: bool, status_text: np.ndarray, max_dt_s: float,
          resync: Resync | None) -> None:
    """A block's m rows to the sink as columns (the Python loop's columns and dtypes), its
    time jumps as warnings, its resync times to ``resync``."""
    from quadlog.controllers import kernel as _k
    from quadlog.controllers.stack import ROW_KEYS
    from quadlog.replay import kloop as K

    if m == 0:
        return
    cols: dict[str, Any] = {"stamp_ns": RI[0, :m], "t_s": RF[K.RF_T, :m], "log_ns": RI[1, :m]}
    names = ([f"s_{a}" for a in "xyz"] + [f"e_v_{a}" for a in "xyz"] + _R_NAMES
             + [f"Omega_{a}" for a in "xyz"])
    for q, name in enumerate(names):
        cols[name] = RF[K.RF_S + q, :m]
    cols["input_age_s"] = RF[K.RF_AGE, :m]
    cols["vision_stale"] = RB[0, :m]
    cols["n_tags"] = RI[2, :m]
    cols["dt_s"] = RF[K.RF_DT, :m]
    for q, key in enumerate(ROW_KEYS):
        if q in (_k.O_ACTIVE, _k.O_GUARD):
            cols[key] = RO[q, :m] != 0.0
        elif q == _k.O_ITER:
            cols[key] = RO[q, :m].astype(np.int64)
        elif q == _k.O_STATUS:
            cols[key] = status_text[RO[q, :m].astype(np.int64)]
        else:
            cols[key] = RO[q, :m]
    if with_cmd:
        cols["f_log"] = RF[K.RF_F, :m]
        for q, a in enumerate("xyz"):
            cols[f"tau_log_{a}"] = RF[K.RF_TAU + q, :m]
    t_s = RF[K.RF_T, :m]
    for r in np.flatnonzero(RB[1, :m]).tolist():
        dt = float(DT[int(RI[3, r])])
        out.warnings.append(
            f"time jump of {dt:.3f} s after t = {float(t_s[r]):.3f} s (> max_dt_s "
            f"{max_dt_s:g} s): not integrated across, controller reset after it")
    if resync is not None:
        resync.times_s.extend(t_s[RB[2, :m]].tolist())
    out._n_packed += m
    out.sink.add(cols)
