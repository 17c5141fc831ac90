"""The log's own records for the report: its text messages (ULog logged messages, rosout,
mavros / PX4 status text: role ``log_messages``) and its battery (role ``battery``: voltage,
current, remaining charge), read on the log's clock.

``log_records(log, roles) -> {"log_messages": {...}, "battery": {...}}`` with only what the log
has; each read that fails is a note in ``notes`` (the report says what was skipped), never an
error: the report must not stop a replay.

Severity levels are put on one scale, syslog's (0 emergency ... 7 debug), whatever the source:
ULog and MAVLink use it already; rosgraph_msgs/Log's 1/2/4/8/16 and rcl_interfaces/Log's
10/20/30/40/50 (DEBUG, INFO, WARN, ERROR, FATAL) map to 7, 6, 4, 3, 2.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

LEVEL_NAMES = {0: "emergency", 1: "alert", 2: "critical", 3: "error", 4: "warning",
               5: "notice", 6: "info", 7: "debug"}
_ROS1 = {1: 7, 2: 6, 4: 4, 8: 3, 16: 2}
_ROS2 = {10: 7, 20: 6, 30: 4, 40: 3, 50: 2}
#: at most this many messages are kept (the newest dropped, and the report says so)
MAX_MESSAGES = 2000

#: (message type prefix, text field, level field, level map, name field)
_MSG_FIELDS = (
    ("rosgraph_msgs", "msg", "level", _ROS1, "name"),
    ("rcl_interfaces", "msg", "level", _ROS2, "name"),
    ("mavros_msgs", "text", "severity", None, None),
    ("px4_msgs", "text", "severity", None, None),
)
#: (message type prefix, voltage, current, remaining charge [0, 1])
_BATTERY_FIELDS = (
    ("sensor_msgs", "voltage", "current", "percentage"),
    ("px4_msgs", "voltage_v", "current_a", "remaining"),
    ("px4_ulog", "voltage_v", "current_a", "remaining"),
)


#: terminal colour codes some autopilots put in their messages (PX4's "\x1b[32mReady...")
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def _text(v: Any) -> str:
    """A message's text: bytes / a uint8 array up to its first NUL, terminal colour codes
    removed."""
    if isinstance(v, (bytes, bytearray)):
        v = bytes(v).split(b"\0")[0].decode("utf-8", "replace")
    elif isinstance(v, (list, tuple, np.ndarray)) and len(v) and not isinstance(v[0], str):
        v = bytes(int(x) for x in v).split(b"\0")[0].decode("utf-8", "replace")
    return _ANSI.sub("", str(v))


def _msgtype(log: Any, topic: str) -> str:
    topics = getattr(log, "topics", {}) or {}
    t = topics.get(topic) or topics.get(f"{topic}.0")
    if isinstance(t, str):
        return t
    return str(getattr(t, "msgtype", "") or getattr(t, "type", "") or "")


def ulog_messages(log: Any) -> dict[str, Any] | None:
    """A ULog's logged messages ('L' records, pyulog's ``logged_messages``) or None."""
    src = getattr(log, "_src", None)
    u = getattr(src, "ulog", None)
    msgs = getattr(u, "logged_messages", None)
    if not msgs:
        return None
    t = np.array([int(m.timestamp) * 1000 for m in msgs], dtype=np.int64)
    lv = np.array([int(m.log_level) & 7 for m in msgs], dtype=np.int64)
    text = [_text(m.message) for m in msgs]
    return {"t_ns": t, "level": lv, "text": text, "name": [""] * len(text),
            "source": "ULog logged messages"}


def _ros_messages(log: Any, topic: str) -> dict[str, Any] | None:
    mt = _msgtype(log, topic)
    spec = next((f for f in _MSG_FIELDS if mt.startswith(f[0])), None)
    if spec is None:
        raise ValueError(f"{topic} is {mt or 'of an unknown type'}, not a log message type")
    _, tf, lf, lmap, nf = spec
    ts, texts, levels, names = [], [], [], []
    for t, m in log.iter_messages(topic):
        ts.append(int(t))
        texts.append(_text(getattr(m, tf, "")))
        lv = int(getattr(m, lf, 6) or 0)
        levels.append(lmap.get(lv, 6) if lmap is not None else lv & 7)
        names.append(str(getattr(m, nf, "") or "") if nf else "")
    if not ts:
        return None
    order = np.argsort(np.asarray(ts, dtype=np.int64), kind="stable")
    return {"t_ns": np.asarray(ts, dtype=np.int64)[order],
            "level": np.asarray(levels, dtype=np.int64)[order],
            "text": [texts[i] for i in order], "name": [names[i] for i in order],
            "source": f"{topic} ({mt})"}


def _battery(log: Any, topic: str) -> dict[str, Any] | None:
    from quadlog.bagio.fields import topic_fields

    mt = _msgtype(log, topic) or ("px4_ulog/" if getattr(log, "format", "") == "ulog" else "")
    spec = next((f for f in _BATTERY_FIELDS if mt.startswith(f[0])), None)
    if spec is None:
        raise ValueError(f"{topic} is {mt or 'of an unknown type'}, not a battery type")
    _, vf, cf, rf = spec
    t, cols = topic_fields(log, topic, [vf, cf, rf])
    if not len(t):
        return None
    out: dict[str, Any] = {"t_ns": np.asarray(t, dtype=np.int64), "source": f"{topic} ({mt})"}
    for key, f in (("voltage_v", vf), ("current_a", cf), ("remaining", rf)):
        a = cols.get(f)
        if a is not None:
            a = np.asarray(a, dtype=float)
            a[~np.isfinite(a)] = np.nan
            out[key] = a
    return out if any(k in out for k in ("voltage_v", "current_a", "remaining")) else None


def log_records(log: Any, roles: dict[str, str]) -> dict[str, Any]:
    """The report's ``log_messages`` and ``battery`` extras (module docstring), and ``notes``
    for what could not be read."""
    out: dict[str, Any] = {}
    notes: list[str] = []
    try:
        msgs = None
        if "log_messages" in roles:
            msgs = _ros_messages(log, roles["log_messages"])
        if msgs is None and getattr(log, "format", "") == "ulog":
            msgs = ulog_messages(log)
        if msgs is not None:
            n = len(msgs["text"])
            if n > MAX_MESSAGES:
                notes.append(f"the log has {n} messages: the first {MAX_MESSAGES} are listed")
                msgs = {k: (v[:MAX_MESSAGES] if not isinstance(v, str) else v)
                        for k, v in msgs.items()}
            out["log_messages"] = msgs
    except Exception as err:  # noqa: BLE001 - the report's extras must not stop a replay
        notes.append(f"log messages not read: {type(err).__name__}: {err}")
    try:
        topic = roles.get("battery")
        if topic is None and getattr(log, "format", "") == "ulog" and "battery_status" in (
                getattr(log, "topics", {}) or {}):
            topic = "battery_status"
        if topic is not None:
            bat = _battery(log, topic)
            if bat is not None:
                out["battery"] = bat
    except Exception as err:  # noqa: BLE001
        notes.append(f"battery not read: {type(err).__name__}: {err}")
    start = getattr(log, "start_ns", None)
    for key in ("log_messages", "battery"):
        if key in out and isinstance(start, int):  # seconds from the log start: the phases'
            out[key]["t_log_s"] = (np.asarray(out[key]["t_ns"], dtype=np.int64) - start) * 1e-9
    if notes:
        out["log_records_notes"] = notes
    return out
