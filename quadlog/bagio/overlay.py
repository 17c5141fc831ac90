"""The replay overlay: recomputed signals as an MCAP beside the original log.

LOG_FORMAT.md "Outputs written back": one MCAP (ROS2 CDR, ``ros2msg`` schemas embedded) whose
messages carry the header stamp of the replay step (``traces.stamp_ns``) and the log time of
the input that step came from (``source_log_ns``), under ``/quadlog/...``, so Foxglove or
PlotJuggler can open it together with the original log and show logged and recomputed signals on
one timeline.

Topics: few, wide messages. A 60 s replay at 500 Hz wrote 959k one-vector messages in 30
topics, and the writer's per-message cost was 80 % of a logged replay's output time; the same
signals are now five messages per step, one per signal group (written only when one of the
group's columns is in the traces, see docs/INTERFACES.md "Traces"):

==========================  ====================================  ============================
topic                       type                                  content (frames as the log)
==========================  ====================================  ============================
/quadlog/command            geometry_msgs/WrenchStamped           f, tau: force.z = f (FLU up)
/quadlog/command_logged     geometry_msgs/WrenchStamped           f_log, tau_log (aligned)
/quadlog/world              quadlog_msgs/ReplayWorld              Vector3 fields u, u_c,
                                                                  eta_hat, e_p, s, e_v, s_true,
                                                                  e_v_true, eta_f_true (ENU)
/quadlog/body               quadlog_msgs/ReplayBody               Vector3 fields e_r, e_omega,
                                                                  ebar, omega_d, domega_d, v_t,
                                                                  omega (FLU); Quaternion r_d
/quadlog/scalars            quadlog_msgs/ReplayScalars            float64 h, m_b, m_b_tight,
                                                                  qp_slack, clearance,
                                                                  clearance_true, e_eta_norm,
                                                                  input_age, cbf_active,
                                                                  psi_guard, vision_stale,
                                                                  qp_iter, n_tags (0/1 bools)
/quadlog/vehicle_pose       geometry_msgs/PoseStamped             p_vehicle, q_vehicle (else
                                                                  R) in frame_id world
/quadlog/target_pose        geometry_msgs/PoseStamped             p_target, q_target (else the
                                                                  world's axes)
/tf                         tf2_msgs/TFMessage                    world -> base_link, world ->
                                                                  target: the two poses
==========================  ====================================  ============================

The poses and /tf are what Foxglove's 3D panel draws; a row whose pose is not finite (no truth
there) carries no pose message and leaves that body out of its /tf message.

Field names are the traces' prefixes in lower case (ROS 2 field names are snake case). The
group types are plain ``.msg`` definitions built from std_msgs/Header, geometry_msgs/Vector3 and
Quaternion, embedded as ``ros2msg`` schemas, so Foxglove and PlotJuggler decode them like any
ROS 2 message (plot ``/quadlog/world.u_c.z``, ``/quadlog/scalars.h``); tests/test_bagio_overlay.py
reads every field back with the mcap library and mcap-ros2's decoder. A field whose columns are
absent, or not finite on a row, is NaN (plotted as a gap).

Frames: the paper's frames are converted as the input would have been (``frames="enu_flu"``,
REP 103), or written unconverted (``"ned_frd"``). ``e_R`` and the other body vectors map by
T_B = diag(1, -1, -1) (det T_B = +1, so vee(T_B M T_B) = T_B vee(M)).

Rows: messages are written in ``source_log_ns`` order (stable, so rows of equal log time keep
their order), which makes the file's log times non-decreasing without buffering. A row whose
values for a group are all non-finite (a skipped step) is left out of that group, a command
row with any non-finite value is left out of the command; a topic with no finite row is not
created. ``OverlayStats`` says what was written and skipped.

Metadata: an MCAP metadata record ``quadlog`` names the frame convention and frame ids, and in
a replay's replay.mcap the source log, config hash and verdicts (quadlog.bagio.overlay_meta).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from quadlog.bagio.msgdefs import FRAME_IDS
from quadlog.bagio.overlay_meta import add_metadata, frames_metadata
from quadlog.bagio.ros_types import TF_MSGTYPE, TfSerializer
from quadlog.bagio.writer import LogWriteError, LogWriter
from quadlog.errors import UsageError
from quadlog.geometry.so3 import (
    R_ned_frd_to_enu_flu,
    frd_to_flu,
    matrix_to_quat_xyzw,
    ned_to_enu,
    quat_xyzw_to_matrix,
)

NAMESPACE = "/quadlog"
V3S = "geometry_msgs/msg/Vector3Stamped"
WRS = "geometry_msgs/msg/WrenchStamped"
WORLD_T = "quadlog_msgs/msg/ReplayWorld"
BODY_T = "quadlog_msgs/msg/ReplayBody"
SCALARS_T = "quadlog_msgs/msg/ReplayScalars"
POSE_T = "geometry_msgs/msg/PoseStamped"
#: the bodies' poses (PoseStamped in the world frame, and /tf world -> body / target)
VEHICLE_POSE = f"{NAMESPACE}/vehicle_pose"
TARGET_POSE = f"{NAMESPACE}/target_pose"
TF_TOPIC = "/tf"

#: traces vector prefixes of the world group (ENU) and the body group (FLU), in field order
WORLD_VECTORS = ("U", "U_c", "eta_hat", "e_p", "s", "e_v", "s_true", "e_v_true", "eta_f_true")
BODY_VECTORS = ("e_R", "e_Omega", "ebar", "Omega_d", "dOmega_d", "V_T", "Omega")
#: traces scalar column -> field of the scalars group, in field order
SCALARS = {
    "h": "h", "M_b": "m_b", "M_b_tight": "m_b_tight", "qp_slack": "qp_slack",
    "clearance_m": "clearance", "clearance_true_m": "clearance_true",
    "e_eta_norm": "e_eta_norm", "input_age_s": "input_age", "cbf_active": "cbf_active",
    "psi_guard": "psi_guard", "vision_stale": "vision_stale", "qp_iter": "qp_iter",
    "n_tags": "n_tags",
}


def field_name(prefix: str) -> str:
    """ROS 2 field names are lower snake case: ``U_c`` -> ``u_c``, ``e_R`` -> ``e_r``."""
    return prefix.lower()


#: the group message definitions (ROS 2 .msg text, embedded as ros2msg schemas)
MSG_DEFS: dict[str, str] = {
    WORLD_T: "std_msgs/Header header\n" + "".join(
        f"geometry_msgs/Vector3 {field_name(v)}\n" for v in WORLD_VECTORS),
    BODY_T: "std_msgs/Header header\n" + "".join(
        f"geometry_msgs/Vector3 {field_name(v)}\n" for v in BODY_VECTORS)
        + "geometry_msgs/Quaternion r_d\n",
    SCALARS_T: "std_msgs/Header header\n" + "".join(f"float64 {f}\n" for f in SCALARS.values()),
}
_N_FLOATS = {WORLD_T: 3 * len(WORLD_VECTORS), BODY_T: 3 * len(BODY_VECTORS) + 4,
             SCALARS_T: len(SCALARS)}


def _register() -> None:
    from quadlog.bagio.msgdefs import register_msg_text
    from quadlog.bagio.ros_types import register_float_layout

    for msgtype, text in MSG_DEFS.items():
        register_msg_text(msgtype, text)
        register_float_layout(msgtype, _N_FLOATS[msgtype])


_register()


@dataclass
class OverlayStats:
    """Messages written per topic, rows left out per topic (no finite value)."""

    written: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)
    path: Path | None = None


def _vec_cols(df: pd.DataFrame, name: str) -> np.ndarray | None:
    cols = [f"{name}_{a}" for a in "xyz"]
    if not all(c in df.columns for c in cols):
        return None
    return df[cols].to_numpy(dtype=np.float64)


#: rows converted at once while writing
_BLOCK = 4096


def body_pose(traces: pd.DataFrame, name: str, conv: bool, attitude: str | None = None
              ) -> np.ndarray | None:
    """(N, 7) pose of a body in the written frames (position xyz, orientation xyzw) from the
    traces' ``p_<name>_*`` (paper world frame) and ``q_<name>_*`` (quaternion xyzw of body
    FRD -> world NED), or, without those, the attitude matrix columns ``<attitude>_RC``; with
    neither the orientation is the written world frame's axes (identity). None without a
    position. A row without a finite position or attitude is NaN (no message)."""
    p = _vec_cols(traces, f"p_{name}")
    if p is None:
        return None
    n = len(p)
    q_cols = [f"q_{name}_{a}" for a in "xyzw"]
    R_cols = [f"{attitude}_{r}{c}" for r in range(3) for c in range(3)] if attitude else []
    out = np.full((n, 7), np.nan)
    out[:, :3] = ned_to_enu(p) if conv else p
    R = None
    if all(c in traces.columns for c in q_cols):
        q = traces[q_cols].to_numpy(dtype=np.float64)
        ok = np.isfinite(q).all(axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 0)
        R = np.full((n, 3, 3), np.nan)
        if ok.any():
            R[ok] = quat_xyzw_to_matrix(q[ok])
    elif R_cols and all(c in traces.columns for c in R_cols):
        R = traces[R_cols].to_numpy(dtype=np.float64).reshape(n, 3, 3)
    if R is None:
        out[:, 3:] = (0.0, 0.0, 0.0, 1.0)
    else:
        ok = np.isfinite(R).all(axis=(1, 2))
        if ok.any():
            out[ok, 3:] = matrix_to_quat_xyzw(R_ned_frd_to_enu_flu(R[ok]) if conv else R[ok])
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out


def _series(traces: pd.DataFrame, conv: bool) -> dict[str, tuple[str, str, np.ndarray]]:
    """topic -> (msgtype, frame key, (N, k) float64 values in the log's frames) for the rows
    of ``traces`` (a block of the replay's traces). A group's field whose columns are absent
    is NaN; a group none of whose columns is present is left out."""
    n = len(traces)
    series: dict[str, tuple[str, str, np.ndarray]] = {}

    def world(a: np.ndarray) -> np.ndarray:
        return ned_to_enu(a) if conv else a

    def body(a: np.ndarray) -> np.ndarray:
        return frd_to_flu(a) if conv else a

    for prefix, topic, fcol in (("tau", "command", "f"), ("tau_log", "command_logged", "f_log")):
        tau = _vec_cols(traces, prefix)
        if tau is not None and fcol in traces.columns:
            f = traces[fcol].to_numpy(dtype=np.float64)
            force_z = f if conv else -f  # thrust along body up (FLU +z) / -z in FRD
            z = np.zeros(n)
            series[f"{NAMESPACE}/{topic}"] = (WRS, "body",
                                              np.column_stack([z, z, force_z, body(tau)]))
    for topic, msgtype, names, fn in (("world", WORLD_T, WORLD_VECTORS, world),
                                      ("body", BODY_T, BODY_VECTORS, body)):
        block = np.full((n, _N_FLOATS[msgtype]), np.nan)
        present = False
        for i, name in enumerate(names):
            v = _vec_cols(traces, name)
            if v is not None:
                block[:, 3 * i:3 * i + 3] = fn(v)
                present = True
        if msgtype == BODY_T:
            rd_cols = [f"R_d_{r}{c}" for r in range(3) for c in range(3)]
            if all(c in traces.columns for c in rd_cols):
                Rd = traces[rd_cols].to_numpy(dtype=np.float64).reshape(n, 3, 3)
                ok = np.isfinite(Rd).all(axis=(1, 2))
                if ok.any():  # non-finite matrices would give a meaningless quaternion: NaN
                    block[ok, -4:] = matrix_to_quat_xyzw(R_ned_frd_to_enu_flu(Rd[ok]) if conv
                                                         else Rd[ok])
                present = True
        if present:
            series[f"{NAMESPACE}/{topic}"] = (msgtype, topic, block)
    block = np.full((n, len(SCALARS)), np.nan)
    present = False
    for i, col in enumerate(SCALARS):
        if col in traces.columns:
            block[:, i] = pd.to_numeric(traces[col], errors="coerce").to_numpy(dtype=np.float64)
            present = True
    if present:
        series[f"{NAMESPACE}/scalars"] = (SCALARS_T, "world", block)
    for topic, name in ((VEHICLE_POSE, "vehicle"), (TARGET_POSE, "target")):
        pose = body_pose(traces, name, conv, "R" if name == "vehicle" else None)
        if pose is not None:
            series[topic] = (POSE_T, "world", pose)
    return series


def _stamps(path: Path, traces: pd.DataFrame, source_log_ns: np.ndarray | None
            ) -> tuple[np.ndarray, np.ndarray]:
    """(header stamps, log times) of the rows as int64, checked (UsageError, one line)."""
    if "stamp_ns" not in traces.columns:
        raise UsageError("traces have no stamp_ns column; cannot write the overlay", path=path)
    n = len(traces)
    stamp = traces["stamp_ns"].to_numpy()
    if stamp.dtype.kind not in "iu":
        raise UsageError(f"traces.stamp_ns must be integer nanoseconds, got {stamp.dtype}",
                         path=path)
    stamp = stamp.astype(np.int64)
    if source_log_ns is None:
        log = stamp.copy()
    else:
        log = np.asarray(source_log_ns)
        if log.shape != (n,) or log.dtype.kind not in "iu":
            raise UsageError(f"source_log_ns must be ({n},) integer nanoseconds, got "
                             f"{log.dtype} {log.shape}", path=path)
        log = log.astype(np.int64)
    if n and (stamp.min() < 0 or log.min() < 0):
        raise UsageError("negative stamps in traces / source_log_ns", path=path)
    return stamp, log


class OverlayWriter:
    """The overlay written a block of rows at a time (the replay hands it its traces 4096
    rows at a time, so that its memory does not grow with the log). ``add`` takes
    consecutive blocks of the traces. Rows are written in ``source_log_ns`` order (stable): a
    block's rows within ``reorder_window_s`` of log time of its newest one are held back and
    sorted in with the next block's, so the file is byte-identical to :func:`write_overlay`
    on all rows at once whenever no row arrives more than the window late (tested). Rows are
    held, not messages: the writer's own reorder heap stays empty (a 1 s message heap cost
    ~1 s per 120 s of log in heap operations).

    Use as a context manager, or call :meth:`close`, which returns the :class:`OverlayStats`.
    Raises UsageError / LogWriteError (one line) on bad input.
    """

    def __init__(self, path: str | Path, *, frames: str = "enu_flu", compression: str = "zstd",
                 overwrite: bool = True, reorder_window_s: float = 1.0,
                 metadata: dict[str, str] | None = None) -> None:
        """``metadata``: the file's ``quadlog`` metadata record (quadlog.bagio.overlay_meta);
        None: the frame convention alone."""
        self.path = Path(path)
        if frames not in ("enu_flu", "ned_frd"):
            raise UsageError(f"unknown frames {frames!r}; choose enu_flu or ned_frd",
                             path=self.path)
        if not reorder_window_s >= 0:
            raise UsageError(f"reorder_window_s must be >= 0, got {reorder_window_s}",
                             path=self.path)
        self._conv = frames == "enu_flu"
        ids = FRAME_IDS[frames]
        self._tf = TfSerializer(ids["world"], [ids["body"], ids["target"]])
        self._window_ns = int(round(reorder_window_s * 1e9))
        self._held: tuple[pd.DataFrame, np.ndarray] | None = None  # rows not yet written
        self.stats = OverlayStats(path=self.path)
        try:
            self._w = LogWriter(self.path, "mcap", compression=compression, frames=frames,
                                overwrite=overwrite, reorder_window_s=0.0)
            add_metadata(self._w, metadata if metadata is not None else
                         frames_metadata(frames))
        except OSError as exc:
            raise LogWriteError(f"cannot write the overlay: {exc}", path=self.path) from None

    def __enter__(self) -> OverlayWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add(self, traces: pd.DataFrame, source_log_ns: np.ndarray | None = None) -> None:
        """Write the rows of ``traces`` (``stamp_ns`` int64 header stamps required;
        ``source_log_ns`` (N,) the log time of each row's input, None: ``stamp_ns``)."""
        _, log = _stamps(self.path, traces, source_log_ns)
        if self._held is not None:  # the held rows first: they came before these
            traces = pd.concat([self._held[0], traces], ignore_index=True)
            log = np.concatenate([self._held[1], log])
            self._held = None
        if not len(log):
            return
        order = np.argsort(log, kind="stable")
        n_out = int(np.searchsorted(log[order], int(log.max()) - self._window_ns, side="right"))
        if n_out < len(log):  # the newest rows wait for the next block, in their own order
            keep = np.sort(order[n_out:])
            self._held = (traces.iloc[keep].reset_index(drop=True), log[keep])
        self._write(traces, log, order[:n_out])

    def _write(self, traces: pd.DataFrame, log: np.ndarray, order: np.ndarray) -> None:
        """Write rows ``order`` of ``traces`` (already in log-time order)."""
        n = len(order)
        stamp = traces["stamp_ns"].to_numpy().astype(np.int64)
        in_order = bool(n == len(traces) and (n == 0 or (np.diff(order) == 1).all()))
        w, stats = self._w, self.stats
        try:
            # a block of rows at a time (values converted to the log's frames, then to Python
            # floats): the whole traces at once cost memory growing with the log
            for b0 in range(0, n, _BLOCK):
                blk = slice(b0, b0 + _BLOCK) if in_order else order[b0:b0 + _BLOCK]
                series = _series(traces.iloc[blk], self._conv)
                # a command is written when it is complete, a group when any field is finite
                oks = [np.isfinite(v).all(axis=1) if msgtype in (WRS, POSE_T) else
                       np.isfinite(v).any(axis=1) for msgtype, _, v in series.values()]
                # /tf: world -> base_link and world -> target, from the pose topics' rows
                poses = [series[t][2] if t in series else None
                         for t in (VEHICLE_POSE, TARGET_POSE)]
                raw = []
                if any(p is not None for p in poses):
                    nb = len(stamp[blk])
                    tf = self._tf.rows(stamp[blk], [p if p is not None else
                                                    np.full((nb, 7), np.nan) for p in poses])
                    raw.append((TF_TOPIC, TF_MSGTYPE, tf))
                # row by row, topic by topic, as LogWriter.floats would write them one by one
                w.floats_rows([(t, msgtype, frame) for t, (msgtype, frame, _) in series.items()],
                              stamp[blk], log[blk], [v for _, _, v in series.values()], oks,
                              raw)
                counts = [(t, o) for t, o in zip(series, oks, strict=True)]
                counts += [(t, np.array([m is not None for m in pl], dtype=bool))
                           for t, _, pl in raw]
                for t, o in counts:
                    k = int(o.sum())
                    if k:
                        stats.written[t] += k
                    if len(o) - k:
                        stats.skipped[t] += len(o) - k
        except OSError as exc:
            raise LogWriteError(f"cannot write the overlay: {exc}", path=self.path) from None

    def close(self) -> OverlayStats:
        try:
            if self._held is not None:
                held, self._held = self._held, None
                self._write(held[0], held[1], np.argsort(held[1], kind="stable"))
        finally:
            try:
                self._w.close()
            except OSError as exc:
                raise LogWriteError(f"cannot write the overlay: {exc}",
                                    path=self.path) from None
        return self.stats


def write_overlay(path: str | Path, traces: pd.DataFrame,
                  source_log_ns: np.ndarray | None = None, *, frames: str = "enu_flu",
                  compression: str = "zstd", overwrite: bool = True) -> OverlayStats:
    """Write the replay's recomputed signals to an MCAP at ``path`` (see the module doc).

    Args:
        traces: one row per replay step, docs/INTERFACES.md "Traces" columns; ``stamp_ns``
            (int64 header stamps [ns]) is required.
        source_log_ns: (N,) log time [ns] of the input each row came from; None: ``stamp_ns``.
        frames: ``"enu_flu"`` (convert, as the default input profile) or ``"ned_frd"``.
        overwrite: replace an existing file (the overlay is a generated output).

    Returns the per-topic counts. Raises UsageError / LogWriteError (one line) on bad input.
    """
    path = Path(path)
    _stamps(path, traces, source_log_ns)  # checked before the file is created
    # all rows in one add(): they are ordered by log time as a whole, so nothing is held
    w = OverlayWriter(path, frames=frames, compression=compression, overwrite=overwrite,
                      reorder_window_s=0.0)
    try:
        w.add(traces, source_log_ns)
    finally:
        stats = w.close()
    return stats
