"""The hardware-like flight: a minimal ground in the plant, the takeoff and landing law, the
mavros + vrpn layout with its clocks and rates (scenario field_landing, quadlog.sim.field).

Finding: the plant had no ground, so no simulated log started on the ground, armed, took off,
landed or disarmed: the replay's time-on-the-ground, phase and coverage questions could only be
asked of real logs."""

from __future__ import annotations

import numpy as np
import pytest

from quadlog.config import Config
from quadlog.sim.plant import QuadPlant, ground_contact


def _plant(z: float) -> QuadPlant:
    pl = QuadPlant(Config().vehicle)
    pl.ground_z = 0.0
    pl.set_state(0.0, [0.0, 0.0, z], [0.0, 0.0, 0.0], np.eye(3), [0.0, 0.0, 0.0])
    return pl


def test_ground_contact_rests_without_bounce() -> None:
    m, g = 1.5, 9.81
    # dropped from 0.5 m with the motors off: it falls, hits the ground and stays there
    pl = _plant(-0.5)
    heights = []
    for k in range(1, 1001):
        pl.advance(k * 1e-3, 0.0, (0.0, 0.0, 0.0))
        heights.append(-pl.state[2])
    assert min(heights) == 0.0 and heights[-1] == 0.0
    first = heights.index(0.0)
    assert all(h == 0.0 for h in heights[first:])  # no bounce
    assert pl.state[3:6] == [0.0, 0.0, 0.0]
    # resting with thrust below the weight: held at ground height, the accelerometer reads g
    for k in range(1001, 1501):
        pl.advance(k * 1e-3, 0.9 * m * g, (0.0, 0.0, 0.0))
    assert pl.state[2] == 0.0 and pl.state[5] == 0.0
    a, sf = pl.acceleration(0.9 * m * g)
    assert a == [0.0, 0.0, 0.0] and sf[2] == pytest.approx(-g)
    # thrust above the weight lifts it off: (f/m - g) t^2 / 2
    t0 = pl.t
    for k in range(1, 501):
        pl.advance(t0 + k * 1e-3, 1.2 * m * g, (0.0, 0.0, 0.0))
    assert -pl.state[2] == pytest.approx(0.5 * 0.2 * g * 0.5**2, rel=0.01)
    # the rule itself: only a vehicle at or below the ground moving down is held
    up = [0.0, 0.0, 0.0, 0.0, 0.0, -0.1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert ground_contact(up, 0.0) is up
    down = [0.1, 0.0, 0.001, 0.2, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0]
    assert ground_contact(down, 0.0) == [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
                                         0.0, 0.0, 0.0]


def test_no_ground_by_default() -> None:
    """The paper's simulations have no ground: a vehicle with no thrust falls through z = 0."""
    pl = QuadPlant(Config().vehicle)
    pl.set_state(0.0, [0.0, 0.0, -0.1], [0.0, 0.0, 0.0], np.eye(3), [0.0, 0.0, 0.0])
    pl.advance(0.5, 0.0, (0.0, 0.0, 0.0))
    assert pl.state[2] > 1.0


def test_field_flight_phases_and_layout(field_flight: dict) -> None:
    from quadlog.bagio import open_log
    from quadlog.bagio.fields import topic_fields
    from quadlog.replay.phases import flight_phases

    res = field_flight["result"]
    assert [m for m, _ in res.modes] == ["MANUAL", "AUTO.TAKEOFF", "OFFBOARD", "AUTO.LAND"]
    arm = res.modes[1][1]
    assert arm == pytest.approx(0.3) and res.lift_off_s > arm  # spooling up on the ground
    assert res.touchdown_s is not None and res.disarm_s == pytest.approx(res.touchdown_s + 0.3)
    assert res.end_s < 8.0  # a short flight
    # on the ground before the lift-off and after the touchdown: at ground height, still
    before = res.t_s < res.lift_off_s
    after = res.t_s >= res.touchdown_s + 0.1
    assert np.all(res.p[before | after, 2] == 0.0)
    assert np.all(res.v[before | after] == 0.0)
    # at touchdown the lagging motors (30 ms) still give about the weight: a hop below 1 mm
    assert np.abs(res.p[res.t_s >= res.touchdown_s, 2]).max() < 1e-3
    assert res.p[~(before | after), 2].min() < -0.9  # up to the takeoff height
    # the paper's controller flew OFFBOARD only: one command per control period there
    off = [p == "OFFBOARD" for p in res.phase]
    assert res.counts["commands"] == sum(off)
    with open_log(field_flight["bag"]) as lg:
        assert lg.format == "ros1bag" and lg.profile.name == "mavros"
        assert lg.roles["imu"] == "/mavros/imu/data"
        assert lg.roles["mocap_vehicle"] == "/vrpn_client_node/quad/pose"
        assert lg.roles["mocap_target"] == "/vrpn_client_node/landing_pad/pose"
        assert lg.roles["command"] == "/mavros/setpoint_raw/attitude"
        topics = lg.check_stamps()
        assert topics["/mavros/imu/data_raw"].rate_hz == pytest.approx(250.0, rel=0.02)
        assert topics["/mavros/imu/data"].rate_hz == pytest.approx(50.0, rel=0.02)
        # the mocap's clock: header stamps 12 ms ahead of the IMU's, received 8 ms late
        pose = lg.read("mocap_vehicle", stamps="header")
        lag_ns = np.asarray(pose.header_ns) - np.asarray(pose.log_ns)
        assert np.all(lag_ns == 4_000_000)
        # mavros' landed state follows the plant's contact
        t, c = topic_fields(lg, "/mavros/extended_state", ["landed_state"])
        assert set(c["landed_state"].astype(int)) == {1, 2, 3, 4}
        ph = flight_phases(lg)
    start = res.modes[0][1]
    assert ph.airborne == ((pytest.approx(res.lift_off_s - start, abs=0.01),
                            pytest.approx(res.touchdown_s - start, abs=0.01)),)
    assert [e.name for e in ph.events][:4] == ["manual", "arm", "auto_takeoff", "takeoff"]
    assert ph.event_time("offboard") == pytest.approx(res.modes[2][1], abs=0.01)
