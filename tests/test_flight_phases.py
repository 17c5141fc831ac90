"""Flight phases and the analysis window: time on the ground is not judged as flight.

Findings: a PX4 flight sitting on the pad until takeoff (disarmed until 14.9 s, landed until
16.7 s) was judged from 0 s, its safety failing on the ground; a log never armed got "safety
fail" and "tracking fail" with no "not flying" note."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _ulog_writer import hover_ulog, status_topics

from quadlog.cli.main import run
from quadlog.metrics.phases import (
    FlightPhases,
    phases_from_dict,
    phases_from_motion,
    phases_from_states,
)
from quadlog.replay.phases import touchdown

# --------------------------------------------------------------------------------------
# the pure rules


def test_states_give_spans_events_and_the_airborne_window() -> None:
    t = np.array([0.0, 2.0, 3.0, 8.0, 9.0])
    ph = phases_from_states(10.0, armed=(t, np.array([0, 1, 1, 1, 0], bool)),
                            landed=(t, np.array([1, 1, 0, 1, 1], bool)),
                            modes=(t, ["manual", "manual", "offboard", "auto_land",
                                       "auto_land"]), source="test")
    assert ph.armed == ((2.0, 9.0),) and ph.airborne == ((3.0, 8.0),)
    assert [(e.name, e.t_s) for e in ph.events if e.name in ("arm", "takeoff", "landing",
                                                             "disarm")] == [
        ("arm", 2.0), ("takeoff", 3.0), ("landing", 8.0), ("disarm", 9.0)]
    assert [s["phase"] for s in ph.spans()] == ["disarmed", "on_ground", "airborne",
                                                 "on_ground", "disarmed"]
    w = ph.window()
    assert (w.start_s, w.end_s, w.flying) == (3.0, 8.0, True)
    assert "takeoff at 3.00 s to landing at 8.00 s" in w.rule
    # events and seconds
    w = ph.window("offboard", "auto_land")
    assert (w.start_s, w.end_s) == (3.0, 8.0)
    assert ph.window("3.5", 7).to_dict() == {"start_s": 3.5, "end_s": 7.0,
                                             "rule": "--from 3.5 s to 7 s"}
    assert ph.window(whole_log=True).to_dict()["start_s"] == 0.0
    with pytest.raises(ValueError, match="no event 'rtl'.*its events: manual, arm"):
        ph.window("rtl")
    with pytest.raises(ValueError, match="window is empty"):
        ph.window(7.0, 3.0)
    # a window on the ground only is not flying
    w = ph.window(0.0, 1.5)
    assert not w.flying and w.rule.startswith("not flying")
    # round trip through summary.json
    again = phases_from_dict(json.loads(json.dumps(ph.to_dict())))
    assert again.airborne == ph.airborne and again.window().to_dict() == ph.window().to_dict()


def test_never_airborne_is_not_flying() -> None:
    t = np.array([0.0, 5.0])
    ph = phases_from_states(10.0, armed=(t, np.array([0, 0], bool)),
                            landed=(t, np.array([1, 1], bool)), source="vehicle_status")
    w = ph.window()
    assert not w.flying and w.rule.startswith("not flying (never armed")


def test_px4_touchdown_is_the_first_ground_contact() -> None:
    # takeoff: landed drops while contact still holds; landing: contact, then landed later
    landed = np.array([1, 0, 0, 0, 0, 0, 1, 1], bool)
    contact = np.array([1, 1, 0, 0, 1, 1, 1, 1], bool)
    assert touchdown(landed, contact).tolist() == [True, False, False, False, True, True,
                                                    True, True]


def _motion_flight(dt: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thrust and height of a flight: 1 s on the pad (thrust 0), a spool-up, a climb from 1.5 s
    to 1 m, a descent touching down at 4.0 s, thrust cut at 4.2 s."""
    t = np.arange(0.0, 5.0, dt)
    hover = 14.7
    f = np.where(t < 1.0, 0.0, np.where(t < 1.5, hover * (t - 1.0) / 0.5 * 1.05, hover))
    h = np.clip((t - 1.5) / 0.5, 0.0, 1.0)
    h = np.where(t > 3.0, np.clip(1.0 - (t - 3.0), 0.0, 1.0), h)
    f = np.where(t >= 4.2, 0.0, f)
    return t, f, h


def test_motion_rule_finds_takeoff_and_touchdown() -> None:
    t, f, h = _motion_flight()
    ph = phases_from_motion(t, f, 14.7, 5.0, height=(t, h))
    assert len(ph.airborne) == 1
    a, b = ph.airborne[0]
    # risen 5 cm: 1.5 s + 0.05 * 0.5 s; the landing where low thrust and stillness began
    assert a == pytest.approx(1.525, abs=0.02)
    assert b == pytest.approx(4.2, abs=0.03)
    # the motors spin above 5 % of hover: 1 s + 0.05 * 0.5 s / 1.05
    assert ph.armed[0][0] == pytest.approx(1.024, abs=0.01)


def test_motion_rule_free_fall_is_not_a_landing() -> None:
    """Low thrust in the air: the vehicle falls, it is never still, so never on the ground."""
    t = np.arange(0.0, 2.0, 0.01)
    f = np.where((t > 0.5) & (t < 1.0), 0.1 * 14.7, 14.7)
    v = np.where(t > 0.5, -9.81 * 0.9 * np.clip(t - 0.5, 0, 0.5), 0.0)
    h = 10.0 + np.cumsum(v) * 0.01
    ph = phases_from_motion(t, f, 14.7, 2.0, height=(t, h))
    assert ph.airborne == ((0.0, 2.0),)
    assert ph.window().rule.startswith("airborne from the log start")


def test_no_state_and_no_thrust_is_unknown() -> None:
    ph = phases_from_motion(np.zeros(0), np.zeros(0), 14.7, 3.0)
    assert not ph.known and ph.window().flying
    assert ph.window().rule.startswith("whole log: the flight phases are unknown")
    assert FlightPhases(source="x", end_s=1.0, known=False).spans()[0]["phase"] == "unknown"


# --------------------------------------------------------------------------------------
# the replay on them


def _pad(tmp_path: Path) -> Path:
    toml = tmp_path / "pad.toml"
    toml.write_text("[replay]\ntarget_position = [0.0, 0.0, 0.0]\n")
    return toml


def test_never_armed_log_is_not_flying(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    """A PX4 log that was never armed, thrust 0 on the pad: every verdict "n/a: not flying"
    (it was "safety fail: below gamma" and "tracking fail")."""
    ulg = hover_ulog(tmp_path / "idle.ulg", thrust_share=0.0,
                     extra=status_topics(2.0, armed=False, landed=True))
    out = tmp_path / "out"
    assert run(["replay", str(ulg), "-c", str(_pad(tmp_path)), "-s", "mocap", "-q", "-o",
                str(out), "--no-report", "--no-overlay"]) == 0, capsys.readouterr().err
    d = json.loads((out / "summary.json").read_text())
    v = d["verdicts"]
    assert {x["status"] for x in v.values()} == {"n/a"}
    assert all(x["detail"].startswith("n/a: not flying (never armed") for x in v.values())
    assert d["window"]["rule"].startswith("not flying")
    # info lists the phases
    assert run(["info", str(ulg), "-j"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [s["phase"] for s in info["phases"]["spans"]] == ["disarmed"]


def test_motion_fallback_never_airborne_mcap(tmp_path: Path) -> None:
    """A log without autopilot state: thrust 0 and a still vehicle throughout is not flying."""
    from quadlog.bagio import LogWriter
    from quadlog.replay import replay

    p = tmp_path / "idle.mcap"
    with LogWriter(p, fmt="mcap") as w:
        for k in range(200):
            t = 10**9 + k * 10_000_000
            w.imu(t, np.eye(3), np.zeros(3), np.array([0.0, 0.0, -9.81]))
            w.relative_state(t, np.array([0.0, 0.0, -0.05]), np.zeros(3))
            w.pose("mocap_vehicle", t, np.array([0.0, 0.0, -0.05]), np.eye(3))
            w.pose("mocap_target", t, np.zeros(3), np.eye(3))
            w.command(t, 0.0, np.zeros(3))
    r = replay(p, state_source="logged")
    d = r.summary.to_dict()
    assert d["window"]["rule"].startswith("not flying (never armed")
    assert d["verdicts"]["safety"]["status"] == "n/a"
    assert "t_log_s" in r.traces


@pytest.fixture(scope="module")
def px4_events(shared_dir: Path) -> Path:
    p = shared_dir / "data" / "real-logs" / "sample_px4_events.ulg"
    if not p.is_file():
        pytest.skip(f"{p} not present")
    return p


def test_real_px4_log_window_starts_at_takeoff(px4_events: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["info", str(px4_events)]) == 0
    text = capsys.readouterr().out
    assert "flight phases (vehicle_status" in text and "airborne" in text
    # PX4's land detector clears landed at 16.74 s while the thrust ramps up on the pad
    # (takeoff_status RAMPUP; vehicle_local_position z stays at -0.046 m, vz 0): the vehicle
    # lifts off when takeoff_state turns FLIGHT, at 18.95 s (z moving from 18.8 s)
    assert "not_landed 16.740 s" in text and "takeoff 18.948 s" in text
    out = tmp_path / "out"
    assert run(["replay", str(px4_events), "-c", str(_pad(tmp_path)), "-q", "-o", str(out),
                "--no-report", "--no-overlay"]) == 0, capsys.readouterr().err
    d = json.loads((out / "summary.json").read_text())
    w = d["window"]
    assert w["start_s"] == pytest.approx(18.948, abs=0.01)
    assert w["end_s"] == pytest.approx(27.44, abs=0.01)  # touchdown (first ground contact)
    assert "takeoff at 18.95 s" in w["rule"] and "takeoff_state" in w["rule"]
    assert [s["phase"] for s in d["phases"]["spans"]][:3] == ["disarmed", "on_ground",
                                                               "airborne"]
    import pandas as pd

    tr = pd.read_parquet(out / "traces.parquet")
    assert tr["t_log_s"].min() < 15.0  # the stack ran from the first command
    # no violation on the ground: every one lies in the window (t_s from the first step)
    t0 = float(tr["t_log_s"].iloc[0])
    for v in d["safety"]["violations"]:
        assert v["start_s"] + t0 >= w["start_s"] - 0.05
    # --whole-log judges the ground time too, --from an event
    out2 = tmp_path / "whole"
    assert run(["replay", str(px4_events), "-c", str(_pad(tmp_path)), "-q", "-o", str(out2),
                "--no-report", "--no-overlay", "--whole-log"]) == 0
    d2 = json.loads((out2 / "summary.json").read_text())
    assert d2["window"]["start_s"] == 0.0 and d2["n_steps"] > d["n_steps"]
    assert run(["replay", str(px4_events), "-c", str(_pad(tmp_path)), "-q", "-o", str(out2),
                "--no-report", "--no-overlay", "--from", "offboard"]) == 2
    assert "no event 'offboard'" in capsys.readouterr().err


def test_batch_judges_the_airborne_window_and_takes_the_flags(tmp_path: Path) -> None:
    """batch replays each log on its airborne window; --whole-log / --from reach every run
    (and make another cache key)."""
    import numpy as np

    st = status_topics(2.0, armed=True, landed=False)
    landed = st["vehicle_land_detected"][1]
    t = landed["timestamp"]
    landed["landed"] = landed["ground_contact"] = (t < 1_000_000 + 800_000)
    ulg = hover_ulog(tmp_path / "h.ulg", extra=st)
    pad = _pad(tmp_path)

    def window(*flags: str) -> dict:
        out = tmp_path / ("b" + "".join(f.strip("-") for f in flags))
        assert run(["batch", str(ulg), "-c", str(pad), "-s", "mocap", "-o", str(out), "-q",
                    *flags]) == 0
        (summary,) = list(out.rglob("summary.json"))
        return json.loads(summary.read_text())["window"]

    assert window()["start_s"] == pytest.approx(0.8)
    assert window("--whole-log")["start_s"] == 0.0
    w = window("--from", "1.2")
    assert w["start_s"] == 1.2 and np.isfinite(w["end_s"])
