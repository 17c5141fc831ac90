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
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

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
             on_block: Callable[[], None] | None = None) -> LoopOutput:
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
