"""CBF-QP (40)-(43): closed form vs OSQP, the constraint, optimality, (42) on the true plant;
and the APF baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlog.controllers import apf
from quadlog.controllers import cbf_qp as cbf

G = 9.81
K1, K2, GAMMA = 5.0, 5.0, 0.7


def _random_inputs(rng: np.random.Generator, n: int):
    for _ in range(n):
        U = rng.uniform(-30, 30, 3)
        s = rng.uniform(-3, 3, 3)
        s[2] = rng.choice([-1, 1]) * rng.uniform(0.05, 5.0)
        e_v = rng.uniform(-4, 4, 3)
        eta = rng.uniform(-5, 5, 3)
        M_b = rng.uniform(0, 5)
        yield U, s, e_v, eta, M_b


def test_closed_form_equals_osqp_on_thousands_of_random_inputs() -> None:
    rng = np.random.default_rng(0)
    solver = cbf.OsqpCbfSolver()
    n_active = 0
    iters = []
    for U, s, e_v, eta, M_b in _random_inputs(rng, 3000):
        a_z, B = cbf.cbf_constraint(s, e_v, eta, M_b, K1, K2, GAMMA, G)
        Uc1, act1, sl1, st1 = cbf.solve_closed_form(U, a_z, B)
        Uc2, act2, sl2, st2, it = solver.solve(U, a_z, B)
        assert cbf.STATUS_TEXT[st1] == "solved" and st2 == "solved"
        np.testing.assert_allclose(Uc2, Uc1, atol=1e-6, rtol=0)
        assert act1 == act2
        assert abs(sl1 - sl2) <= 1e-6 * max(1.0, abs(a_z))
        n_active += act1
        iters.append(it)
    # both branches exercised in volume
    assert 300 < n_active < 2700
    assert max(iters) < 4000


def test_constraint_holds_and_inactive_command_is_untouched() -> None:
    rng = np.random.default_rng(1)
    for U, s, e_v, eta, M_b in _random_inputs(rng, 3000):
        a_z, B = cbf.cbf_constraint(s, e_v, eta, M_b, K1, K2, GAMMA, G)
        Uc, active, slack, _ = cbf.solve_closed_form(U, a_z, B)
        assert a_z * Uc[2] <= B + 1e-9 * (1 + abs(B))               # A U_c <= B
        assert slack >= -1e-9 * (1 + abs(B))
        if a_z * U[2] <= B:
            assert not active
            assert Uc == tuple(U)                                   # bit-identical
            assert slack == B - a_z * U[2]
        else:
            assert active
            assert Uc[0] == U[0] and Uc[1] == U[1]                  # only along A^T = e3
            assert abs(slack) <= 1e-9 * (1 + abs(B))


def test_closed_form_is_the_minimiser() -> None:
    """Every feasible point is at least as far from U as U_c (projection onto a half-space)."""
    rng = np.random.default_rng(2)
    for U, s, e_v, eta, M_b in _random_inputs(rng, 200):
        a_z, B = cbf.cbf_constraint(s, e_v, eta, M_b, K1, K2, GAMMA, G)
        Uc, *_ = cbf.solve_closed_form(U, a_z, B)
        d = np.linalg.norm(np.array(Uc) - U)
        for _ in range(50):
            V = np.array(Uc) + rng.normal(0, 2, 3)
            if a_z * V[2] <= B:
                assert np.linalg.norm(V - U) >= d - 1e-9


def test_B_matches_the_robust_form_of_42() -> None:
    """With eta_f = eta_hat - e for ANY ||e|| <= M_b, applying U_c makes
    h'' + (k1 + k2) h' + k1 k2 h >= 0 on the plant (10): (42) holds for the true dynamics."""
    rng = np.random.default_rng(3)
    n_active = 0
    for U, s, e_v, eta, M_b in _random_inputs(rng, 2000):
        a_z, B = cbf.cbf_constraint(s, e_v, eta, M_b, K1, K2, GAMMA, G)
        Uc, active, *_ = cbf.solve_closed_form(U, a_z, B)
        sz, vz = s[2], e_v[2]
        h = sz * sz - GAMMA**2
        hd = 2 * sz * vz
        for e_z in (-M_b, M_b, rng.uniform(-M_b, M_b)):
            eta_f_z = eta[2] - e_z
            hdd = 2 * vz * vz + 2 * sz * (Uc[2] + G + eta_f_z)    # e_v' = U_c + g e3 + eta_f
            val = hdd + (K1 + K2) * hd + K1 * K2 * h
            assert val >= -1e-8 * (1 + abs(B))
            if active:
                # on the boundary A U_c = B the margin is (s_z - e_z)^2 + M_b^2 - e_z^2,
                # i.e. (|s_z| - M_b)^2 in the worst case e_z = M_b sign(s_z) (Young's slack)
                assert val == pytest.approx((sz - e_z) ** 2 + M_b**2 - e_z**2,
                                            abs=1e-8 * (1 + abs(B)))
        n_active += active
    assert n_active > 200


def test_barrier_and_degenerate_constraint() -> None:
    assert cbf.barrier_h([0.0, 0.0, -1.0], 0.7) == pytest.approx(1 - 0.49)
    assert cbf.barrier_h([5.0, 5.0, 0.7], 0.7) == pytest.approx(0.0)
    assert cbf.barrier_h([0.0, 0.0, 0.7], 0.7) == cbf.barrier_h([0.0, 0.0, -0.7], 0.7)
    # s_z = 0: A = 0, the constraint is 0 <= B; with B < 0 nothing is feasible
    a_z, B = cbf.cbf_constraint([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0,
                                K1, K2, GAMMA, G)
    assert a_z == 0.0 and B < 0.0
    U = (1.0, 2.0, -9.0)
    Uc, active, slack, status = cbf.solve_closed_form(U, a_z, B)
    assert Uc == U and not active and cbf.STATUS_TEXT[status] == "infeasible" and slack == B


def test_osqp_warm_start_and_reuse() -> None:
    """One solver object serves many problems with changing A, q and u."""
    solver = cbf.OsqpCbfSolver()
    Uc, active, _, status, _ = solver.solve((0.0, 0.0, -9.81), 2.0, -30.0)   # s_z = -1
    assert status == "solved" and active
    assert Uc[2] == pytest.approx(-15.0, abs=1e-6)
    Uc, active, _, status, _ = solver.solve((1.0, 0.0, -9.81), -2.0, 100.0)  # inactive
    assert not active and np.allclose(Uc, (1.0, 0.0, -9.81), atol=1e-6)
    # degenerate s_z = 0 with B < 0: infeasible, U passed through like the closed form
    U = (1.0, 2.0, -9.0)
    Uc, active, slack, status, _ = solver.solve(U, 0.0, -5.0)
    assert (Uc, active, slack, status) == (U, False, -5.0, "infeasible")
    assert cbf.solve_closed_form(U, 0.0, -5.0) == (U, False, -5.0, cbf.INFEASIBLE)
    # and the solver recovers on the next, feasible problem
    Uc, active, _, status, _ = solver.solve((0.0, 0.0, -9.81), 2.0, -30.0)
    assert status == "solved" and Uc[2] == pytest.approx(-15.0, abs=1e-6)


def _U_rep(rho: float, k: float, rho0: float) -> float:
    return 0.5 * k * (1 / rho - 1 / rho0) ** 2 if rho < rho0 else 0.0


def test_apf_is_the_negative_gradient_of_khatibs_potential() -> None:
    k, rho0 = 4.0, 1.0
    for s_z in (-0.95, -0.8, -0.5, -0.3, 0.3, 0.6, 0.99):
        h = 1e-6
        grad = (_U_rep(abs(s_z + h), k, rho0) - _U_rep(abs(s_z - h), k, rho0)) / (2 * h)
        assert apf.apf_accel_z(s_z, k, rho0) == pytest.approx(-grad, rel=1e-6)
    assert apf.apf_accel_z(-1.0, k, rho0) == 0.0
    assert apf.apf_accel_z(-3.0, k, rho0) == 0.0
    # above the target (s_z < 0, z down) the push is upwards (negative z) and grows closer in
    assert apf.apf_accel_z(-0.5, k, rho0) < apf.apf_accel_z(-0.8, k, rho0) < 0.0
    assert apf.apf_accel_z(0.5, k, rho0) > 0.0
    assert math.isfinite(apf.apf_accel_z(0.0, k, rho0)) and apf.apf_accel_z(0.0, k, rho0) < 0
