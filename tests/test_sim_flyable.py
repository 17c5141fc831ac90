"""The motor model (quad-X mixer, PX4's sequential desaturation, first-order lag) and the flyable
gain set: round trips, the documented saturation rule, and every *_flyable scenario meeting the
bounds of quadlog.sim.flyable with its qualitative result (A enters gamma, the rest do not)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quadlog.config import VehicleConfig, config_from_dict
from quadlog.errors import ConfigError
from quadlog.sim import get_scenario, list_scenarios, simulate
from quadlog.sim.compare import IDEAL_SENSORS
from quadlog.sim.flyable import FLYABLE_GAINS, FLYABLE_SCENARIOS, flight_figures
from quadlog.sim.plant import MotorLag, QuadXMixer

VEH = VehicleConfig()
MX = QuadXMixer(VEH)
HOVER = VEH.m * VEH.g
ROOT = Path(__file__).resolve().parents[1]


# -- mixer ------------------------------------------------------------------------------------
def test_mixer_round_trip() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        f = float(rng.uniform(-10, 50))
        tau = rng.normal(0, 2, 3)
        f2, tau2 = MX.from_motors(MX.to_motors(f, tau))
        assert f2 == pytest.approx(f, abs=1e-12) and tau2 == pytest.approx(tuple(tau), abs=1e-12)
        T = rng.uniform(0, 8, 4)
        assert MX.to_motors(*MX.from_motors(T)) == pytest.approx(T, abs=1e-12)


def test_authority_at_hover_matches_the_geometry() -> None:
    """Per axis: two motors +d, two -d, tau = 4 a d with a = L/sqrt(2), d <= min(T_h, T_max -
    T_h); diagonal: one motor +d, the opposite -d, |tau| = 2 sqrt(2) a d; yaw 4 c_tau d."""
    a = VEH.arm_length / math.sqrt(2)
    d = min(HOVER / 4, VEH.motor_thrust_max - HOVER / 4)
    auth = MX.hover_authority(VEH.m, VEH.g)
    assert auth["roll"] == pytest.approx(4 * a * d) == pytest.approx(2.601, abs=1e-3)
    assert auth["pitch"] == pytest.approx(4 * a * d)
    assert auth["roll_pitch_diagonal"] == pytest.approx(2 * math.sqrt(2) * a * d)
    assert auth["roll_pitch_diagonal"] == pytest.approx(1.839, abs=1e-3)
    assert auth["yaw"] == pytest.approx(4 * VEH.yaw_moment_coeff * d)
    # authority_check agrees with the extent, and works on arrays (a replay's logged commands)
    assert MX.authority_check(HOVER, (0.999 * 4 * a * d, 0, 0))
    assert not MX.authority_check(HOVER, (1.001 * 4 * a * d, 0, 0))
    ok = MX.authority_check(np.full(3, HOVER), np.array([[1.0, 0, 0], [2.7, 0, 0], [0, 0, 0.3]]))
    assert ok.tolist() == [True, False, False]
    assert not MX.authority_check(-0.1, (0, 0, 0)) and not MX.authority_check(32.1, (0, 0, 0))


def test_saturation_leaves_a_feasible_command_unchanged() -> None:
    f, tau, sat = MX.saturate(HOVER, (0.5, -0.3, 0.05))
    assert (f, tau, sat) == (HOVER, (0.5, -0.3, 0.05), False)


def test_saturation_output_is_always_within_the_motor_limits() -> None:
    rng = np.random.default_rng(0)
    for mode in ("roll_pitch", "rpy", "disabled"):
        mx = QuadXMixer(VehicleConfig(mixer_airmode=mode, motor_thrust_min=0.3))
        for _ in range(300):
            f = float(rng.uniform(-5, 40))
            tau = rng.normal(0, 3, 3)
            T = mx.saturated_motors(f, tau)
            assert T.min() >= 0.3 - 1e-12 and T.max() <= VEH.motor_thrust_max + 1e-12
            fa, ta, sat = mx.saturate(f, tau)
            assert sat == (not mx.authority_check(f, tau, tol=0.0))
            assert mx.authority_check(fa, ta)


def test_saturation_follows_px4_airmode_roll_pitch_by_hand() -> None:
    """PX4 sequential desaturation, worked by hand for f = m g, tau_x = 3 N m: roll mix gives
    T = T_h -+ 3/(4a) = (-0.564, 7.922); the collective step k_min + k_max = +0.564/0.25
    lifts the low pair to 0 and the high pair to 8.486; the half step moves back by half the
    overshoot (-0.243); the output clip gives (0, 8): f = 16 N, tau_x = 16 a = 2 sqrt(2)."""
    f, tau, sat = MX.saturate(HOVER, (3.0, 0.0, 0.0))
    assert sat
    assert f == pytest.approx(16.0, abs=1e-12)
    assert tau == pytest.approx((2 * math.sqrt(2), 0.0, 0.0), abs=1e-12)


def test_roll_pitch_keep_priority_over_yaw() -> None:
    """The rule that replaced the uniform scaling: a feasible roll torque with an infeasible yaw
    torque keeps its roll exactly and gives up yaw (same sign, smaller). Uniform scaling of the
    whole torque (the earlier QuadXMixer.limit, Betaflight's rule) shrinks the roll too."""
    f, tau, sat = MX.saturate(HOVER, (2.0, 0.0, 0.2))
    assert sat
    assert tau[0] == pytest.approx(2.0, abs=1e-9)
    assert 0.0 <= tau[2] < 0.2


def test_airmode_keeps_attitude_authority_at_zero_thrust() -> None:
    """ERRATA (23)-(24): b1 ~ g can command f ~ 0 while descending; airmode (MC_AIRMODE 1)
    raises the collective to keep roll/pitch; with airmode disabled the torque is lost."""
    f, tau, sat = MX.saturate(0.0, (0.3, -0.2, 0.0))
    assert sat and f > 0 and tau == pytest.approx((0.3, -0.2, 0.0), abs=1e-12)
    off = QuadXMixer(VehicleConfig(mixer_airmode="disabled"))
    f0, tau0, _ = off.saturate(0.0, (0.3, -0.2, 0.0))
    assert f0 == pytest.approx(0.0, abs=1e-12) and tau0 == pytest.approx((0, 0, 0), abs=1e-12)


def test_motor_lag_is_the_exact_first_order_response() -> None:
    lag = MotorLag(0.03, [2.0] * 4)
    sp = np.array([6.0, 2.0, 0.0, 8.0])
    mean = lag.step(sp, 0.03)
    assert lag.T == pytest.approx(sp + (2.0 - sp) * math.exp(-1.0), abs=1e-12)
    # the mean is the integral: tau_m (1 - e^-1) (T0 - T_sp) / h + T_sp
    assert mean == pytest.approx(sp + (2.0 - sp) * (1 - math.exp(-1.0)), abs=1e-12)
    # two half steps = one step (exact composition)
    a, b = MotorLag(0.03, [1.0] * 4), MotorLag(0.03, [1.0] * 4)
    a.step(sp, 0.01)
    a.step(sp, 0.01)
    b.step(sp, 0.02)
    assert a.T == pytest.approx(b.T, abs=1e-12)
    # the plant's batch form: n steps at once are n single steps, float for float
    c, d = MotorLag(0.03, [1.0, 3.0, 5.0, 7.5]), MotorLag(0.03, [1.0, 3.0, 5.0, 7.5])
    means = c.steps(sp, 0.001, 5)
    assert [tuple(d.step(sp, 0.001).tolist()) for _ in range(5)] == means
    assert c.T.tolist() == d.T.tolist()
    # the impulse of the lagged thrust over the steps is the exact integral of (T - T_sp)
    x = 0.005 / 0.03
    exact = 0.005 * sp + 0.03 * (1 - math.exp(-x)) * (np.array([1.0, 3.0, 5.0, 7.5]) - sp)
    assert 0.001 * np.sum(means, axis=0) == pytest.approx(exact, abs=1e-12)


def test_motor_keys_are_validated() -> None:
    with pytest.raises(ConfigError, match="motor_lag"):
        config_from_dict({"vehicle": {"motor_lag": True}})
    with pytest.raises(ConfigError, match="motor_thrust_min"):
        config_from_dict({"vehicle": {"motor_thrust_min": 9.0}})
    with pytest.raises(ConfigError, match="cannot lift"):
        config_from_dict({"vehicle": {"motor_limits": True, "motor_thrust_max": 3.0}})


def test_actuators_limits_is_folded_into_the_flown_config() -> None:
    sc = get_scenario("sim_b").with_overrides({"actuators": {"limits": True}})
    assert sc.config.vehicle.motor_limits and not get_scenario("sim_b").config.vehicle.motor_limits


def test_table_i_with_the_motor_model_on_does_not_fly() -> None:
    """The finding behind the flyable set: Table I's commands leave the attainable set."""
    sc = get_scenario("landing").with_overrides({"config": {"vehicle": {"motor_limits": True}}})
    r = simulate(sc, duration_s=1.0, estimator="vision", seed=1)
    assert r.saturated.mean() > 0.5 and np.abs(r.tau).max() > 10 * MX.torque_authority(
        HOVER, (1, 0, 0))


def test_motor_lag_delays_the_applied_thrust() -> None:
    sc = get_scenario("sim_b_flyable").with_overrides(IDEAL_SENSORS)
    lagged = simulate(sc, duration_s=0.5, estimator="noisy_truth")
    sc0 = sc.with_overrides({"config": {"vehicle": {"motor_lag": False}}})
    ideal = simulate(sc0, duration_s=0.5, estimator="noisy_truth")
    assert not np.array_equal(lagged.s_true, ideal.s_true)
    assert np.abs(lagged.s_true - ideal.s_true).max() < 0.05  # 30 ms of lag: small


# -- flyable scenarios ------------------------------------------------------------------------
def test_every_flyable_scenario_is_listed_and_flies_the_flyable_set() -> None:
    names = list_scenarios()
    for name in FLYABLE_SCENARIOS:
        assert name in names, name
        sc = get_scenario(name)
        c = sc.config.controller
        assert {k: getattr(c, k) for k in FLYABLE_GAINS} == FLYABLE_GAINS, name
        assert sc.config.vehicle.motor_limits and sc.config.vehicle.motor_lag, name
        # disturbances scaled to the vehicle: at most half the authority on each axis
        auth = MX.hover_authority(VEH.m, VEH.g)
        for term, ax in ((t, t.axis) for t in sc.disturbance.torque):
            lim = auth["yaw"] if ax == "z" else auth["roll"]
            assert abs(term.amp) <= 0.5 * lim, (name, ax)


def _check(name: str, duration_s: float, estimator: str | None = None) -> None:
    sc = get_scenario(name)
    if name.startswith("sim_"):
        sc = sc.with_overrides(IDEAL_SENSORS)
    r = simulate(sc, duration_s=duration_s, estimator=estimator, seed=1)
    ff = flight_figures(r)
    assert ff.failures(vision=r.estimator == "vision") == [], (name, ff)
    if FLYABLE_SCENARIOS[name]:
        assert ff.min_clearance_m >= 0.0, (name, ff.min_clearance_m)
    else:
        assert ff.min_clearance_m < -0.1, (name, ff.min_clearance_m)


@pytest.mark.parametrize("name,dur", [("sim_a_flyable", 10.0), ("sim_b_flyable", 10.0),
                                      ("landing_flyable", 6.0),
                                      ("landing_cbf_off_flyable", 6.0),
                                      ("exp_stationary_flyable", 6.0)])
def test_flyable_scenario_meets_the_bounds_and_keeps_its_result(name: str, dur: float) -> None:
    _check(name, dur)


@pytest.mark.slow
@pytest.mark.parametrize("name,dur,est", [("sim_c_flyable", 32.0, None),
                                          ("sim_c_apf_flyable", 32.0, None),
                                          ("sim_b_flyable", 10.0, "vision"),
                                          ("exp_line_flyable", 15.0, None),
                                          ("exp_figure8_flyable", 20.0, None)])
def test_flyable_scenario_long(name: str, dur: float, est: str | None) -> None:
    _check(name, dur, est)


# -- the bundled flyable samples --------------------------------------------------------------
SAMPLES = ROOT / "data_samples"


@pytest.mark.parametrize("sample", ["landing_flyable_cbf_on.mcap", "landing_flyable_cbf_off.bag"])
def test_logged_replay_of_a_flyable_sample_reproduces_its_commands(sample: str,
                                                                   tmp_path: Path) -> None:
    from quadlog.replay import replay

    path = SAMPLES / sample
    assert path.exists(), f"{path} is bundled (data_samples/README.md says how it was made)"
    res = replay(path, state_source="logged", out_dir=tmp_path / "r", report=False,
                 overlay=False)
    cmd = res.summary.to_dict()["commands"]
    assert cmd["thrust"]["rel_rmse"] <= 1e-12
    assert max(cmd["torque"]["rel_rmse"]) <= 1e-9
    # and the flight it holds is flyable: every logged command within the motors' authority
    # in >= 95 % of the steps (the replay's traces carry f and tau as recomputed)
    tr = res.traces
    inside = MX.authority_check(tr["f"].to_numpy(), tr[["tau_x", "tau_y", "tau_z"]].to_numpy())
    assert np.mean(inside) >= 0.95


def test_flyable_pipeline_parses_and_names_every_flyable_scenario() -> None:
    from quadlog.batch.pipeline import load_pipeline

    pipe = load_pipeline(ROOT / "pipelines" / "flyable.toml")
    assert pipe.simulate is not None
    assert set(pipe.simulate.scenarios) == set(FLYABLE_SCENARIOS)
