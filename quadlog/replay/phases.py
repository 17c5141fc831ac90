"""A log's flight phases and the analysis window (quadlog.metrics.phases on what the log has).

    from quadlog.replay.phases import flight_phases, flight_window
    ph = flight_phases(log, cfg)                       # FlightPhases, seconds from the log start
    ph, win = flight_window(log, cfg, from_="takeoff", to=None, whole_log=False)

In this order: PX4's own state (ULog ``vehicle_status`` + ``vehicle_land_detected``, or the
ROS2 bridge's ``/fmu/out/...`` of the same), mavros' (``/mavros/state`` +
``/mavros/extended_state``), else the thrust of the command role and the height of the
vehicle's pose (truth, else mocap) by :data:`quadlog.metrics.phases.MOTION_RULE`. Used by the
replay, the what-if, the batch and ``quadlog info``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadlog.config import Config
from quadlog.errors import UsageError
from quadlog.metrics.phases import (
    MAV_LANDED_AIRBORNE,
    MAV_LANDED_ON_GROUND,
    PX4_ARMED,
    FlightPhases,
    Window,
    mode_name,
    phases_from_motion,
    phases_from_states,
)

PX4_STATUS = ("vehicle_status", "/fmu/out/vehicle_status", "/fmu/out/vehicle_status_v1")
PX4_LAND = ("vehicle_land_detected", "/fmu/out/vehicle_land_detected")
MAVROS_STATE = "/mavros/state"
MAVROS_EXTENDED = "/mavros/extended_state"


def _first(log: Any, names: tuple[str, ...]) -> str | None:
    topics = getattr(log, "topics", {}) or {}
    return next((n for n in names if n in topics), None)


def _secs(log_ns: np.ndarray, start_ns: int) -> np.ndarray:
    return np.round((np.asarray(log_ns, dtype=np.int64) - start_ns) * 1e-9, 6)


def _px4(log: Any, start_ns: int, end_s: float) -> FlightPhases | None:
    from quadlog.bagio.fields import topic_fields

    st, ld = _first(log, PX4_STATUS), _first(log, PX4_LAND)
    if st is None and ld is None:
        return None
    armed = modes = landed = None
    used = []
    if st is not None:
        t, c = topic_fields(log, st, ["arming_state", "nav_state"])
        if "arming_state" in c and t.size:
            armed = (_secs(t, start_ns), c["arming_state"] == PX4_ARMED)
            used.append(f"{st}.arming_state")
        if "nav_state" in c and t.size:
            modes = (_secs(t, start_ns), [mode_name(int(x)) for x in c["nav_state"]])
            used.append(f"{st}.nav_state")
    if ld is not None:
        t, c = topic_fields(log, ld, ["landed", "ground_contact"])
        if "landed" in c and t.size:
            on = c["landed"] != 0
            if "ground_contact" in c:
                on = touchdown(on, c["ground_contact"] != 0)
                used.append(f"{ld}.landed (touchdown at ground_contact)")
            else:
                used.append(f"{ld}.landed")
            landed = (_secs(t, start_ns), on)
    if armed is None and landed is None:
        return None
    ph = phases_from_states(end_s, armed=armed, landed=landed, modes=modes,
                            source=" + ".join(used))
    return _lift_off(log, ph, start_ns)


#: PX4 takeoff_status.takeoff_state: 4 RAMPUP (thrust ramping up on the ground), 5 FLIGHT
PX4_TAKEOFF_FLIGHT = 5


def _lift_off(log: Any, ph: FlightPhases, start_ns: int) -> FlightPhases:
    """PX4's land detector clears ``landed`` when the takeoff starts, while the thrust still
    ramps up on the ground (takeoff_status RAMPUP): the vehicle lifts off when takeoff_state
    turns FLIGHT. Each airborne interval starts there when the log has takeoff_status; the
    land detector's moment stays an event, ``not_landed``."""
    from dataclasses import replace

    from quadlog.bagio.fields import topic_fields
    from quadlog.metrics.phases import Event

    topic = _first(log, ("takeoff_status", "/fmu/out/takeoff_status"))
    if topic is None or not ph.airborne:
        return ph
    t, c = topic_fields(log, topic, ["takeoff_state"])
    if "takeoff_state" not in c or not t.size:
        return ph
    ts = _secs(t, start_ns)
    flight = c["takeoff_state"].astype(int) == PX4_TAKEOFF_FLIGHT
    air, extra, moved = [], [], {}
    for a, b in ph.airborne:
        k = int(np.searchsorted(ts, a, side="right")) - 1
        later = np.flatnonzero(flight & (ts > a) & (ts < b))
        if (k >= 0 and flight[k]) or not later.size:  # in flight already, or no FLIGHT
            air.append((a, b))
            continue
        lift = float(ts[later[0]])
        air.append((lift, b))
        moved[a] = lift
        extra.append(Event("not_landed", a, f"{ph.source}: landed cleared during the "
                                            "thrust ramp-up"))
    if not moved:
        return ph
    events = [Event("takeoff", moved[e.t_s], f"{topic}.takeoff_state FLIGHT")
              if e.name == "takeoff" and e.t_s in moved else e for e in ph.events] + extra
    return replace(ph, airborne=tuple(air),
                   events=tuple(sorted(events, key=lambda e: (e.t_s, e.name))),
                   source=f"{ph.source} + {topic}.takeoff_state (lift-off at FLIGHT)")


def touchdown(landed: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """PX4's land detector declares ``landed`` in stages, about a second after the vehicle
    touches down (ground_contact, then maybe_landed, then landed); it declares the takeoff
    (``landed`` False) while the vehicle still touches the ground. On the ground here: landed,
    or from the first ground contact after a time in the air (not landed and no contact) until
    the next takeoff. Per sample, in time order."""
    out = np.asarray(landed, dtype=bool).copy()
    contact = np.asarray(contact, dtype=bool)
    lifted = False
    for k in range(out.size):
        if out[k]:
            lifted = False
        elif not contact[k]:
            lifted = True
        elif lifted:  # contact again after a time off the ground: touchdown
            out[k] = True
            # stays on the ground until the land detector releases it (landed False again)
            j = k + 1
            while j < out.size and not out[j] and contact[j]:
                out[j] = True
                j += 1
    return out


def _mavros(log: Any, start_ns: int, end_s: float) -> FlightPhases | None:
    from quadlog.bagio.fields import topic_fields

    topics = getattr(log, "topics", {}) or {}
    if MAVROS_STATE not in topics and MAVROS_EXTENDED not in topics:
        return None
    armed = modes = landed = None
    used = []
    if MAVROS_STATE in topics:
        t, c = topic_fields(log, MAVROS_STATE, ["armed", "mode"])
        if "armed" in c and t.size:
            armed = (_secs(t, start_ns), c["armed"] != 0)
            used.append(f"{MAVROS_STATE}.armed")
        if "mode" in c and t.size:
            modes = (_secs(t, start_ns), [mode_name(str(x)) for x in c["mode"]])
            used.append(f"{MAVROS_STATE}.mode")
    if MAVROS_EXTENDED in topics:
        t, c = topic_fields(log, MAVROS_EXTENDED, ["landed_state"])
        if "landed_state" in c and t.size:
            ls = c["landed_state"].astype(int)
            known = np.isin(ls, (MAV_LANDED_ON_GROUND, *MAV_LANDED_AIRBORNE))
            if known.any():
                landed = (_secs(t, start_ns)[known], ls[known] == MAV_LANDED_ON_GROUND)
                used.append(f"{MAVROS_EXTENDED}.landed_state")
    if armed is None and landed is None:
        return None
    return phases_from_states(end_s, armed=armed, landed=landed, modes=modes,
                              source=" + ".join(used))


def _stream(log: Any, streams: Any, role: str) -> Any:
    roles = getattr(log, "roles", {}) or {}
    if role not in roles:
        return None
    got = getattr(streams, "_got", {}) if streams is not None else {}
    if role in got:
        return got[role]
    return log.read(role, stamps="log")


def _motion(log: Any, cfg: Config, start_ns: int, end_s: float,
            streams: Any = None) -> FlightPhases:
    cmd = _stream(log, streams, "command")
    if cmd is None or not len(cmd.log_ns):
        return FlightPhases(source="no arming or landed state (PX4 vehicle_status / "
                                   "vehicle_land_detected, mavros state) and no commanded "
                                   "thrust in the log: the flight phases are unknown",
                            end_s=end_s, known=False)
    f = np.asarray(cmd.f, dtype=float)
    if getattr(log, "command_convention", "wrench") == "wrench":
        hover = cfg.vehicle.m * cfg.vehicle.g
        how = f"hover m g = {hover:.3g} N"
    else:
        fin = f[np.isfinite(f)]
        top = float(np.max(fin)) if fin.size else 0.0
        lvl = fin[fin > 0.25 * top] if top > 0 else fin
        hover = float(np.median(lvl)) if lvl.size else 0.0
        how = (f"hover estimated {hover:.3g} N: the median of the normalised thrust above a "
               "quarter of its peak")
    height = None
    for role in ("truth_vehicle", "mocap_vehicle"):
        pose = _stream(log, streams, role)
        if pose is not None and len(pose.log_ns):
            height = (_secs(pose.log_ns, start_ns), -np.asarray(pose.p, dtype=float)[:, 2])
            how += f", height {log.roles[role]}"
            break
    return phases_from_motion(_secs(cmd.log_ns, start_ns), f, hover, end_s, height=height,
                              source=f"{log.roles['command']}; {how}")


def flight_phases(log: Any, cfg: Config | None = None, streams: Any = None) -> FlightPhases:
    """The log's flight phases (module docstring); ``streams``: an already-read
    quadlog.replay.inputs._Streams whose command / pose streams are reused."""
    cfg = cfg or Config()
    start_ns = getattr(log, "start_ns", None)
    if start_ns is None:
        return FlightPhases(source="an empty log", end_s=0.0, known=False)
    end_s = float(getattr(log, "duration_s", 0.0) or 0.0)
    for reader in (_px4, _mavros):
        ph = reader(log, int(start_ns), end_s)
        if ph is not None:
            return ph
    return _motion(log, cfg, int(start_ns), end_s, streams)


def flight_window(log: Any, cfg: Config | None = None, from_: str | float | None = None,
                  to: str | float | None = None, whole_log: bool = False,
                  streams: Any = None) -> tuple[FlightPhases, Window]:
    """(phases, window) for ``--from`` / ``--to`` / ``--whole-log`` (FlightPhases.window);
    a bad event name or an empty window is a UsageError (exit 2) naming the log's events."""
    ph = flight_phases(log, cfg, streams)
    try:
        return ph, ph.window(from_, to, whole_log)
    except ValueError as err:
        raise UsageError(str(err), path=getattr(log, "path", None)) from None


def t_log_s(stamp_ns: np.ndarray, log: Any) -> np.ndarray:
    """Seconds from the log start of log-time stamps [ns] (traces' ``t_log_s``)."""
    start = getattr(log, "start_ns", None) or 0
    return _secs(stamp_ns, int(start))


def command_window(log: Any, win: Any, cmd: Any) -> tuple[float | None, float | None]:
    """(t0_s, t1_s) of the analysis window ``win`` (:func:`flight_window`) as the command
    stamps within it, seconds from the first command stamp (None: from the first / to the
    last; both None without commands, with fewer than two in the window, or when it covers
    them all). The what-if's reconstruction window and the replay's mocap clock fit (on the
    same window, so that the two fits are one) both take it from here."""
    if cmd is None or not len(cmd.stamp_ns) or win is None or not win.flying:
        return None, None
    ns = np.asarray(cmd.stamp_ns, dtype=np.int64)
    m = win.mask(t_log_s(np.asarray(cmd.log_ns), log))
    if int(m.sum()) < 2 or m.all():
        return None, None
    base = int(ns.min())
    return float((ns[m].min() - base) * 1e-9), float((ns[m].max() - base) * 1e-9)
