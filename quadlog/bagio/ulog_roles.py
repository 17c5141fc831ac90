"""The roles of a PX4 ULog (px4 profile, quadlog.bagio.profiles), read from pyulog's arrays
(quadlog.bagio.ulog.UlogSource), in PX4's frames (NED world, FRD body: the paper's).

- imu: ``sensor_combined`` at its full rate (gyro_rad; accelerometer_m_s2 at its own sample
  time, ``timestamp + accelerometer_timestamp_relative``, interpolated to the gyro stamps), the
  attitude of ``vehicle_attitude`` (q = w, x, y, z: body FRD -> NED) slerped to those stamps
  (NaN outside its span and across its gaps). Without sensor_combined (or mapped to it),
  ``vehicle_attitude`` at its own stamps with the rates of ``vehicle_angular_velocity``.
- mocap_vehicle: ``vehicle_mocap_odometry`` or ``vehicle_visual_odometry`` (the motion capture
  or vision pose fed to PX4: position, q), else ``vehicle_local_position`` (PX4's EKF estimate,
  not raw motion capture: a warning says so) with the attitude slerped to its stamps. Its
  samples are gated by the EKF's validity flags: a sample with ``xy_valid`` or ``z_valid`` 0 is
  no position (x = y = 0 while the EKF has no horizontal aiding) and is dropped; with none
  valid the role is not offered. (``v_xy_valid`` / ``v_z_valid`` gate velocities, which a pose
  role does not carry.)
- mocap_target: ``landing_target_pose`` (x_abs, y_abs, z_abs where abs_pos_valid).
- rate_setpoint: ``vehicle_rates_setpoint`` (roll, pitch, yaw [rad/s], FRD).
- command: ``vehicle_thrust_setpoint`` / ``vehicle_torque_setpoint`` (normalised, body FRD:
  thrust z < 0 is up) or, in older logs, ``actuator_controls_0`` (control[0..2] roll, pitch,
  yaw torque in [-1, 1], control[3] thrust in [0, 1]); scaled to N and N m by the reader
  (``log.vehicle.thrust_scale`` / ``torque_scale``), from the log's own hover thrust when
  ``[vehicle] thrust_scale_N`` is not set (:func:`adapt_log`).

Records stamped 0 carry no time and are dropped from every role.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

#: uORB topics that are PX4's own EKF estimate, not a measurement
EKF_TOPICS = ("vehicle_local_position", "vehicle_odometry")
#: uORB topics of an external pose fed to PX4 (motion capture, vision)
EXTERNAL_POSE_TOPICS = ("vehicle_mocap_odometry", "vehicle_visual_odometry")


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
    """(N, 4) PX4 quaternions (w, x, y, z; Hamilton, body FRD -> NED) -> (N, 3, 3); NaN rows
    for zero or non-finite quaternions."""
    from quadlog.geometry import so3

    q = np.asarray(q, dtype=float)
    xyzw = q[:, [1, 2, 3, 0]]
    n = np.linalg.norm(xyzw, axis=1)
    ok = np.isfinite(n) & (n > 1e-12)
    R = np.full((q.shape[0], 3, 3), np.nan)
    if ok.any():
        R[ok] = so3.quat_xyzw_to_matrix(xyzw[ok])
    return R


def slerp_rows(t_to: np.ndarray, t_from: np.ndarray, R_from: np.ndarray,
               max_gap_ns: int | None = None) -> np.ndarray:
    """Attitudes ``R_from`` at ``t_from`` (sorted) interpolated on SO(3) to ``t_to``: the
    geodesic between the two samples around each time (quadlog.geometry.so3.slerp_so3). NaN
    outside ``t_from``'s span and between two samples further apart than ``max_gap_ns``
    (default: 10 median periods, at least 0.1 s): a gap is not interpolated across."""
    from quadlog.geometry import so3

    n = t_from.size
    out = np.full((t_to.size, 3, 3), np.nan)
    if n == 0:
        return out
    if max_gap_ns is None:
        d = np.diff(t_from)
        d = d[d > 0]
        max_gap_ns = max(100_000_000, int(10 * np.median(d)) if d.size else 0)
    i = np.searchsorted(t_from, t_to, side="right") - 1
    exact = (i >= 0) & (i < n) & (t_to == t_from[np.clip(i, 0, n - 1)])
    out[exact] = R_from[i[exact]]
    mid = (i >= 0) & (i < n - 1) & ~exact
    if mid.any():
        i0 = i[mid]
        t0, t1 = t_from[i0], t_from[i0 + 1]
        near = (t1 - t0) <= max_gap_ns
        sel = np.flatnonzero(mid)[near]
        i0, t0, t1 = i0[near], t0[near], t1[near]
        u = (t_to[sel] - t0) / (t1 - t0).astype(float)
        with np.errstate(invalid="ignore"):
            out[sel] = so3.slerp_so3(R_from[i0], R_from[i0 + 1], u)
    return out


def _rate_hz(t_ns: np.ndarray) -> float:
    span = (t_ns[-1] - t_ns[0]) * 1e-9 if t_ns.size >= 2 else 0.0
    return (t_ns.size - 1) / span if span > 0 else 0.0


class _Topics:
    """The ULog's topics by uORB name (instance 0 first) and by quadlog topic name."""

    def __init__(self, src: Any) -> None:
        self.src = src
        self.by_uorb: dict[str, list[int]] = {}
        self.by_topic: dict[str, int] = {}
        for c in src.conns:
            self.by_uorb.setdefault(src.uorb_name(c.gid), []).append(c.gid)
            self.by_topic[c.topic] = c.gid
        for gs in self.by_uorb.values():
            gs.sort(key=src.multi_id)

    def get(self, uorb: str) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        """(stamps [ns] sorted, nonzero; fields in that order) of instance 0, or None."""
        gs = self.by_uorb.get(uorb)
        return None if not gs else self.of_gid(gs[0])

    def of_gid(self, g: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        t = self.src.timestamps_ns(g)
        keep = np.flatnonzero(t > 0)
        keep = keep[np.argsort(t[keep], kind="stable")]
        return t[keep], {k: np.asarray(v)[keep] for k, v in self.src.arrays(g).items()}


def _position(d: dict[str, np.ndarray]) -> np.ndarray | None:
    p = _vec(d, "position")  # VehicleOdometry since PX4 v1.14
    if p is None and all(k in d for k in ("x", "y", "z")):
        p = np.column_stack([np.asarray(d[k], dtype=float) for k in ("x", "y", "z")])
    return p


def _velocity(uorb: str, d: dict[str, np.ndarray], ok: np.ndarray, R: np.ndarray
              ) -> np.ndarray:
    """The velocity a pose topic carries [m/s, world NED] at its samples ``ok``, NaN where it
    has none: vehicle_local_position's vx, vy, vz where v_xy_valid (x, y) and v_z_valid (z)
    are set; vehicle_odometry's (and the mocap / visual odometry's) ``velocity`` (or vx, vy,
    vz), in the world frame (velocity_frame NED or FRD, the pose's) or rotated into it by R
    (BODY_FRD)."""
    n = int(ok.sum())
    v = _vec(d, "velocity")
    if v is None and all(k in d for k in ("vx", "vy", "vz")):
        v = np.column_stack([np.asarray(d[k], dtype=float) for k in ("vx", "vy", "vz")])
    if v is None:
        return np.full((n, 3), np.nan)
    v = np.array(v, dtype=float)
    if uorb == "vehicle_local_position":
        for flag, cols in (("v_xy_valid", slice(0, 2)), ("v_z_valid", slice(2, 3))):
            if flag in d:
                bad = ~np.asarray(d[flag]).astype(bool)
                v[bad, cols] = np.nan
        return v[ok]
    v = v[ok]
    frame = np.asarray(d["velocity_frame"])[ok] if "velocity_frame" in d else None
    if frame is not None:  # 1 NED, 2 FRD (a world frame: the pose's), 3 body FRD
        body = frame == 3
        v[body] = np.einsum("nij,nj->ni", R[body], v[body])
        v[(frame != 1) & (frame != 2) & ~body] = np.nan
    return v


def valid_position(uorb: str, d: dict[str, np.ndarray]) -> np.ndarray:
    """The samples of a pose topic that hold a position: finite, and for the EKF's
    vehicle_local_position with xy_valid and z_valid set."""
    p = _position(d)
    if p is None:
        return np.zeros(0, dtype=bool)
    ok = np.isfinite(p).all(axis=1)
    if uorb == "vehicle_local_position":
        for flag in ("xy_valid", "z_valid"):
            if flag in d:
                ok &= np.asarray(d[flag]).astype(bool)
    return ok


def unusable(src: Any, role: str, topic: str) -> str:
    """Why ``role`` cannot be read from ``topic`` at all ("" when it can): a pose topic with no
    valid position sample."""
    tp = _Topics(src)
    g = tp.by_topic.get(topic)
    if g is None or role not in ("mocap_vehicle", "mocap_target"):
        return ""
    uorb = src.uorb_name(g)
    if uorb == "landing_target_pose":
        return ""
    t, d = tp.of_gid(g)
    if not t.size:
        return f"{topic} has no record with a time stamp"
    if valid_position(uorb, d).any():
        return ""
    flags = [f for f in ("xy_valid", "z_valid") if f in d and not np.asarray(d[f]).any()]
    if flags:
        return (f"{topic}: {' and '.join(flags)} 0 in all {t.size} samples (the EKF had no "
                "position there: x = y = 0 is no measurement); no vehicle position")
    return f"{topic}: no finite position in its {t.size} samples"


def role_arrays(src: Any, role: str, topic: str, scale: tuple[float, np.ndarray]
                ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """(stamps [ns] sorted, fields, notes) of ``role`` read from the ULog topic ``topic``.
    ``scale``: (N per unit thrust, N m per unit torque (3,)) for commands."""
    tp = _Topics(src)
    notes: list[str] = []
    g = tp.by_topic.get(topic)
    if g is None:
        raise KeyError(topic)
    uorb = src.uorb_name(g)
    n_all = int(src.timestamps_ns(g).size)
    t, d = tp.of_gid(g)
    if t.size < n_all:
        notes.append(f"{topic}: {n_all - t.size} records stamped 0 (no time) dropped")

    def attitude_at(tt: np.ndarray) -> np.ndarray:
        att = tp.get("vehicle_attitude")
        q = None if att is None else _vec(att[1], "q", 4)
        if att is None or q is None:
            notes.append(f"role {role}: no vehicle_attitude in the log: R is NaN")
            return np.full((tt.size, 3, 3), np.nan)
        R = slerp_rows(tt, att[0], quat_wxyz_to_R(q))
        bad = int(np.isnan(R[:, 0, 0]).sum())
        if bad and role != "imu":  # (the reader says it for the IMU)
            notes.append(f"role {role}: {bad} of {tt.size} samples outside vehicle_attitude's "
                         "span or across its gaps: R is NaN there")
        return R

    if role == "imu":
        return _imu(tp, uorb, topic, t, d, attitude_at, notes)
    if role in ("mocap_vehicle", "mocap_target"):
        if uorb == "landing_target_pose":
            p = np.column_stack([np.asarray(d[k], dtype=float) for k in ("x_abs", "y_abs",
                                                                          "z_abs")])
            if "abs_pos_valid" in d:
                ok = np.asarray(d["abs_pos_valid"]).astype(bool)
                if not ok.all():
                    notes.append(f"landing_target_pose: {int((~ok).sum())} samples without a "
                                 "valid absolute position dropped")
                t, p = t[ok], p[ok]
            R = np.broadcast_to(np.eye(3), (t.size, 3, 3)).copy()
            return t, {"p": p, "R": R}, notes
        ok = valid_position(uorb, d)
        pos = _position(d)
        if pos is None:
            raise ValueError(f"{topic} has no position (x, y, z or position[0..2])")
        if not ok.all():
            flags = " / ".join(f for f in ("xy_valid", "z_valid") if f in d)
            notes.append(f"{topic}: {int((~ok).sum())} of {ok.size} samples without a valid "
                         f"position ({flags + ' 0 or ' if flags else ''}non-finite) dropped")
        t, p = t[ok], pos[ok]
        q = _vec(d, "q", 4)
        R = attitude_at(t)
        if q is not None:  # the pose's own attitude where it has one
            Rq = quat_wxyz_to_R(q[ok])
            own = np.isfinite(Rq[:, 0, 0])
            R[own] = Rq[own]
        if uorb in EXTERNAL_POSE_TOPICS:
            frame = int(np.asarray(d.get("pose_frame", d.get("local_frame", [1])))[0]) \
                if t.size else 1
            if "pose_frame" in d and frame == 2:
                notes.append(f"{topic}: pose_frame FRD (a world frame of arbitrary heading, "
                             "z down), not NED")
        return t, {"p": p, "R": R, "v": _velocity(uorb, d, ok, R)}, notes
    if role == "command":
        return _command(tp, uorb, topic, t, d, scale, notes)
    if role == "rate_setpoint":
        v = np.column_stack([np.asarray(d[k], dtype=float) for k in ("roll", "pitch", "yaw")])
        return t, {"v": v}, notes
    raise ValueError(f"role {role} cannot be read from the ULog topic {topic}")


def _imu(tp: _Topics, uorb: str, topic: str, t: np.ndarray, d: dict[str, np.ndarray],
         attitude_at: Any, notes: list[str]
         ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    if uorb == "sensor_combined":
        omega = _vec(d, "gyro_rad")
        acc = _vec(d, "accelerometer_m_s2")
        if omega is None or acc is None:
            raise ValueError(f"{topic} has no gyro_rad / accelerometer_m_s2")
        # the accelerometer's sample time: timestamp + accelerometer_timestamp_relative [us]
        # (PX4's RELATIVE_TIMESTAMP_INVALID, INT32_MAX, where it has none)
        rel = np.asarray(d.get("accelerometer_timestamp_relative", np.zeros(t.size)),
                         dtype=np.int64)
        ok = (rel != 2**31 - 1) & np.isfinite(acc).all(axis=1)
        ta = t[ok] + rel[ok] * 1000
        o = np.argsort(ta, kind="stable")
        accel = (_interp(t, ta[o], acc[ok][o]) if (rel[ok] != 0).any() else
                 np.where(ok[:, None], acc, np.nan))
        R = attitude_at(t)
        att = tp.get("vehicle_attitude")
        att_hz = _rate_hz(att[0]) if att is not None else 0.0
        notes.append(f"imu: {topic} at {_rate_hz(t):.0f} Hz (gyro_rad, accelerometer_m_s2), "
                     f"attitude from vehicle_attitude ({att_hz:.0f} Hz) slerped to its stamps")
        return t, {"R": R, "omega": omega, "accel": accel}, notes
    q = _vec(d, "q", 4)
    if q is None:
        raise ValueError(f"{topic} has no q[0..3]")
    R = quat_wxyz_to_R(q)
    omega = np.full((t.size, 3), np.nan)
    accel = np.full((t.size, 3), np.nan)
    av = tp.get("vehicle_angular_velocity")
    sc = tp.get("sensor_combined")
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


def _command(tp: _Topics, uorb: str, topic: str, t: np.ndarray, d: dict[str, np.ndarray],
             scale: tuple[float, np.ndarray], notes: list[str]
             ) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    f_scale, tau_scale = scale
    if uorb == "actuator_controls_0":
        u = _vec(d, "control", 4)
        if u is None:
            raise ValueError(f"{topic} has no control[0..3]")
        return t, {"f": u[:, 3] * f_scale, "tau": u[:, 0:3] * tau_scale}, notes
    thr = _vec(d, "xyz")
    if thr is None:
        raise ValueError(f"{topic} has no xyz[0..2]")
    # normalised thrust along body z (FRD: up is -z); the paper's f is positive up
    f = -thr[:, 2] * f_scale
    tq = tp.get("vehicle_torque_setpoint")
    if tq is not None and _vec(tq[1], "xyz") is not None:
        tau = _zoh_rows(t, tq[0], _vec(tq[1], "xyz")) * tau_scale  # type: ignore[arg-type]
    else:
        tau = np.full((t.size, 3), np.nan)
        notes.append("command: no vehicle_torque_setpoint: torque not compared")
    return t, {"f": f, "tau": tau}, notes


# -----------------------------------------------------------------------------------------
# what the log's own parameters say about its commands' scale


def hover_thrust(src: Any) -> tuple[float, str] | None:
    """The normalised thrust that holds the vehicle in hover, and where it comes from: PX4's
    in-flight hover thrust estimate (``hover_thrust_estimate``, its valid samples' median)
    where the controller uses it (``MPC_USE_HTE`` not 0), else the ``MPC_THR_HOVER``
    parameter; None when the log has neither."""
    use_hte = src.parameter("MPC_USE_HTE")
    est = _Topics(src).get("hover_thrust_estimate")
    if est is not None and use_hte != 0 and "hover_thrust" in est[1]:
        h = np.asarray(est[1]["hover_thrust"], dtype=float)
        ok = np.isfinite(h) & (h > 0.05) & (h < 1.0)
        if "valid" in est[1]:
            ok &= np.asarray(est[1]["valid"]).astype(bool)
        if ok.any():
            return float(np.median(h[ok])), (f"the log's hover_thrust_estimate (median of its "
                                              f"{int(ok.sum())} valid samples)")
    p = src.parameter("MPC_THR_HOVER")
    if p is not None and 0.05 < p < 1.0:
        return p, "the log's MPC_THR_HOVER parameter"
    return None


def _rotor_geometry(src: Any) -> tuple[float, float, float] | None:
    """(mean |y|, mean |x| of the rotors [m], mean moment ratio KM [m]) of a four-rotor
    control allocation (``CA_ROTOR_COUNT`` 4, ``CA_ROTORn_PX/PY/KM``), or None."""
    if src.parameter("CA_ROTOR_COUNT") not in (None, 4.0):
        return None
    vals = [[src.parameter(f"CA_ROTOR{i}_{k}") for k in ("PX", "PY", "KM")] for i in range(4)]
    if any(v is None for row in vals for v in row):
        return None
    a = np.abs(np.array(vals, dtype=float))
    if not (a[:, :2] > 0).all():
        return None
    return float(a[:, 1].mean()), float(a[:, 0].mean()), float(a[:, 2].mean())


def adapt_log(log: Any) -> None:
    """The ULog-specific part of opening a log (``log`` a quadlog.bagio.reader.Log whose
    roles are resolved): pose roles without a single valid position are not offered (an error
    when the user mapped them); the EKF's vehicle_local_position as the vehicle's pose is a
    warning (info, the summary's warnings and whatif.json carry it); and where ``[vehicle]
    thrust_scale_N`` is not set and the log has a hover thrust (:func:`hover_thrust`), the
    normalised commands are scaled by m g / hover thrust, the torque by the quad-X model at
    that per-motor thrust (with the log's rotor geometry where it has it), saying so in
    ``log.thrust_scale_from`` / ``log.torque_scale_from``."""
    from quadlog.errors import MissingTopicError

    src = log._src
    for role in ("mocap_vehicle", "mocap_target"):
        topic = log.roles.get(role)
        why = unusable(src, role, topic) if topic else ""
        if not why:
            continue
        how = log.role_why.get(role, "")
        if how.startswith(("--", "config")):
            raise MissingTopicError(f"role {role} ({how}): {why}", path=log.path)
        del log.roles[role]
        log.topics[topic].role = None
        log._note(f"role {role}: {why}")
        if role == "mocap_vehicle":  # the profile's next candidate that has a position
            for cand in log.profile.topics.get(role, ()):
                c = next((n for n in (cand, f"{cand}.0") if n in log.topics), None)
                if c and c != topic and log.topics[c].role is None and not unusable(
                        src, role, c) and log.topics[c].msgtype.endswith(
                        tuple(EXTERNAL_POSE_TOPICS + EKF_TOPICS)):
                    log.roles[role] = c
                    log.topics[c].role = role
                    log.role_why[role] = f"profile {log.profile.name} (after {topic})"
                    break
    mv = log.roles.get("mocap_vehicle")
    if mv is not None and log.topics[mv].msgtype.split("/", 1)[1] in EKF_TOPICS:
        log._warn(f"the vehicle's pose is {mv}, PX4's EKF estimate (mocap-aided only when "
                  "mocap feeds the EKF), not raw motion capture: truth figures compare the "
                  "replay with the onboard estimate")
    if "command" not in log.roles or log.vehicle.thrust_scale_N > 0:
        return
    got = hover_thrust(src)
    if got is None:
        return
    hover, where = got
    v = log.vehicle
    f_scale = v.m * v.g / hover
    t_max = f_scale / 4.0
    geo = _rotor_geometry(src)
    if geo is not None:
        ay, ax, km = geo
        model = (2.0 * ay * t_max, 2.0 * ax * t_max, 2.0 * km * t_max)
        geo_txt = "the log's rotor geometry CA_ROTORn_PX/PY/KM"
    else:
        arm = np.sqrt(2.0) * v.arm_length * t_max
        model = (float(arm), float(arm), 2.0 * v.yaw_moment_coeff * t_max)
        geo_txt = "[vehicle] arm_length, yaw_moment_coeff"
    tau = tuple(g if g > 0 else m for g, m in zip(v.torque_scale_Nm, model, strict=True))
    log.vehicle = replace(v, thrust_scale_N=f_scale, torque_scale_Nm=tau)
    log.thrust_scale_from = (f"m g / hover thrust {hover:.3g}: {where}, m = {v.m:g} kg from "
                             "[vehicle] m; a thrust linear in the command")
    if not all(g > 0 for g in v.torque_scale_Nm):
        log.torque_scale_from = (f"quad-X model at {t_max:.3g} N per motor with {geo_txt}; "
                                 "an assumption about PX4's torque normalisation")
