"""A few named fields of any topic, as numpy arrays on the log's clock: what the flight phases
(autopilot state: PX4 ``vehicle_status`` / ``vehicle_land_detected``, mavros ``/mavros/state``
/ ``/mavros/extended_state``) and the logged setpoints (PX4 ``trajectory_setpoint``, mavros
setpoint topics) need, without a role of their own.

    t_ns, cols = topic_fields(log, "vehicle_status", ["arming_state", "nav_state"])
    t_ns, cols = topic_fields(log, "/mavros/state", ["armed", "mode"])
    t_ns, cols = topic_fields(log, "/mavros/setpoint_position/local",
                              ["pose.position.x", ...])

``t_ns`` is the log time [ns] (a ULog record's ``timestamp``; a bag's receive time), sorted;
``cols`` maps each field to an array (numbers as float64, strings as an object array; a field
the topic lacks is absent). ULog fields use pyulog's names (``position[0]``); ROS fields are
dotted attribute paths. A ULog topic with several instances is read at instance 0 (its bare
name means ``name.0``); ULog records stamped 0 are left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def _ulog_fields(log: Any, topic: str, fields: Sequence[str]
                 ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    src = log._src
    gids = [c.gid for c in src.conns if c.topic == topic]
    if not gids:
        raise KeyError(topic)
    g = min(gids, key=src.multi_id)
    d = src.arrays(g)
    t = src.timestamps_ns(g)
    order = np.flatnonzero(t > 0)  # (a record stamped 0 carries no time)
    order = order[np.argsort(t[order], kind="stable")]
    out = {f: np.asarray(d[f], dtype=float)[order] for f in fields if f in d}
    return t[order], out


def _get(m: Any, path: str) -> Any:
    for part in path.split("."):
        m = getattr(m, part)
    return m


def topic_fields(log: Any, topic: str, fields: Sequence[str]
                 ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """See the module docstring. KeyError when the log has no such topic."""
    topics = getattr(log, "topics", {})
    if topic not in topics and f"{topic}.0" in topics:
        topic = f"{topic}.0"  # a ULog topic logged in several instances: instance 0
    if topic not in topics:
        raise KeyError(topic)
    if getattr(log, "format", "") == "ulog":
        return _ulog_fields(log, topic, fields)
    ts: list[int] = []
    vals: dict[str, list[Any]] = {f: [] for f in fields}
    missing: set[str] = set()
    for t, m in log.iter_messages(topic):
        ts.append(int(t))
        for f in fields:
            if f in missing:
                continue
            try:
                vals[f].append(_get(m, f))
            except AttributeError:
                missing.add(f)
    t_arr = np.asarray(ts, dtype=np.int64)
    order = np.argsort(t_arr, kind="stable")
    out: dict[str, np.ndarray] = {}
    for f in fields:
        if f in missing or len(vals[f]) != len(ts):
            continue
        v = vals[f]
        if v and isinstance(v[0], str):
            out[f] = np.asarray(v, dtype=object)[order]
        else:
            out[f] = np.asarray(v, dtype=float)[order]
    return t_arr[order], out
