"""A minimal PX4 ULog writer for tests (the file format of docs.px4.io "ULog File Format"):
header, flag bits, formats, one info message, subscriptions and data records. Enough for
pyulog (and so quadlog) to read; written by hand so the tests need no real flight."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

_TYPES = {"uint64_t": "Q", "int64_t": "q", "float": "f", "double": "d", "uint8_t": "B",
          "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I", "int32_t": "i",
          "bool": "?"}


def _msg(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def write_ulog(path: Path, topics: dict[str, tuple[list[tuple[str, str]], dict[str, np.ndarray]]],
               start_us: int = 1_000_000, instances: dict[str, int] | None = None,
               params: dict[str, float | int] | None = None,
               instance_shift_us: int = 0) -> Path:
    """``topics``: name -> (fields [(type, name)], columns {name: (N,) or (N, k) array});
    the first field must be ``("uint64_t", "timestamp")``. ``instances``: name -> number of
    multi-instances (each gets the same data, instance k's stamps shifted by k
    ``instance_shift_us``). ``params``: parameters (a float, or an int32 for an int)."""
    instances = instances or {}
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start_us))
    out += _msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for name, (fields, _cols) in topics.items():
        fmt = f"{name}:" + "".join(f"{t} {n};" for t, n in fields)
        out += _msg(b"F", fmt.encode())
    key = b"char[7] sys_name"
    out += _msg(b"I", bytes([len(key)]) + key + b"quadlog")
    for pname, val in (params or {}).items():
        pkey = (f"int32_t {pname}" if isinstance(val, int) else f"float {pname}").encode()
        pval = struct.pack("<i", val) if isinstance(val, int) else struct.pack("<f", val)
        out += _msg(b"P", bytes([len(pkey)]) + pkey + pval)
    msg_id = 0
    records: list[tuple[int, bytes]] = []
    for name, (fields, cols) in topics.items():
        for multi in range(instances.get(name, 1)):
            out += _msg(b"A", struct.pack("<BH", multi, msg_id) + name.encode())
            n = len(cols["timestamp"])
            for i in range(n):
                parts = []
                for t, fname in fields:
                    base, _, arr = t.partition("[")
                    code = _TYPES[base]
                    v = np.asarray(cols[fname])[i]
                    if arr:
                        k = int(arr[:-1])
                        parts.append(struct.pack("<" + code * k, *np.asarray(v).ravel()[:k]))
                    else:
                        parts.append(struct.pack("<" + code, v.item() if hasattr(v, "item")
                                                 else v))
                ts = int(cols["timestamp"][i]) + (multi * instance_shift_us
                                                  if int(cols["timestamp"][i]) else 0)
                parts[0] = struct.pack("<Q", ts)
                records.append((ts, _msg(b"D", struct.pack("<H", msg_id) + b"".join(parts))))
            msg_id += 1
    for _ts, rec in sorted(records, key=lambda r: r[0]):
        out += rec
    path.write_bytes(bytes(out))
    return path


def hover_ulog(path: Path, seconds: float = 2.0, *, landing_target: bool = False,
               old_layout: bool = False, thrust_share: float | None = None,
               extra: dict | None = None, **kw: object) -> Path:
    """A synthetic PX4 flight: hovering 1 m up (NED z = -1) with a slow yaw, thrust at
    ``hover`` (normalised 0.46 of the default 32 N = 14.7 N = m g), attitude 50 Hz, local
    position 10 Hz, rates 100 Hz, sensor_combined 200 Hz, setpoints 100 Hz. ``thrust_share``:
    another normalised thrust; ``extra``: more topics, e.g. vehicle_status (ts(hz) spans the
    flight); ``kw``: passed to write_ulog (params, ...)."""
    topics = hover_topics(seconds, landing_target=landing_target, old_layout=old_layout,
                          thrust_share=thrust_share)
    topics.update(extra or {})
    return write_ulog(path, topics, **kw)  # type: ignore[arg-type]


def hover_topics(seconds: float = 2.0, *, landing_target: bool = False,
                 old_layout: bool = False, thrust_share: float | None = None) -> dict:
    """hover_ulog's topics (to change before write_ulog)."""
    def ts(hz: float) -> np.ndarray:
        return (1_000_000 + np.arange(int(seconds * hz)) * (1e6 / hz)).astype(np.uint64)

    t_att = ts(50.0)
    yaw = 0.05 * (t_att - t_att[0]) / 1e6
    q = np.column_stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw),
                         np.sin(yaw / 2)])
    t_pos = ts(10.0)
    t_av = ts(100.0)
    t_sc = ts(200.0)
    t_sp = ts(100.0)
    u_f = 1.5 * 9.81 / 32.0 if thrust_share is None else thrust_share
    topics: dict = {
        "vehicle_attitude": ([("uint64_t", "timestamp"), ("float[4]", "q")],
                             {"timestamp": t_att, "q": q}),
        "vehicle_local_position": (
            [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
             ("float", "vx"), ("float", "vy"), ("float", "vz")],
            {"timestamp": t_pos, "x": np.zeros(t_pos.size), "y": np.zeros(t_pos.size),
             "z": np.full(t_pos.size, -1.0), "vx": np.zeros(t_pos.size),
             "vy": np.zeros(t_pos.size), "vz": np.zeros(t_pos.size)}),
        "vehicle_angular_velocity": (
            [("uint64_t", "timestamp"), ("float[3]", "xyz")],
            {"timestamp": t_av, "xyz": np.tile([0.0, 0.0, 0.05], (t_av.size, 1))}),
        "sensor_combined": (
            [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"),
             ("float[3]", "accelerometer_m_s2")],
            {"timestamp": t_sc, "gyro_rad": np.tile([0.0, 0.0, 0.05], (t_sc.size, 1)),
             "accelerometer_m_s2": np.tile([0.0, 0.0, -9.81], (t_sc.size, 1))}),
    }
    if old_layout:
        ctrl = np.zeros((t_sp.size, 8))
        ctrl[:, 3] = u_f
        topics["actuator_controls_0"] = ([("uint64_t", "timestamp"), ("float[8]", "control")],
                                         {"timestamp": t_sp, "control": ctrl})
    else:
        topics["vehicle_thrust_setpoint"] = (
            [("uint64_t", "timestamp"), ("float[3]", "xyz")],
            {"timestamp": t_sp, "xyz": np.tile([0.0, 0.0, -u_f], (t_sp.size, 1))})
        topics["vehicle_torque_setpoint"] = (
            [("uint64_t", "timestamp"), ("float[3]", "xyz")],
            {"timestamp": t_sp, "xyz": np.zeros((t_sp.size, 3))})
    topics["vehicle_rates_setpoint"] = (
        [("uint64_t", "timestamp"), ("float", "roll"), ("float", "pitch"), ("float", "yaw")],
        {"timestamp": t_sp, "roll": np.zeros(t_sp.size), "pitch": np.zeros(t_sp.size),
         "yaw": np.full(t_sp.size, 0.05)})
    if landing_target:
        t_lt = ts(20.0)
        topics["landing_target_pose"] = (
            [("uint64_t", "timestamp"), ("bool", "abs_pos_valid"), ("float", "x_abs"),
             ("float", "y_abs"), ("float", "z_abs")],
            {"timestamp": t_lt, "abs_pos_valid": np.ones(t_lt.size, bool),
             "x_abs": np.full(t_lt.size, 0.1), "y_abs": np.zeros(t_lt.size),
             "z_abs": np.zeros(t_lt.size)})
    return topics


def status_topics(seconds: float, armed: bool, landed: bool, hz: float = 5.0) -> dict:
    """PX4 vehicle_status (arming_state 2 armed / 1 standby, nav_state 4 loiter) and
    vehicle_land_detected (landed, ground_contact) constant over ``seconds``, for hover_ulog's
    ``extra``."""
    t = (1_000_000 + np.arange(int(seconds * hz)) * (1e6 / hz)).astype(np.uint64)
    n = t.size
    return {
        "vehicle_status": ([("uint64_t", "timestamp"), ("uint8_t", "arming_state"),
                            ("uint8_t", "nav_state")],
                           {"timestamp": t, "arming_state": np.full(n, 2 if armed else 1),
                            "nav_state": np.full(n, 4)}),
        "vehicle_land_detected": ([("uint64_t", "timestamp"), ("bool", "landed"),
                                   ("bool", "ground_contact")],
                                  {"timestamp": t, "landed": np.full(n, landed),
                                   "ground_contact": np.full(n, landed)}),
    }
