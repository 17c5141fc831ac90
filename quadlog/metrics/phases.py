"""Flight phases: armed / disarmed, on the ground / airborne, takeoff and landing, and the
autopilot's mode changes, on the log's clock (seconds from the log start). Pure numpy.

Two ways in, one result (:class:`FlightPhases`):

- :func:`phases_from_states`: the autopilot's own state (PX4 ``vehicle_status.arming_state``
  and ``nav_state`` with ``vehicle_land_detected.landed``; mavros ``/mavros/state`` (armed,
  mode) with ``/mavros/extended_state.landed_state``). Each state holds from its stamp to the
  next (zero-order hold), the first one back to the log start.
- :func:`phases_from_motion`: when the log has no such state, from the thrust and the vertical
  motion, with hysteresis (:data:`MOTION_RULE`): the vehicle is on the ground while its thrust
  is below half its hover thrust and it is not moving vertically (a vehicle in the air with
  less than half its weight in thrust falls: after 0.3 s it moves at more than 1.4 m/s, so
  "low thrust and still for 0.3 s" is only met on the ground); it is airborne again once it has
  risen :data:`RISE_M` above the height it rested at (or, without a height, once its thrust has
  been above 80 % of hover for 0.2 s).

The analysis window (:meth:`FlightPhases.window`) is the airborne time by default (first
takeoff to last landing); ``from_`` / ``to`` take seconds from the log start or an event name
(``takeoff``, ``landing``, ``arm``, ``disarm`` and the log's modes, e.g. ``offboard``), and
``whole_log`` opts out. A log without airborne time gives a window with ``flying`` False and
the reason ("not flying (...)"), on which no verdict is judged.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: thrust below this share of the hover thrust, with no vertical motion: on the ground
LOW_SHARE = 0.5
#: thrust above this share of the hover thrust for HOLD_UP_S: airborne (without a height)
HIGH_SHARE = 0.8
#: thrust above this share of the hover thrust: the motors spin (the "armed" of the motion rule)
SPIN_SHARE = 0.05
#: |vertical speed| below this is "still" [m/s]
STILL_MPS = 0.2
#: risen this far above the resting height: airborne [m]
RISE_M = 0.05
#: how long "low thrust and still" must hold to be on the ground [s]
HOLD_DOWN_S = 0.3
#: how long "high thrust" must hold to be airborne when there is no height [s]
HOLD_UP_S = 0.2

MOTION_RULE = (f"from thrust and vertical motion: on the ground while the thrust is below "
               f"{LOW_SHARE:g} of hover and |v_z| < {STILL_MPS:g} m/s for {HOLD_DOWN_S:g} s, "
               f"airborne once risen {RISE_M:g} m above the resting height (without a height: "
               f"thrust above {HIGH_SHARE:g} of hover for {HOLD_UP_S:g} s)")

#: PX4 vehicle_status.nav_state values (uORB vehicle_status.msg) -> event names
PX4_NAV_STATES = {0: "manual", 1: "altctl", 2: "posctl", 3: "auto_mission", 4: "auto_loiter",
                  5: "auto_rtl", 10: "acro", 12: "descend", 13: "termination", 14: "offboard",
                  15: "stab", 17: "auto_takeoff", 18: "auto_land", 19: "auto_follow_target",
                  20: "auto_precland", 21: "orbit", 22: "auto_vtol_takeoff"}
#: PX4 vehicle_status.arming_state: 2 is ARMED (1 STANDBY, 0 INIT, 3 STANDBY_ERROR, ...)
PX4_ARMED = 2
#: mavros_msgs/ExtendedState.landed_state: 1 on ground, 2 in air, 3 takeoff, 4 landing
MAV_LANDED_ON_GROUND = 1
MAV_LANDED_AIRBORNE = (2, 3, 4)


def mode_name(mode: str | int, table: Mapping[int, str] | None = None) -> str:
    """An event name for an autopilot mode: PX4's nav_state number through ``table``, or a
    mavros mode string lower-cased with dots as underscores ("AUTO.LAND" -> "auto_land")."""
    if isinstance(mode, (int, np.integer)):
        return (table or PX4_NAV_STATES).get(int(mode), f"nav_state_{int(mode)}")
    return str(mode).strip().lower().replace(".", "_").replace(" ", "_") or "unknown_mode"


@dataclass(frozen=True)
class Event:
    name: str
    t_s: float
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "t_s": self.t_s, "detail": self.detail}


@dataclass(frozen=True)
class Window:
    """The span the figures and verdicts are judged on [s from the log start]. ``flying``
    False: the log has no airborne time (``rule`` says "not flying (...)"); the span is then the
    whole log and no verdict is judged."""

    start_s: float
    end_s: float
    rule: str
    flying: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {"start_s": self.start_s, "end_s": self.end_s, "rule": self.rule}

    def mask(self, t_log_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_log_s, dtype=float)
        return (t >= self.start_s - 1e-9) & (t <= self.end_s + 1e-9)

    @property
    def duration_s(self) -> float:
        return max(0.0, self.end_s - self.start_s)


@dataclass(frozen=True)
class FlightPhases:
    """What happened when, in seconds from the log start. ``armed``, ``airborne``: disjoint
    sorted (start, end) intervals; ``modes``: (name, start, end); ``events``: sorted by time
    (arm, takeoff, landing, disarm, and one per mode change, named by the mode); ``source``:
    what they were read from; ``known``: False when nothing in the log tells the phases."""

    source: str
    end_s: float
    armed: tuple[tuple[float, float], ...] = ()
    airborne: tuple[tuple[float, float], ...] = ()
    modes: tuple[tuple[str, float, float], ...] = ()
    events: tuple[Event, ...] = ()
    known: bool = True
    notes: tuple[str, ...] = field(default=())

    # -- queries ------------------------------------------------------------------------

    def event_time(self, name: str, after_s: float | None = None) -> float | None:
        """The first event called ``name`` (at or after ``after_s``), None if there is none."""
        key = name.strip().lower()
        for e in self.events:
            if e.name == key and (after_s is None or e.t_s >= after_s - 1e-9):
                return e.t_s
        return None

    def event_names(self) -> list[str]:
        return list(dict.fromkeys(e.name for e in self.events))

    @property
    def airborne_s(self) -> float:
        return float(sum(b - a for a, b in self.airborne))

    def spans(self) -> list[dict[str, Any]]:
        """The log cut into ``disarmed``, ``on_ground`` (armed, not airborne) and
        ``airborne`` pieces covering [0, end_s] (what a chart shades); ``unknown`` when the
        phases are not known."""
        if not self.known:
            return [{"phase": "unknown", "start_s": 0.0, "end_s": self.end_s}]
        cuts = sorted({0.0, self.end_s, *[x for iv in self.armed for x in iv],
                       *[x for iv in self.airborne for x in iv]})
        out: list[dict[str, Any]] = []
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if b <= a:
                continue
            m = 0.5 * (a + b)
            ph = ("airborne" if _inside(m, self.airborne) else
                  "on_ground" if _inside(m, self.armed) else "disarmed")
            if out and out[-1]["phase"] == ph:
                out[-1]["end_s"] = b
            else:
                out.append({"phase": ph, "start_s": a, "end_s": b})
        return out

    def to_dict(self) -> dict[str, Any]:
        """summary.json's ``phases``: {source, known, end_s, spans, events, modes, notes}."""
        return {"source": self.source, "known": self.known, "end_s": self.end_s,
                "airborne_s": self.airborne_s, "spans": self.spans(),
                "events": [e.to_dict() for e in self.events],
                "modes": [{"mode": n, "start_s": a, "end_s": b} for n, a, b in self.modes],
                "notes": list(self.notes)}

    # -- the window ---------------------------------------------------------------------

    def window(self, from_: str | float | None = None, to: str | float | None = None,
               whole_log: bool = False) -> Window:
        """The analysis window (module docstring). ``from_`` / ``to``: seconds from the log
        start (a number or its text) or an event name; ``to``'s event is the first one after
        the start. ValueError naming the unknown event and the log's events."""
        if whole_log:
            if from_ is not None or to is not None:
                raise ValueError("--whole-log cannot be combined with --from / --to")
            w = Window(0.0, self.end_s, "whole log (--whole-log)")
            return w if self.airborne or not self.known else _not_flying(self, w.rule)
        if from_ is None and to is None:
            if not self.known:
                return Window(0.0, self.end_s, f"whole log: the flight phases are unknown "
                                               f"({self.source})")
            if not self.airborne:
                return _not_flying(self, "")
            a, b = self.airborne[0][0], self.airborne[-1][1]
            rule = (f"airborne: takeoff at {a:.2f} s" if a > 0 else
                    "airborne from the log start")
            rule += (f" to landing at {b:.2f} s" if b < self.end_s else
                     " to the log end (still in the air)")
            if len(self.airborne) > 1:
                rule += f" ({len(self.airborne)} flights: the ground time between them is in)"
            return Window(a, b, f"{rule} ({self.source})")
        start, s_rule = (0.0, "log start") if from_ is None else self._at(from_, None)
        end, e_rule = (self.end_s, "log end") if to is None else self._at(to, start)
        if not end > start:
            raise ValueError(f"the window is empty: --from {from_} is at {start:.3f} s, "
                             f"--to {to} at {end:.3f} s")
        w = Window(start, end, f"--from {s_rule} to {e_rule}")
        if self.known and not _overlaps(start, end, self.airborne):
            return _not_flying(self, w.rule, start, end)
        return w

    def _at(self, spec: str | float, after: float | None) -> tuple[float, str]:
        if isinstance(spec, (int, float)):
            return float(spec), f"{float(spec):g} s"
        text = str(spec).strip()
        try:
            x = float(text)
        except ValueError:
            pass
        else:
            if not math.isfinite(x) or x < 0:
                raise ValueError(f"--from/--to {text!r}: seconds from the log start must be "
                                 ">= 0")
            return x, f"{x:g} s"
        t = self.event_time(text, after)
        if t is None:
            names = ", ".join(self.event_names()) or "none"
            raise ValueError(f"no event {text!r}{'' if after is None else f' after {after:.2f} s'}"
                             f" in this log (its events: {names}; or give seconds from the "
                             "log start)")
        return t, f"{text.lower()} at {t:.2f} s"


def _inside(t: float, ivs: Sequence[tuple[float, float]]) -> bool:
    return any(a <= t <= b for a, b in ivs)


def _overlaps(a: float, b: float, ivs: Sequence[tuple[float, float]]) -> bool:
    return any(min(b, y) - max(a, x) > 0 for x, y in ivs)


def _not_flying(ph: FlightPhases, rule: str, a: float = 0.0, b: float | None = None) -> Window:
    why = ph.source if not ph.airborne else "no airborne time inside the window"
    armed = "never armed" if not ph.armed else "armed but never airborne"
    text = f"not flying ({armed}; {why})" if not ph.airborne else f"not flying ({why})"
    return Window(a, ph.end_s if b is None else b,
                  text + (f"; {rule}" if rule else ""), flying=False)


# -----------------------------------------------------------------------------------------
# building phases


def intervals(t_s: np.ndarray, flag: np.ndarray, end_s: float) -> list[tuple[float, float]]:
    """The (start, end) intervals where ``flag`` holds, each sample held until the next one,
    the last until ``end_s``, the first back to 0 (the log start)."""
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(flag, dtype=bool)
    if t.size == 0:
        return []
    out: list[tuple[float, float]] = []
    edges = np.flatnonzero(np.diff(f.astype(np.int8)) != 0) + 1
    bounds = [0, *edges.tolist(), t.size]
    for i, j in zip(bounds[:-1], bounds[1:], strict=True):
        if f[i]:
            a = 0.0 if i == 0 else float(t[i])
            b = float(end_s) if j == t.size else float(t[j])
            if b > a:
                out.append((a, b))
    return out


def _and(a: list[tuple[float, float]], b: list[tuple[float, float]]
         ) -> list[tuple[float, float]]:
    out = []
    for x0, x1 in a:
        for y0, y1 in b:
            lo, hi = max(x0, y0), min(x1, y1)
            if hi > lo:
                out.append((lo, hi))
    return sorted(out)


def _events(armed: Iterable[tuple[float, float]], airborne: Iterable[tuple[float, float]],
            modes: Iterable[tuple[str, float, float]], end_s: float,
            source: str) -> tuple[Event, ...]:
    ev: list[Event] = []
    for a, b in armed:
        if a > 0:
            ev.append(Event("arm", a, source))
        if b < end_s:
            ev.append(Event("disarm", b, source))
    for a, b in airborne:
        if a > 0:
            ev.append(Event("takeoff", a, source))
        if b < end_s:
            ev.append(Event("landing", b, source))
    for name, a, _b in modes:
        ev.append(Event(name, a, "mode"))
    return tuple(sorted(ev, key=lambda e: (e.t_s, e.name)))


def phases_from_states(end_s: float, *, armed: tuple[np.ndarray, np.ndarray] | None = None,
                       landed: tuple[np.ndarray, np.ndarray] | None = None,
                       modes: tuple[np.ndarray, Sequence[str]] | None = None,
                       source: str = "autopilot state") -> FlightPhases:
    """Phases from the autopilot's state signals, each a (t_s, values) pair on the log's clock:
    ``armed`` (bool), ``landed`` (bool: True on the ground), ``modes`` (names). Airborne = not
    landed; without ``landed``, armed is taken as airborne (said in the notes)."""
    notes: list[str] = []
    arm_iv = intervals(armed[0], armed[1], end_s) if armed is not None and len(armed[0]) \
        else None
    if landed is not None and len(landed[0]):
        air = intervals(landed[0], ~np.asarray(landed[1], dtype=bool), end_s)
    elif arm_iv is not None:
        air = list(arm_iv)
        notes.append("no landed state in the log: the armed time is taken as airborne")
    else:
        air = []
    if arm_iv is None:
        arm_iv = list(air)
        notes.append("no arming state in the log: the airborne time is taken as armed")
    mode_iv: list[tuple[str, float, float]] = []
    if modes is not None and len(modes[0]):
        t = np.asarray(modes[0], dtype=float)
        names = list(modes[1])
        for k, name in enumerate(names):
            if k and name == names[k - 1]:
                continue
            a = 0.0 if k == 0 else float(t[k])
            nxt = next((j for j in range(k + 1, len(names)) if names[j] != name), None)
            b = float(t[nxt]) if nxt is not None else float(end_s)
            mode_iv.append((name, a, b))
    return FlightPhases(source=source, end_s=float(end_s), armed=tuple(arm_iv),
                        airborne=tuple(air), modes=tuple(mode_iv),
                        events=_events(arm_iv, air, mode_iv, end_s, source),
                        notes=tuple(notes))


def _held(flag: np.ndarray, t: np.ndarray, hold_s: float) -> np.ndarray:
    """True at k when ``flag`` has held from some j <= k with t[k] - t[j] >= hold_s through k
    (the run's start is where the state began)."""
    out = np.zeros(flag.size, dtype=bool)
    start = None
    for k in range(flag.size):
        if flag[k]:
            if start is None:
                start = k
            if t[k] - t[start] >= hold_s:
                out[k] = True
        else:
            start = None
    return out


def _vertical_speed(t: np.ndarray, h: np.ndarray, window_s: float = 0.1) -> np.ndarray:
    """dh/dt by a central difference over about ``window_s`` (robust to mocap noise)."""
    if t.size < 2:
        return np.zeros_like(h)
    lo = np.searchsorted(t, t - 0.5 * window_s, side="left")
    hi = np.searchsorted(t, t + 0.5 * window_s, side="right") - 1
    lo = np.minimum(lo, np.arange(t.size))
    hi = np.maximum(hi, np.arange(t.size))
    dt = t[hi] - t[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(dt > 0, (h[hi] - h[lo]) / np.where(dt > 0, dt, 1.0), 0.0)
    return np.nan_to_num(v)


def phases_from_motion(t_s: np.ndarray, thrust_N: np.ndarray, hover_N: float, end_s: float,
                       *, height: tuple[np.ndarray, np.ndarray] | None = None,
                       source: str = "") -> FlightPhases:
    """Phases from the commanded thrust (at its stamps ``t_s`` [s from the log start]) and,
    when known, the height (``(t_s, h_m)``, up positive) by :data:`MOTION_RULE`. The state at
    the last thrust sample holds to ``end_s``. ``hover_N`` the thrust that holds the vehicle
    (m g for a wrench; the caller's estimate for normalised setpoints, said in ``source``)."""
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(thrust_N, dtype=float)
    src = f"thrust and vertical motion{' (' + source + ')' if source else ''}"
    ok = np.isfinite(t) & np.isfinite(f)
    t, f = t[ok], f[ok]
    if t.size == 0 or not (hover_N > 0):
        return FlightPhases(source="no arming or landed state and no finite thrust in the "
                                   "log: the flight phases are unknown", end_s=float(end_s),
                            known=False)
    order = np.argsort(t, kind="stable")
    t, f = t[order], f[order]
    h = vz = None
    if height is not None:
        th, hh = (np.asarray(x, dtype=float) for x in height)
        okh = np.isfinite(th) & np.isfinite(hh)
        th, hh = th[okh], hh[okh]
        if th.size >= 2:
            o = np.argsort(th, kind="stable")
            th, hh = th[o], hh[o]
            h = np.interp(t, th, hh)
            vz = np.interp(t, th, _vertical_speed(th, hh))
    low_still = f < LOW_SHARE * hover_N
    if vz is not None:
        low_still &= np.abs(vz) < STILL_MPS
    down = _held(low_still, t, HOLD_DOWN_S)
    up_thrust = _held(f >= HIGH_SHARE * hover_N, t, HOLD_UP_S)
    air = np.zeros(t.size, dtype=bool)
    # the log starts on the ground when it starts low and still for HOLD_DOWN_S (one low
    # sample, a controller's first command, is no ground)
    first = t <= t[0] + HOLD_DOWN_S
    state_air = not (bool(low_still[first].all()) and t[-1] - t[0] >= HOLD_DOWN_S)
    # the resting height: the mean height of the samples on the ground so far (running sums)
    g_sum, g_n = 0.0, 0
    run_start = 0
    for k in range(t.size):
        if state_air:
            if down[k]:
                state_air = False
                # the landing happened where the low-and-still run began
                j = k
                while j > 0 and low_still[j - 1]:
                    j -= 1
                air[j:k + 1] = False
                g_sum, g_n = (float(np.sum(h[j:k + 1])), k + 1 - j) if h is not None else (0, 0)
                run_start = j
            else:
                air[k] = True
        else:
            if h is not None:
                if not low_still[k] and g_n and h[k] - g_sum / g_n > RISE_M:
                    state_air = True
                elif low_still[k] or not g_n:
                    g_sum, g_n = g_sum + float(h[k]), g_n + 1
            elif up_thrust[k]:
                state_air = True
                j = k
                while j > run_start and f[j - 1] >= HIGH_SHARE * hover_N:
                    j -= 1
                air[j:k] = True
            air[k] = state_air
    spin = f > SPIN_SHARE * hover_N
    arm_iv = intervals(t, spin | air, end_s)
    air_iv = intervals(t, air, end_s)
    return FlightPhases(source=src, end_s=float(end_s), armed=tuple(arm_iv),
                        airborne=tuple(air_iv), events=_events(arm_iv, air_iv, (), end_s,
                                                               "motion"),
                        notes=(f"phases {MOTION_RULE}",
                               "the armed time is inferred: the motors spin (thrust above "
                               f"{SPIN_SHARE:g} of hover) or the vehicle is airborne"))


def phases_from_dict(d: Mapping[str, Any]) -> FlightPhases:
    """The inverse of :meth:`FlightPhases.to_dict` (summary.json's ``phases``): for the report
    and the what-if, which read a summary."""
    spans = d.get("spans") or []
    air = tuple((float(s["start_s"]), float(s["end_s"])) for s in spans
                if s.get("phase") == "airborne")
    armed = _merge([(float(s["start_s"]), float(s["end_s"])) for s in spans
                    if s.get("phase") in ("airborne", "on_ground")])
    return FlightPhases(source=str(d.get("source", "")), end_s=float(d.get("end_s", 0.0)),
                        armed=tuple(armed), airborne=air,
                        modes=tuple((str(m["mode"]), float(m["start_s"]), float(m["end_s"]))
                                    for m in d.get("modes") or []),
                        events=tuple(Event(str(e["name"]), float(e["t_s"]),
                                           str(e.get("detail", "")))
                                     for e in d.get("events") or []),
                        known=bool(d.get("known", True)), notes=tuple(d.get("notes") or ()))


def _merge(ivs: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in sorted(ivs):
        if out and a <= out[-1][1] + 1e-12:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out
