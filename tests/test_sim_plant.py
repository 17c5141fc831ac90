"""The plant (4a)-(4d): RK4 against closed-form solutions, invariants, the quad-X mixer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlog.config import VehicleConfig
from quadlog.geometry.so3 import exp_so3
from quadlog.sim.plant import QuadPlant, QuadXMixer, quat_wxyz_to_R9, rpy_to_R

VEH = VehicleConfig()


def test_free_fall_and_hover_are_exact() -> None:
    pl = QuadPlant(VEH)
    pl.set_state(0.0, [0, 0, 0], [1.0, 0, 0], np.eye(3), [0, 0, 0])
    pl.advance(1.0, 0.0, (0.0, 0.0, 0.0))
    # z down: free fall p_z = g t^2 / 2, x drifts at 1 m/s
    assert pl.p == pytest.approx([1.0, 0.0, 0.5 * VEH.g], abs=1e-12)
    pl.set_state(0.0, [0, 0, -1], [0, 0, 0], np.eye(3), [0, 0, 0])
    pl.advance(2.0, VEH.m * VEH.g, (0.0, 0.0, 0.0))
    assert pl.p == pytest.approx([0, 0, -1], abs=1e-12)


def test_constant_rate_rotation_matches_exponential_map() -> None:
    w = np.array([0.3, -1.2, 2.0])
    pl = QuadPlant(VehicleConfig(J=((0.1, 0, 0), (0, 0.1, 0), (0, 0, 0.1))))  # w x Jw = 0
    R0 = rpy_to_R(0.2, -0.1, 0.5)
    pl.set_state(0.0, [0, 0, 0], [0, 0, 0], R0, w)
    pl.advance(3.0, 0.0, (0.0, 0.0, 0.0))
    # (4c): R(t) = R0 exp(t w^)
    assert np.abs(pl.R - R0 @ exp_so3(3.0 * w)).max() < 1e-9
    assert np.abs(pl.R @ pl.R.T - np.eye(3)).max() < 1e-14


def test_torque_free_rigid_body_conserves_energy_and_momentum() -> None:
    veh = VehicleConfig(J=((0.0756, 0.0, 0.0), (0.0, 0.09, 0.0), (0.0, 0.0, 0.1277)))
    J = veh.J_array
    pl = QuadPlant(veh, max_step_s=1e-3)
    pl.set_state(0.0, [0, 0, 0], [0, 0, 0], np.eye(3), [1.0, 2.0, -3.0])
    E0 = 0.5 * pl.omega @ J @ pl.omega
    L0 = pl.R @ J @ pl.omega  # world angular momentum
    pl.advance(5.0, 0.0, (0.0, 0.0, 0.0))
    assert 0.5 * pl.omega @ J @ pl.omega == pytest.approx(E0, rel=1e-7)
    assert pl.R @ J @ pl.omega == pytest.approx(L0, abs=1e-6)


def test_rk4_is_fourth_order() -> None:
    """Halving the step reduces the error by ~16 (tumbling body, thrust on)."""
    def run(h: float) -> np.ndarray:
        veh = VehicleConfig(J=((0.0756, 0.01, 0.0), (0.01, 0.0756, 0.0), (0.0, 0.0, 0.1277)))
        pl = QuadPlant(veh, max_step_s=h)
        pl.set_state(0.0, [0, 0, 0], [0, 0, 0], np.eye(3), [2.0, -1.0, 4.0])
        pl.advance(1.0, 20.0, (0.1, -0.2, 0.05))
        return np.array(pl.state)
    ref = run(1e-4)
    e1 = np.abs(run(0.02) - ref).max()
    e2 = np.abs(run(0.01) - ref).max()
    assert 10 < e1 / e2 < 22


def test_disturbances_enter_as_in_4b_4d() -> None:
    d = (0.3, -0.2, 0.1, 0.01, 0.02, -0.03)
    pl = QuadPlant(VEH, dist=lambda t, x, y, z, R: d)
    pl.set_state(0.0, [0, 0, 0], [0, 0, 0], np.eye(3), [0, 0, 0])
    k = pl.deriv(0.0, pl.state, VEH.m * VEH.g, 0.0, 0.0, 0.0)
    assert k[3:6] == pytest.approx(list(d[:3]))
    assert k[10:13] == pytest.approx(list(np.linalg.solve(VEH.J_array, d[3:])))
    acc, sf = pl.acceleration(VEH.m * VEH.g)
    assert acc == pytest.approx(list(d[:3]))
    # the accelerometer reads specific force: -g e3 (up) in hover plus d_f
    assert sf == pytest.approx([0.3, -0.2, 0.1 - VEH.g])


@pytest.mark.parametrize("dist", ["none", "time", "fan"])
def test_advance_gives_the_floats_of_rk4_step(dist: str) -> None:
    """advance (many steps in one compiled call) must be the same floats as RK4 step by step:
    same state bits after 200 steps, tumbling, thrust on, a full inertia matrix, for no
    disturbance, a Python function of time alone (flown as its values at the stage times) and
    the simulator's state-dependent fan model (compiled, asked at every stage)."""
    from quadlog.sim.disturbances import DisturbanceModel
    from quadlog.sim.scenario import get_scenario

    veh = VehicleConfig(J=((0.0756, 0.004, -0.002), (0.004, 0.09, 0.003),
                           (-0.002, 0.003, 0.1277)))

    def time_dist(t: float, x: float, y: float, z: float, R: object) -> tuple[float, ...]:
        return (0.3 * math.sin(3 * t), -0.2, 0.1 * math.cos(t), 0.01 * t, 0.02, -0.03 * t * t)

    fan = DisturbanceModel(get_scenario("landing").disturbance, veh.m, np.random.default_rng(2))
    fan.fan_on = True
    fn = {"none": None, "time": time_dist, "fan": fan.eval}[dist]
    rng = np.random.default_rng(7)
    for trial in range(5):
        p0, v0 = rng.normal(size=3), rng.normal(size=3)
        R0 = rpy_to_R(*rng.uniform(-1.0, 1.0, size=3))
        w0 = rng.normal(scale=2.0, size=3)
        f, tau = float(rng.uniform(5, 40)), tuple(float(x) for x in rng.normal(0, 0.3, 3))
        a = QuadPlant(veh, dist=fn, max_step_s=1e-3)
        b = QuadPlant(veh, dist=fn, max_step_s=1e-3)
        a.dist_time_only = b.dist_time_only = dist != "fan"
        for pl in (a, b):
            pl.set_state(0.1 * trial, p0, v0, R0, w0)
        steps = b._substeps(0.1 * trial + 0.2)
        assert steps is not None and steps[0] == 200
        a.advance(0.1 * trial + 0.2, f, tau)  # 200 steps of ~1 ms in one call
        for _ in range(steps[0]):
            b.rk4_step(steps[1], f, tau)
        assert a.state == b.state  # float equality, element by element


def test_a_state_dependent_python_disturbance_is_refused_with_a_clear_error() -> None:
    """A Python callable of the state has no compiled form: the plant says so rather than
    flying it as a function of time (it would be asked at stage times without the state)."""
    from quadlog.errors import QuadlogError

    pl = QuadPlant(VEH, dist=lambda t, x, y, z, R: (0.1 * x, 0.0, 0.0, 0.0, 0.0, 0.0))
    pl.set_state(0.0, [1.0, 0, 0], [0, 0, 0], np.eye(3), [0, 0, 0])
    with pytest.raises(QuadlogError, match="depends on the state"):
        pl.advance(0.01, VEH.m * VEH.g, (0.0, 0.0, 0.0))
    pl.dist_time_only = True  # the caller's word that it depends on time alone
    pl.advance(0.01, VEH.m * VEH.g, (0.0, 0.0, 0.0))


def test_fan_model_in_the_plant_is_the_model_s_eval() -> None:
    """The compiled fan (harmonic terms, gusts, distance gain, drag, torque about r_cp) gives
    the floats of DisturbanceModel.eval at random times, positions and attitudes."""
    from quadlog.sim import dynamics as dyn
    from quadlog.sim.disturbances import DisturbanceModel
    from quadlog.sim.scenario import get_scenario

    m = DisturbanceModel(get_scenario("landing").disturbance, VEH.m, np.random.default_rng(5))
    m.fan_on = True
    D = m.arrays()
    assert D.fan[0] == 1.0 and not D.time_only
    rng = np.random.default_rng(6)
    for _ in range(50):
        t = float(rng.uniform(0, 30))
        Y = np.concatenate([rng.normal(size=6), [1.0, 0.0, 0.0, 0.0], rng.normal(size=3)])
        q = rng.normal(size=4)
        Y[6:10] = q / np.linalg.norm(q)
        R9 = quat_wxyz_to_R9(*Y[6:10].tolist())
        got = dyn.plant_query(dyn.Q_DIST, Y, t, 0.0, 0.0, 0.0, 0.0, np.zeros(23), *D[:5])[:6]
        assert got == m.eval(t, float(Y[0]), float(Y[1]), float(Y[2]), R9)


def test_lagged_motors_take_the_fused_loop_with_the_floats_of_rk4_step() -> None:
    """advance_motors (the lag's mean wrench per sub-step, a disturbance of time alone) is
    the fused loop: the same state bits as stepping rk4_step with the same wrenches."""
    from quadlog.sim.plant import MotorLag

    veh = VehicleConfig(motor_limits=True, motor_lag=True)
    mixer = QuadXMixer(veh)

    def dist(t: float, x: float, y: float, z: float, R: object) -> tuple[float, ...]:
        return (0.2 * math.sin(t), 0.1, -0.3 * t, 0.01, -0.02 * t, 0.003)

    a, b = QuadPlant(veh, dist=dist), QuadPlant(veh, dist=dist)
    a.dist_time_only = b.dist_time_only = True
    for pl in (a, b):
        pl.set_state(0.0, [0.1, 0.2, -1.0], [0.3, -0.1, 0.2], rpy_to_R(0.1, -0.2, 0.3),
                     [0.5, -0.4, 0.2])
    la, lb = MotorLag.at_hover(veh, mixer), MotorLag.at_hover(veh, mixer)
    T_sp = mixer.to_motors(15.0, (0.05, -0.03, 0.01))
    for k in range(1, 21):  # 20 control periods of 5 ms, 5 sub-steps each
        t_end = 0.005 * k
        steps = b._substeps(t_end)
        assert steps is not None
        a.advance_motors(t_end, T_sp, la, mixer)
        for mean in lb.steps(T_sp, steps[1], steps[0]):
            f, tau = mixer.from_motors(mean)
            b.rk4_step(steps[1], f, tau)
        b.t = t_end
        assert a.state == b.state
        assert la.T.tolist() == lb.T.tolist()


def test_quaternion_matrix_is_a_rotation() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = np.array(quat_wxyz_to_R9(*q)).reshape(3, 3)
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-14
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_mixer_is_exact_inside_limits_and_respects_them_outside() -> None:
    mx = QuadXMixer(VEH)
    f, tau, sat = mx.limit(14.7, (0.1, -0.2, 0.01))
    assert not sat and f == 14.7 and tau == (0.1, -0.2, 0.01)
    # unclipped: A (A^-1 w) = w
    T = mx.motor_thrusts(14.7, (0.1, -0.2, 0.01))
    assert mx.A @ T == pytest.approx([14.7, 0.1, -0.2, 0.01])
    # a roll torque makes the right motors (+y) push less: tau_x = -sum y_i T_i
    Tr = mx.motor_thrusts(10.0, (0.5, 0.0, 0.0))
    assert Tr[0] < Tr[3] and Tr[1] < Tr[2]
    rng = np.random.default_rng(0)
    for _ in range(200):
        f = float(rng.uniform(-5, 40))
        tau = rng.normal(0, 3, 3)
        fl, tl, _ = mx.limit(f, tau)
        Tl = mx.motor_thrusts(fl, tl)
        assert Tl.min() >= -1e-9 and Tl.max() <= VEH.motor_thrust_max + 1e-9
        assert fl >= -1e-9


def test_mixer_keeps_attitude_authority_at_zero_thrust() -> None:
    """ERRATA: f -> 0 while descending; the torque is kept by adding thrust."""
    mx = QuadXMixer(VEH)
    f, tau, sat = mx.limit(0.0, (0.3, -0.2, 0.0))
    assert sat and f > 0
    assert tau == pytest.approx((0.3, -0.2, 0.0))
    assert math.isfinite(f)
