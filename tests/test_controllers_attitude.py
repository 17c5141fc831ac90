"""Geometric RISE attitude law (29)-(36), desired attitude (25) with its guard, rates (26)-(27).

A small rigid-body integrator (4c)-(4d) lives in this file; the simulator is someone else's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlog.config import Config
from quadlog.controllers import attitude as att
from quadlog.controllers import attitude_ref as ref
from quadlog.geometry.so3 import C_inv_right_jacobian, exp_so3, hat, log_so3

CFG = Config()
C = CFG.controller
J = CFG.vehicle.J_array
J9 = tuple(J.ravel())
Ji = np.linalg.inv(J)


def _t9(M: np.ndarray) -> tuple:
    return tuple(np.asarray(M, dtype=float).ravel())


def _exp(v: np.ndarray) -> np.ndarray:
    """Rodrigues for one vector (cheaper than the stacked so3.exp_so3 in a tight loop)."""
    th = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    K = hat(v)
    if th < 1e-8:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(th) / th) * K + ((1 - math.cos(th)) / (th * th)) * (K @ K)


def _attitude_loop(R0, Om0, d_tau, rate_hz=500.0, T=2.0, plant_sub=5, rise_sign=1,
                   beta=C.beta, use_VT=True, Rd_fun=None):
    """Regulate/track R_d with the RISE law held over each period; plant at rate*plant_sub."""
    dt = 1.0 / rate_hz
    h = dt / plant_sub
    R, Om = R0.copy(), Om0.copy()
    VT = (0.0, 0.0, 0.0)
    t = 0.0
    hist = []
    for _ in range(int(round(T * rate_hz))):
        if Rd_fun is None:
            Rd, Od, dOd = np.eye(3), np.zeros(3), np.zeros(3)
        else:
            Rd, Od, dOd = Rd_fun(t)
        tau, e_R, e_O, eb = att.rise_control(_t9(R), _t9(Rd), tuple(Om), tuple(Od), tuple(dOd),
                                             VT, J9, C.kr1, C.kr2, C.kr3)
        if use_VT:
            VT = att.V_T_step(VT, eb, C.kr2, C.kr3, beta, rise_sign, dt)
        tau = np.array(tau)
        for _ in range(plant_sub):          # semi-implicit Euler on (4d), exact exp on (4c)
            Om = Om + h * (Ji @ (tau - np.cross(Om, J @ Om) + d_tau))
            R = R @ _exp(h * Om)
            t += h
        hist.append(np.linalg.norm(e_R))
    return np.array(hist), np.array(VT), R, Om


@pytest.mark.parametrize("deg", [30.0, 90.0, 150.0, 170.0])
def test_e_R_goes_to_zero_from_large_initial_errors(deg: float) -> None:
    rng = np.random.default_rng(int(deg))
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    R0 = exp_so3(math.radians(deg) * axis)
    hist, _, R, Om = _attitude_loop(R0, rng.uniform(-1, 1, 3), np.zeros(3), T=1.5)
    assert hist[0] == pytest.approx(math.radians(deg), rel=1e-9)
    assert hist[-1] < 1e-3
    assert np.linalg.norm(log_so3(R)) < 1e-3 and np.linalg.norm(Om) < 0.05
    # the Lie-algebra error decays without first growing past its start (fast, monotone-ish)
    assert hist.max() <= hist[0] + 1e-6


def test_constant_d_tau_is_rejected_and_V_T_converges_to_minus_d_tau() -> None:
    d_tau = np.array([0.6, -0.4, 0.3])
    R0 = exp_so3(np.array([0.4, -0.2, 0.3]))
    hist, VT, _, _ = _attitude_loop(R0, np.zeros(3), d_tau, T=4.0)
    assert hist[-1] < 2e-4
    np.testing.assert_allclose(VT, -d_tau, atol=0.02)
    # without the RISE integral the same disturbance leaves a steady attitude error
    hist0, _, _, _ = _attitude_loop(R0, np.zeros(3), d_tau, T=2.0, use_VT=False)
    assert hist0[-1] > 10 * max(hist[-1], 1e-5)
    # the printed sign of (36) (rise_sign = -1) still settles with Table I's beta = 1, since
    # kr3 kr2 ebar dominates (ERRATA (36)) - but a larger beta shows the difference
    hist_p, _, _, _ = _attitude_loop(R0, np.zeros(3), d_tau, T=3.0, rise_sign=-1)
    assert hist_p[-1] < 1e-2
    # ...but not to zero: V_T' = kr3 kr2 ebar - beta sign(ebar) = 0 leaves |ebar_i| =
    # beta / (kr3 kr2) on every axis, i.e. ||e_R|| = sqrt(3) beta / (kr1 kr2 kr3)
    assert hist_p[-1] == pytest.approx(math.sqrt(3) * C.beta / (C.kr1 * C.kr2 * C.kr3), rel=0.05)
    hist_p5, _, _, _ = _attitude_loop(R0, np.zeros(3), d_tau, T=2.0, rise_sign=-1, beta=20.0)
    hist_e5, _, _, _ = _attitude_loop(R0, np.zeros(3), d_tau, T=2.0, rise_sign=1, beta=20.0)
    assert np.mean(hist_p5[-250:]) > 3 * np.mean(hist_e5[-250:])


def test_tracks_a_rotating_reference() -> None:
    w0, w1 = np.array([0.5, -0.3, 0.8]), 0.2

    def Rd_fun(t):   # R_d = exp(phi(t) a), rotation about a fixed axis: exact Omega_d, dOmega_d
        a = w0 / np.linalg.norm(w0)
        rate = np.linalg.norm(w0) + w1 * t
        phi = np.linalg.norm(w0) * t + 0.5 * w1 * t * t
        return exp_so3(phi * a), rate * a, w1 * a

    hist, _, _, _ = _attitude_loop(exp_so3(np.array([1.0, 0.5, -0.5])), np.zeros(3),
                                   np.zeros(3), T=2.0, Rd_fun=Rd_fun)
    assert hist[-1] < 1e-3


def test_closed_loop_error_identity_of_35() -> None:
    """With tau from (35) on the plant (4d):
    J (d e_Omega/dt + kr1 C(e_R) e_Omega) = -(kr3 + kr2) ebar - V_T - d_tau   (ERRATA (36))."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        R = exp_so3(rng.uniform(-2, 2, 3))
        Rd0 = exp_so3(rng.uniform(-2, 2, 3))
        Om, w0, w1 = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        VT, d_tau = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        if np.linalg.norm(log_so3(R.T @ Rd0)) > 2.8:
            continue
        # R_d(t) with body rate w(t) = w0 + t w1 (second-order accurate over +-h)
        tau, e_R, e_O, eb = att.rise_control(_t9(R), _t9(Rd0), tuple(Om), tuple(w0), tuple(w1),
                                             tuple(VT), J9, C.kr1, C.kr2, C.kr3)
        Omd = Ji @ (np.array(tau) - np.cross(Om, J @ Om) + d_tau)
        h = 1e-5

        e_Om = [(R @ exp_so3(sg * h * Om + 0.5 * h * h * Omd)).T
                @ (Rd0 @ exp_so3(sg * h * w0 + 0.5 * h * h * w1)) @ (w0 + sg * h * w1)
                - (Om + sg * h * Omd) for sg in (1.0, -1.0)]
        de_O = (e_Om[0] - e_Om[1]) / (2 * h)
        lhs = J @ (de_O + C.kr1 * C_inv_right_jacobian(np.array(e_R)) @ np.array(e_O))
        rhs = -(C.kr3 + C.kr2) * np.array(eb) - VT - d_tau
        np.testing.assert_allclose(lhs, rhs, atol=1e-5 * (1 + np.abs(rhs).max()))


def test_V_T_dot_signs() -> None:
    eb = (0.1, -0.2, 0.0)
    d = att.V_T_dot(eb, 10.0, 5.0, 1.0, 1)
    assert d == pytest.approx((50 * 0.1 + 1, -50 * 0.2 - 1, 0.0))
    d = att.V_T_dot(eb, 10.0, 5.0, 1.0, -1)
    assert d == pytest.approx((50 * 0.1 - 1, -50 * 0.2 + 1, 0.0))


# ----------------------------------------------------------------------------- (25)-(27)


def _is_rotation(R: np.ndarray) -> bool:
    return np.allclose(R @ R.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(R) - 1) < 1e-12


def test_desired_attitude_properties() -> None:
    rng = np.random.default_rng(0)
    for _ in range(500):
        U = rng.uniform(-20, 20, 3)
        psi = rng.uniform(-math.pi, math.pi)
        Rd_t, guard = ref.desired_attitude(tuple(U), psi)
        Rd = np.array(Rd_t).reshape(3, 3)
        assert _is_rotation(Rd)
        np.testing.assert_allclose(Rd[:, 2], -U / np.linalg.norm(U), atol=1e-12)  # r3d
        Psi = np.array([math.cos(psi), math.sin(psi), 0.0])
        if not guard:
            # r1d is Psi projected on the plane normal to r3d, r2d normal to both
            p = Psi - (Psi @ Rd[:, 2]) * Rd[:, 2]
            np.testing.assert_allclose(Rd[:, 0], p / np.linalg.norm(p), atol=1e-9)
            assert abs(Rd[:, 1] @ Psi) < 1e-12
    # hover with psi_d = 0 is the identity (FRD body = NED world)
    Rd, guard = ref.desired_attitude((0.0, 0.0, -9.81), 0.0)
    np.testing.assert_allclose(np.array(Rd).reshape(3, 3), np.eye(3), atol=1e-15)
    assert not guard
    # psi_d = 90 deg: body x points east (world y)
    Rd, _ = ref.desired_attitude((0.0, 0.0, -9.81), math.pi / 2)
    np.testing.assert_allclose(np.array(Rd).reshape(3, 3)[:, 0], [0, 1, 0], atol=1e-15)


def test_psi_guard_when_thrust_axis_parallel_to_heading() -> None:
    psi = 0.3
    Psi = np.array([math.cos(psi), math.sin(psi), 0.0])
    Rd_prev_t, g0 = ref.desired_attitude(tuple(-9.81 * np.array([0.3, 0.1, 1.0])), psi)
    assert not g0
    Rd_prev = np.array(Rd_prev_t).reshape(3, 3)
    for eps in (0.0, 1e-9, 5e-4):
        r3 = Psi + eps * np.array([0.0, 0.0, 1.0])
        r3 /= np.linalg.norm(r3)
        U = -5.0 * r3
        Rd_t, guard = ref.desired_attitude(tuple(U), psi, Rd_prev_t)
        Rd = np.array(Rd_t).reshape(3, 3)
        assert guard
        assert _is_rotation(Rd) and np.all(np.isfinite(Rd))
        np.testing.assert_allclose(Rd[:, 2], r3, atol=1e-12)
        p = Rd_prev[:, 0] - (Rd_prev[:, 0] @ r3) * r3        # previous r1d, projected
        np.testing.assert_allclose(Rd[:, 0], p / np.linalg.norm(p), atol=1e-12)
        # without a previous R_d: Psi_perp is the second axis
        Rd0 = np.array(ref.desired_attitude(tuple(U), psi)[0]).reshape(3, 3)
        assert _is_rotation(Rd0)
        np.testing.assert_allclose(Rd0[:, 1], [-math.sin(psi), math.cos(psi), 0.0], atol=1e-3)
    # just outside the tolerance the printed formula is used
    r3 = Psi + 2e-3 * np.array([0.0, 0.0, 1.0])
    _, guard = ref.desired_attitude(tuple(-r3), psi, Rd_prev_t)
    assert not guard
    # ||U|| = 0: the previous R_d is kept
    Rd_t, guard = ref.desired_attitude((0.0, 0.0, 0.0), psi, Rd_prev_t)
    assert guard and Rd_t == Rd_prev_t


def test_desired_rates_exact_on_a_known_trajectory() -> None:
    """R_d' = R_d w^, R_d'' = R_d (w^ w^ + w1^) for body rate w(t): (26)-(27) give w and w1."""
    rng = np.random.default_rng(1)
    for _ in range(100):
        Rd = exp_so3(rng.uniform(-3, 3, 3))
        w, w1 = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        x2 = Rd @ hat(w)
        x3 = Rd @ (hat(w) @ hat(w) + hat(w1))
        Od, dOd = ref.desired_rates(_t9(Rd), _t9(x2), _t9(x3))
        np.testing.assert_allclose(Od, w, atol=1e-12)
        np.testing.assert_allclose(dOd, w1, atol=1e-11)
        # a symmetric perturbation of the estimate (R_d^T x2 not skew) is ignored by (26)
        S = rng.standard_normal((3, 3))
        Od2, _ = ref.desired_rates(_t9(Rd), _t9(x2 + Rd @ (S + S.T)), _t9(x3))
        np.testing.assert_allclose(Od2, w, atol=1e-12)
