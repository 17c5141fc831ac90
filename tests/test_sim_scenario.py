"""Scenario files: packaged = pipelines copies, validation errors, extends, kinematics."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quadlog.errors import ConfigError
from quadlog.sim.disturbances import DisturbanceModel, TargetMotion
from quadlog.sim.scenario import (
    builtin_dir,
    get_scenario,
    list_scenarios,
    load_scenario,
    resolve_scenario,
)

ROOT = Path(__file__).resolve().parents[1]
NAMES = ["sim_a", "sim_b", "sim_c", "sim_c_apf", "exp_stationary", "exp_line", "exp_figure8",
         "landing", "landing_cbf_off"]


def test_every_packaged_scenario_loads_and_pipelines_holds_identical_copies() -> None:
    packaged = sorted(p.name for p in builtin_dir().glob("*.toml"))
    assert set(f"{n}.toml" for n in NAMES) <= set(packaged)
    for name in packaged:
        copy = ROOT / "pipelines" / "scenarios" / name
        assert copy.read_bytes() == (builtin_dir() / name).read_bytes(), name
        sc = load_scenario(builtin_dir() / name)
        assert sc.name == name[:-5] and sc.description


def test_paper_settings() -> None:
    a, b = get_scenario("sim_a"), get_scenario("sim_b")
    assert not a.config.controller.cbf and b.config.controller.cbf
    for sc in (a, b):
        assert sc.config.controller.gamma == 0.7
        assert sc.config.vehicle.m == 1.5
        tm = TargetMotion(sc.target, sc.initial.target_p)
        for t in (0.0, 1.3, 7.0):
            assert tm.velocity(t) == pytest.approx(
                [3 * math.cos(0.4 * t), 3 * math.sin(0.4 * t), math.sin(2 * t)], abs=1e-12)
        d = DisturbanceModel(sc.disturbance, 1.5, np.random.default_rng(0))
        R9 = (1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0)
        for t in (0.0, 2.0):
            df_dt = d.eval(t, 0, 0, 0, R9)
            c, s = math.cos(t), math.sin(t)
            assert df_dt == pytest.approx((0.5 * c, 0.5 * c, 0.5 * s, c, c, s), abs=1e-12)
    c_ = get_scenario("sim_c")
    tm = TargetMotion(c_.target, (0, 0, 0))
    assert tm.velocity(3.0) == pytest.approx([math.cos(0.6), 2 * math.cos(1.2), 0.0])
    assert get_scenario("sim_c_apf").config.controller.apf
    assert get_scenario("landing_cbf_off").config.controller.cbf is False
    assert -get_scenario("landing").config.controller.s_d[2] < 0.7  # asks for less than gamma
    for n in ("exp_stationary", "exp_line", "exp_figure8"):
        sc = get_scenario(n)
        assert sc.rates.camera_hz == 20 and sc.rates.control_hz >= 200
        assert sc.disturbance.fan.enabled and sc.disturbance.fan.speed_ref == 0.312


def test_target_position_is_the_integral_of_velocity() -> None:
    sc = get_scenario("sim_a")
    tm = TargetMotion(sc.target, (1.0, 2.0, 3.0))
    assert tm.position(0.0) == pytest.approx([1.0, 2.0, 3.0])
    h = 1e-5
    for t in (0.5, 4.0, 11.0):
        v_fd = (np.array(tm.position(t + h)) - np.array(tm.position(t - h))) / (2 * h)
        a_fd = (np.array(tm.velocity(t + h)) - np.array(tm.velocity(t - h))) / (2 * h)
        assert v_fd == pytest.approx(tm.velocity(t), abs=1e-7)
        assert a_fd == pytest.approx(tm.acceleration(t), abs=1e-6)


def test_fan_wind_is_stronger_near_the_fan() -> None:
    fan = get_scenario("exp_stationary").disturbance
    d = DisturbanceModel(fan, 1.5, np.random.default_rng(0))
    R9 = (1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0)
    far = abs(d.eval(0.0, -1.0, 0.0, -1.0, R9)[0])
    mid = abs(d.eval(0.0, 0.0, 0.0, -1.0, R9)[0])
    near = abs(d.eval(0.0, 2.0, 0.0, -1.0, R9)[0])
    assert far < mid < near
    assert d.eval(0.0, 0.0, 0.0, -1.0, R9)[0] < 0  # blows along -x
    # speed_ref at distance_ref (gusts aside) and the drag force law
    f = fan.fan
    u = d.wind_speed(0.0, f.position[0] - f.distance_ref, 0.0, f.position[2])
    assert u == pytest.approx(f.speed_ref, rel=f.gust_rel + 1e-9)


def _write(tmp_path: Path, text: str, name: str = "mine.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_unknown_keys_are_one_line_errors_naming_file_and_key(tmp_path: Path) -> None:
    p = _write(tmp_path, 'duration_s = 3.0\n[rates]\ncontrol_hz = 500.0\ncamera_rate = 20.0\n')
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert str(p) in msg and "rates.camera_rate" in msg and "camera_hz" in msg
    assert "\n" not in msg
    p = _write(tmp_path, '[config.controller]\ngama = 0.5\n')
    with pytest.raises(ConfigError, match=r"config.controller.gama.*gamma"):
        load_scenario(p)
    p = _write(tmp_path, '[initial]\np = [1.0, 2.0]\n')
    with pytest.raises(ConfigError, match="initial.p"):
        load_scenario(p)
    p = _write(tmp_path, 'duration_s = -1.0\n')
    with pytest.raises(ConfigError, match="duration_s"):
        load_scenario(p)
    p = _write(tmp_path, '[sensors]\nestimator = "magic"\n')
    with pytest.raises(ConfigError, match="sensors.estimator"):
        load_scenario(p)
    p = _write(tmp_path, '[[target.term]]\naxis = "w"\n')
    with pytest.raises(ConfigError, match=r"target.term\[0\].axis"):
        load_scenario(p)
    with pytest.raises(ConfigError, match="unknown scenario 'sim_z'.*did you mean"):
        resolve_scenario("sim_z")
    with pytest.raises(ConfigError, match="no such scenario file"):
        resolve_scenario(str(tmp_path / "absent.toml"))


def test_extends_and_user_copies(tmp_path: Path) -> None:
    p = _write(tmp_path, 'extends = "sim_a"\nduration_s = 3.0\n[config.controller]\ngamma = 0.6\n')
    sc = load_scenario(p)
    a = get_scenario("sim_a")
    assert sc.duration_s == 3.0 and sc.config.controller.gamma == 0.6
    assert sc.config.controller.cbf is False  # inherited [config] keys stay
    assert sc.config.controller.s_d == a.config.controller.s_d
    assert sc.target == a.target and sc.name == "mine"
    cyc = _write(tmp_path, 'extends = "cyc"\n', "cyc.toml")
    with pytest.raises(ConfigError, match="cycle"):
        load_scenario(cyc)
    # a user's ./pipelines/scenarios copy shadows the packaged one by name
    d = tmp_path / "pipelines" / "scenarios"
    d.mkdir(parents=True)
    (d / "sim_a.toml").write_text('extends = "' + str(builtin_dir() / "sim_a.toml")
                                  + '"\nduration_s = 1.5\n')
    assert list_scenarios(tmp_path)["sim_a"] == d / "sim_a.toml"
    assert get_scenario("sim_a", cwd=tmp_path).duration_s == 1.5


def test_with_overrides_validates() -> None:
    sc = get_scenario("sim_b").with_overrides({"sensors": {"imu": {"gyro_noise": 0.0}}})
    assert sc.sensors.imu.gyro_noise == 0.0 and sc.sensors.imu.accel_noise > 0
    with pytest.raises(ConfigError):
        sc.with_overrides({"sensors": {"imu": {"gyro_noise": -1.0}}})
