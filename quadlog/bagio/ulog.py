"""PX4 ULog files (``.ulg``), read through pyulog (PX4's own ULog parser).

A ULog holds uORB topics as fixed-layout records; pyulog parses the whole file into one numpy
array per field and topic instance. Here each (topic, multi-instance) is one connection; the
topic's name is the uORB name (``vehicle_attitude``), its type ``px4_ulog/<name>`` (encoding
``ulog``), its count pyulog's ``len(data['timestamp'])`` summed over the instances. Log time is
the record's ``timestamp`` [us, PX4 boot clock] in ns. Frames are PX4's: NED world, FRD body.

The roles (px4 profile, quadlog.bagio.profiles):

- imu: ``vehicle_attitude`` (q = w, x, y, z: body FRD -> NED) at its own stamps, with the body
  rates of ``vehicle_angular_velocity`` (xyz), else ``sensor_combined`` (gyro_rad), and the
  specific force of ``sensor_combined`` (accelerometer_m_s2), each linearly interpolated to the
  attitude stamps; NaN where a topic is missing.
- mocap_vehicle: ``vehicle_local_position`` (x, y, z NED) with the attitude interpolated
  (nearest earlier sample) to its stamps. This is PX4's EKF estimate (mocap-aided when mocap
  feeds the EKF), not raw motion capture; the log's notes say so.
- mocap_target: ``landing_target_pose`` (x_abs, y_abs, z_abs where abs_pos_valid), when logged.
- rate_setpoint: ``vehicle_rates_setpoint`` (roll, pitch, yaw [rad/s], FRD).
- command: ``vehicle_thrust_setpoint`` / ``vehicle_torque_setpoint`` (normalised, body FRD:
  thrust z < 0 is up) or, in older logs, ``actuator_controls_0`` (control[0..2] roll, pitch, yaw
  torque in [-1, 1], control[3] thrust in [0, 1]); scaled to N and N m by the reader with
  ``[vehicle] thrust_scale_N`` / ``torque_scale_Nm`` (VehicleConfig.thrust_scale,
  torque_scale).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from quadlog.bagio.formats import Conn, Source, SourceError

ULOG_MAGIC = b"ULog\x01\x12\x35"
TYPE_PREFIX = "px4_ulog/"


def is_ulog(head: bytes) -> bool:
    return head.startswith(ULOG_MAGIC)


def cut_short_bytes(path: str) -> int:
    """How many bytes at the end of a ULog file belong to a record the file cuts short (0: it
    ends on a record boundary). After the 16-byte file header every record, definitions and
    data alike, is a 3-byte header (uint16 size, little-endian; uint8 type) and ``size``
    bytes; a file cut while being written (power loss, a full card) ends inside one. pyulog
    stops there without a word, so the log just reads as a shorter flight."""
    with open(path, "rb") as fh:
        data = fh.read()
    n, pos = len(data), 16
    while pos + 3 <= n:
        end = pos + 3 + (data[pos] | (data[pos + 1] << 8))
        if end > n:
            break
        pos = end
    return max(0, n - pos)


class UlogSource(Source):
    """A ULog file through pyulog (parsed whole at open: ULogs are small, tens of MB)."""

    def __init__(self, path: str, gid_base: int = 0) -> None:
        from pyulog import ULog
        from pyulog.exceptions import ULogException

        self.path, self.format, self.conns, self.warnings = path, "ulog", [], []
        self.size_bytes = os.path.getsize(path)
        try:
            self.ulog: Any = ULog(path)
        except ULogException as err:
            raise SourceError(f"not a valid ULog file ({err})") from None
        except (OSError, ValueError, IndexError, KeyError, TypeError, UnicodeDecodeError,
                MemoryError) as err:
            raise SourceError(f"not a valid ULog file ({type(err).__name__}: {err})") from None
        cut = cut_short_bytes(path)
        if cut:
            lo, hi = (int(getattr(self.ulog, k, 0)) for k in ("start_timestamp",
                                                               "last_timestamp"))
            self.warnings.append(
                f"the file is cut short: it ends inside a record (the last {cut} bytes), as a "
                "log cut while being written does (power loss, a full card); its data stop at "
                f"t = {max(0, hi - lo) * 1e-6:.3f} s, the rest of the flight is not in it")
        if getattr(self.ulog, "file_corruption", False):
            self.warnings.append("pyulog found corrupt data in the file and skipped it "
                                 "(the counts are what it could parse)")
        dropouts = getattr(self.ulog, "dropouts", [])
        if dropouts:
            lost = sum(int(getattr(d, "duration", 0)) for d in dropouts)
            self.warnings.append(f"{len(dropouts)} logging dropouts ({lost} ms of data lost)")
        self._data: dict[int, Any] = {}
        for i, d in enumerate(sorted(self.ulog.data_list, key=lambda d: (d.name, d.multi_id))):
            n = int(len(d.data.get("timestamp", ())))
            gid = gid_base + i
            self._data[gid] = d
            fields = ";".join(f"{f.type_str} {f.field_name}" for f in d.field_data)
            self.conns.append(Conn(gid=gid, topic=d.name, msgtype=TYPE_PREFIX + d.name,
                                   encoding="ulog", msgdef=fields, count=n, file=path))

    # -------------------------------------------------------------------------------------

    def arrays(self, gid: int) -> dict[str, np.ndarray]:
        """The connection's fields as numpy arrays (pyulog's names: ``q[0]``, ``xyz[2]``)."""
        return self._data[gid].data

    def multi_id(self, gid: int) -> int:
        return int(self._data[gid].multi_id)

    def timestamps_ns(self, gid: int) -> np.ndarray:
        return np.asarray(self._data[gid].data["timestamp"], dtype=np.int64) * 1000

    def span(self) -> tuple[int, int] | None:
        """pyulog's start and last timestamps [ns]: the logging span (a few records carry
        timestamp 0, e.g. parameter_update, and are not the start of the log)."""
        lo, hi = int(self.ulog.start_timestamp), int(self.ulog.last_timestamp)
        if hi <= 0:
            return None
        return lo * 1000, hi * 1000

    def iter_raw(self, gids: set[int]) -> Iterator[tuple[int, int, bytes | memoryview]]:
        """(gid, log_ns, b"") in time order: ULog records are read as arrays (see ``arrays``);
        the raw pass only serves counts and stamps."""
        parts = [(np.full(self.timestamps_ns(g).size, g, dtype=np.int64), self.timestamps_ns(g))
                 for g in sorted(gids) if g in self._data]
        if not parts:
            return
        g = np.concatenate([p[0] for p in parts])
        t = np.concatenate([p[1] for p in parts])
        order = np.argsort(t, kind="stable")
        for gi, ti in zip(g[order].tolist(), t[order].tolist(), strict=True):
            yield gi, ti, b""

    def close(self) -> None:
        self._data = {}


# -----------------------------------------------------------------------------------------
# the roles' arrays (in paper frames: NED / FRD, as PX4 writes them)


def _vec(d: dict[str, np.ndarray], name: str, n: int = 3) -> np.ndarray | None:
    keys = [f"{name}[{i}]" for i in range(n)]
    if not all(k in d for k in keys):
        return None
    return np.column_stack([np.asarray(d[k], dtype=float) for k in keys])


def _interp(t_to: np.ndarray, t_from: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Linear interpolation of the columns of ``V`` (NaN outside ``t_from``'s span)."""
    if t_from.size == 0:
        return np.full((t_to.size, V.shape[1]), np.nan)
    out = np.empty((t_to.size, V.shape[1]))
    x, xp = t_to.astype(float), t_from.astype(float)
    for k in range(V.shape[1]):
        out[:, k] = np.interp(x, xp, V[:, k], left=np.nan, right=np.nan)
    return out


def _zoh_rows(t_to: np.ndarray, t_from: np.ndarray, V: np.ndarray) -> np.ndarray:
    """The newest earlier row of ``V`` at each ``t_to`` (NaN before the first)."""
    i = np.searchsorted(t_from, t_to, side="right") - 1
    out = np.full((t_to.size,) + V.shape[1:], np.nan)
    ok = i >= 0
    out[ok] = V[i[ok]]
    return out


def quat_wxyz_to_R(q: np.ndarray) -> np.ndarray:
    """(N, 4) PX4 quaternions (w, x, y, z; Hamilton, body FRD -> NED) -> (N, 3, 3)."""
    from quadlog.geometry import so3

    q = np.asarray(q, dtype=float)
    xyzw = q[:, [1, 2, 3, 0]]
    n = np.linalg.norm(xyzw, axis=1)
    ok = np.isfinite(n) & (n > 1e-12)
    R = np.full((q.shape[0], 3, 3), np.nan)
    if ok.any():
        R[ok] = so3.quat_xyzw_to_matrix(xyzw[ok])
    return R


def role_arrays(src: UlogSource, role: str, topic: str, scale: tuple[float, np.ndarray]
                ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """(stamps [ns] sorted, fields, notes) of ``role`` read from the ULog topic ``topic``
    (instance 0). ``scale``: (N per unit thrust, N m per unit torque (3,)) for commands."""
    by_name: dict[str, list[int]] = {}
    for c in src.conns:
        by_name.setdefault(c.topic, []).append(c.gid)

    def first(name: str) -> int | None:
        gs = by_name.get(name)
        if not gs:
            return None
        return min(gs, key=src.multi_id)

    notes: list[str] = []
    g = first(topic)
    if g is None:
        raise KeyError(topic)
    if len(by_name[topic]) > 1:
        notes.append(f"{topic}: {len(by_name[topic])} instances; role {role} reads instance 0")
    d = src.arrays(g)
    t = src.timestamps_ns(g)
    order = np.argsort(t, kind="stable")
    t = t[order]

    def col(name: str, n: int = 3, dd: dict[str, np.ndarray] = d) -> np.ndarray | None:
        v = _vec(dd, name, n)
        return v[order] if v is not None and dd is d else v

    def other(name: str) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        og = first(name)
        if og is None:
            return None
        od = src.arrays(og)
        ot = src.timestamps_ns(og)
        o = np.argsort(ot, kind="stable")
        return ot[o], {k: np.asarray(v)[o] for k, v in od.items()}

    def attitude_at(tt: np.ndarray) -> np.ndarray:
        att = other("vehicle_attitude")
        if att is None:
            notes.append(f"role {role}: no vehicle_attitude in the log: R is NaN")
            return np.full((tt.size, 3, 3), np.nan)
        ta, da = att
        q = _vec(da, "q", 4)
        assert q is not None
        return _zoh_rows(tt, ta, quat_wxyz_to_R(q))

    if role == "imu":
        q = col("q", 4)
        if q is None:
            raise ValueError(f"{topic} has no q[0..3]")
        R = quat_wxyz_to_R(q)
        omega = np.full((t.size, 3), np.nan)
        accel = np.full((t.size, 3), np.nan)
        av = other("vehicle_angular_velocity")
        sc = other("sensor_combined")
        if av is not None and _vec(av[1], "xyz") is not None:
            omega = _interp(t, av[0], _vec(av[1], "xyz"))  # type: ignore[arg-type]
        elif sc is not None and _vec(sc[1], "gyro_rad") is not None:
            omega = _interp(t, sc[0], _vec(sc[1], "gyro_rad"))  # type: ignore[arg-type]
            notes.append("imu: body rates from sensor_combined.gyro_rad (raw gyro; no "
                         "vehicle_angular_velocity)")
        else:
            notes.append("imu: no vehicle_angular_velocity or sensor_combined: body rates NaN")
        if sc is not None and _vec(sc[1], "accelerometer_m_s2") is not None:
            accel = _interp(t, sc[0], _vec(sc[1], "accelerometer_m_s2"))  # type: ignore[arg-type]
        return t, {"R": R, "omega": omega, "accel": accel}, notes
    if role in ("mocap_vehicle", "mocap_target"):
        if topic == "landing_target_pose":
            p = np.column_stack([np.asarray(d[k], dtype=float)[order]
                                 for k in ("x_abs", "y_abs", "z_abs")])
            if "abs_pos_valid" in d:
                ok = np.asarray(d["abs_pos_valid"])[order].astype(bool)
                if not ok.all():
                    notes.append(f"landing_target_pose: {int((~ok).sum())} samples without a "
                                 "valid absolute position dropped")
                t, p = t[ok], p[ok]
            R = np.broadcast_to(np.eye(3), (t.size, 3, 3)).copy()
            return t, {"p": p, "R": R}, notes
        p = np.column_stack([np.asarray(d[k], dtype=float)[order] for k in ("x", "y", "z")])
        notes.append(f"role {role}: {topic} is PX4's EKF estimate (mocap-aided only when mocap "
                     "feeds the EKF), not raw motion capture")
        return t, {"p": p, "R": attitude_at(t)}, notes
    if role == "command":
        f_scale, tau_scale = scale
        if topic == "actuator_controls_0":
            u = col("control", 4)
            if u is None:
                raise ValueError(f"{topic} has no control[0..3]")
            f = u[:, 3] * f_scale
            tau = u[:, 0:3] * tau_scale
            return t, {"f": f, "tau": tau}, notes
        thr = col("xyz")
        if thr is None:
            raise ValueError(f"{topic} has no xyz[0..2]")
        # normalised thrust along body z (FRD: up is -z); the paper's f is positive up
        f = -thr[:, 2] * f_scale
        tq = other("vehicle_torque_setpoint")
        if tq is not None and _vec(tq[1], "xyz") is not None:
            tau = _zoh_rows(t, tq[0], _vec(tq[1], "xyz")) * tau_scale  # type: ignore[arg-type]
        else:
            tau = np.full((t.size, 3), np.nan)
            notes.append("command: no vehicle_torque_setpoint: torque not compared")
        return t, {"f": f, "tau": tau}, notes
    if role == "rate_setpoint":
        v = np.column_stack([np.asarray(d[k], dtype=float)[order]
                             for k in ("roll", "pitch", "yaw")])
        return t, {"v": v}, notes
    raise ValueError(f"role {role} cannot be read from the ULog topic {topic}")
