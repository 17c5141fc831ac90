"""Tracking against the log's own setpoints, for a flight another controller flew (PX4's,
mavros'): the paper's s_d is not that controller's reference, its position setpoints are.

    d = setpoint_tracking(log, window, band_m, streams=None)

Setpoints, the first the log has with finite positions in the window: PX4 ``trajectory_setpoint``
(position[0..2]), ``vehicle_local_position_setpoint`` (x, y, z) (ULog, NED), the ROS 2 bridge's
``/fmu/in/trajectory_setpoint`` (position, NED), mavros ``/mavros/setpoint_position/local``
(PoseStamped) and ``/mavros/setpoint_raw/local`` (PositionTarget) (ENU, converted). Each
vehicle position sample (role mocap_vehicle, paper frames) inside the window is compared with
the newest setpoint at or before it (a controller holds its setpoint). Returns {reference,
topic, n, rmse_m, max_m, max_time_s (from the log start), within_band_share, band_m}, or
{reference: None, reason} when there is nothing to compare.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: (topic, fields, frame) in the order they are tried
SOURCES: tuple[tuple[str, tuple[str, str, str], str], ...] = (
    ("trajectory_setpoint", ("position[0]", "position[1]", "position[2]"), "ned"),
    ("vehicle_local_position_setpoint", ("x", "y", "z"), "ned"),
    ("/fmu/in/trajectory_setpoint", ("position", "", ""), "ned"),
    ("/mavros/setpoint_position/local",
     ("pose.position.x", "pose.position.y", "pose.position.z"), "enu"),
    ("/mavros/setpoint_raw/local", ("position.x", "position.y", "position.z"), "enu"),
)


def _read(log: Any, topic: str, fields: tuple[str, str, str]) -> tuple[np.ndarray, np.ndarray]:
    from quadlog.bagio.fields import topic_fields

    if not fields[1]:  # one array field (px4_msgs position[3])
        t, c = topic_fields(log, topic, [fields[0]])
        v = c.get(fields[0])
        if v is None or v.ndim != 2:
            return t[:0], np.zeros((0, 3))
        return t, v[:, :3]
    t, c = topic_fields(log, topic, list(fields))
    if not all(f in c for f in fields):
        return t[:0], np.zeros((0, 3))
    return t, np.column_stack([c[f] for f in fields])


def setpoint_tracking(log: Any, window: Any, band_m: float, streams: Any = None
                      ) -> dict[str, Any]:
    """See the module docstring."""
    start = getattr(log, "start_ns", None)
    topics = getattr(log, "topics", {}) or {}
    roles = getattr(log, "roles", {}) or {}
    if start is None or window is None:
        return {"reference": None, "reason": "no analysis window"}
    if "mocap_vehicle" not in roles:
        return {"reference": None, "reason": "no vehicle position (role mocap_vehicle)"}
    have = [s for s in SOURCES if s[0] in topics]
    if not have:
        names = ", ".join(s[0] for s in SOURCES)
        return {"reference": None, "reason": f"no position setpoint topic ({names})"}
    got = getattr(streams, "_got", {}) if streams is not None else {}
    pose = got.get("mocap_vehicle") or log.read("mocap_vehicle", stamps="log")
    tv = (np.asarray(pose.log_ns, dtype=np.int64) - int(start)) * 1e-9
    pv = np.asarray(pose.p, dtype=float)
    inside = window.mask(tv) & np.all(np.isfinite(pv), axis=1)
    if not inside.any():
        return {"reference": None, "reason": "no vehicle position inside the window"}
    tv, pv = tv[inside], pv[inside]
    tried = []
    for topic, fields, frame in have:
        try:
            t_ns, P = _read(log, topic, fields)
        except Exception as err:  # noqa: BLE001 - the next source, with the reason kept
            tried.append(f"{topic}: {type(err).__name__}: {err}")
            continue
        if frame == "enu":  # ENU -> the paper's NED
            P = np.column_stack([P[:, 1], P[:, 0], -P[:, 2]])
        ts = (np.asarray(t_ns, dtype=np.int64) - int(start)) * 1e-9
        i = np.searchsorted(ts, tv, side="right") - 1
        ok = i >= 0
        sp = np.full_like(pv, np.nan)
        sp[ok] = P[i[ok]]
        fin = np.all(np.isfinite(sp), axis=1)
        if not fin.any():
            tried.append(f"{topic}: no finite position setpoint in the window")
            continue
        e = np.linalg.norm(pv[fin] - sp[fin], axis=1)
        k = int(np.argmax(e))
        return {"reference": f"the log's own setpoints ({topic})", "topic": topic,
                "n": int(fin.sum()), "rmse_m": float(np.sqrt(np.mean(e * e))),
                "max_m": float(e[k]), "max_time_s": float(tv[fin][k]),
                "within_band_share": float(np.mean(e <= band_m)), "band_m": float(band_m),
                "coverage_share": float(fin.mean())}
    return {"reference": None, "reason": "; ".join(tried)}
