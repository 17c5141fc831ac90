"""EEQ observer (13) and its bounds (20) / ERRATA tight bound, checked on the plant (10)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlog.controllers import observer as obs

G = 9.81
E3 = np.array([0.0, 0.0, 1.0])


def test_error_decays_geometrically_under_constant_eta_f() -> None:
    """With dv/dt = U + g e3 + eta_f (10) integrated by the same Euler step, (13) gives
    e_{k+1} = (1 - alpha dt) e_k exactly, whatever U does."""
    alpha, dt = 10.0, 0.002
    rng = np.random.default_rng(0)
    eta_f = np.array([0.7, -1.2, 2.5])
    e_v = rng.standard_normal(3)
    z = -alpha * e_v                       # ERRATA initial value: eta_hat(0) = 0
    err0 = np.linalg.norm(np.array(obs.eta_hat(z, e_v, alpha)) - eta_f)
    for k in range(1, 400):
        U = rng.uniform(-15, 15, 3)         # arbitrary applied command
        z = np.array(obs.z_step_euler(z, e_v, U, alpha, G, dt))
        e_v = e_v + dt * (U + G * E3 + eta_f)
        err = np.linalg.norm(np.array(obs.eta_hat(z, e_v, alpha)) - eta_f)
        assert math.isclose(err, err0 * (1 - alpha * dt) ** k, rel_tol=1e-9, abs_tol=1e-12)
    assert err < 1e-3 * err0


def test_exact_scheme_matches_continuous_decay_with_e_v_held() -> None:
    """z_step_exact is the exact solution of dz/dt = -alpha (w + z) with w held."""
    alpha, dt = 10.0, 0.01
    z0, e_v, U = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -0.2]), np.array([1.0, 2.0, -9.0])
    w = U + G * E3 + alpha * e_v
    z1 = np.array(obs.z_step_exact(z0, e_v, U, alpha, G, dt))
    np.testing.assert_allclose(z1, -w + (z0 + w) * np.exp(-alpha * dt), rtol=1e-14)
    # and fine Euler sub-steps converge to it
    z = z0.copy()
    for _ in range(10000):
        z = np.array(obs.z_step_euler(z, e_v, U, alpha, G, dt / 10000))
    np.testing.assert_allclose(z, z1, rtol=1e-4)
    # z_dot is the derivative used by both
    np.testing.assert_allclose(obs.z_dot(z0, e_v, U, alpha, G), -alpha * (w + z0))


def _run_sinusoidal(alpha: float, dt: float, T: float, scheme: str = "euler"):
    """eta_f(t) = a * sin(omega t + phi) per axis; the plant e_v is integrated exactly."""
    a = np.array([1.5, -1.0, 2.0])
    om = np.array([3.0, 5.0, 2.0])
    ph = np.array([0.3, 1.0, -0.5])
    eta = lambda t: a * np.sin(om * t + ph)
    eta_int = lambda t0, t1: a / om * (np.cos(om * t0 + ph) - np.cos(om * t1 + ph))
    eta2 = float(np.linalg.norm(a * om))                # >= ||d eta_f/dt|| for all t
    E0 = float(np.linalg.norm(eta(0.0)))                # e_eta(0) = -eta_f(0)
    rng = np.random.default_rng(1)
    e_v = np.array([0.2, -0.1, 0.4])
    z = -alpha * e_v
    step = obs.z_step_euler if scheme == "euler" else obs.z_step_exact
    ratios_tight, ratios_paper = [], []
    n = int(round(T / dt))
    for k in range(n + 1):
        t = k * dt
        err = np.linalg.norm(np.array(obs.eta_hat(z, e_v, alpha)) - eta(t))
        mt = obs.M_b_tight(t, alpha, eta2, E0)
        mp = obs.M_b_paper(t, alpha, eta2, E0)
        ratios_tight.append(err / mt)
        ratios_paper.append(err / mp)
        U = rng.uniform(-12, 12, 3)
        z = np.array(step(z, e_v, U, alpha, G, dt))
        e_v = e_v + dt * (U + G * E3) + eta_int(t, t + dt)
    return np.array(ratios_tight), np.array(ratios_paper)


def test_error_stays_within_both_bounds_under_bounded_derivative() -> None:
    rt, rp = _run_sinusoidal(alpha=10.0, dt=1e-4, T=3.0)
    # discretisation at dt = 1e-4 adds O(alpha dt) relative error; allow 1 %
    assert rt.max() <= 1.01
    assert rp.max() <= 1.01
    assert np.all(rt >= rp - 1e-12)     # tight bound is never looser
    assert rt.max() > 0.3               # the bound is informative, the test can fail


def test_bounds_fail_when_the_derivative_bound_is_understated() -> None:
    """Sanity of the test itself: with eta2 ten times too small the bound is violated."""
    alpha, dt = 10.0, 1e-4
    a, om = 2.0, 5.0
    e_v, z = np.zeros(3), np.zeros(3)
    worst = 0.0
    for k in range(30000):
        t = k * dt
        eta = np.array([a * np.sin(om * t), 0.0, 0.0])
        err = np.linalg.norm(np.array(obs.eta_hat(z, e_v, alpha)) - eta)
        worst = max(worst, err / obs.M_b_tight(t, alpha, a * om / 10, a * 1e-3 + 1e-9))
        z = np.array(obs.z_step_euler(z, e_v, np.zeros(3), alpha, G, dt))
        e_v = e_v + dt * (G * E3) + np.array(
            [a / om * (np.cos(om * t) - np.cos(om * (t + dt))), 0.0, 0.0])
    assert worst > 2.0


def test_exact_scheme_also_within_bound() -> None:
    rt, _ = _run_sinusoidal(alpha=10.0, dt=1e-3, T=2.0, scheme="exact")
    assert rt.max() <= 1.02


@settings(max_examples=300, deadline=None)
@given(st.floats(0.1, 50.0), st.floats(0.0, 20.0), st.floats(0.0, 20.0), st.floats(0.0, 5.0))
def test_bound_properties(alpha: float, eta2: float, E0: float, t: float) -> None:
    mp = obs.M_b_paper(t, alpha, eta2, E0)
    mt = obs.M_b_tight(t, alpha, eta2, E0)
    assert mt <= mp * (1 + 1e-12) + 1e-12
    assert mt >= 0.0
    # limits: M_b(0) = E0, M_b(inf) = eta2 / alpha
    assert math.isclose(obs.M_b_paper(0.0, alpha, eta2, E0), E0, rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(obs.M_b_tight(0.0, alpha, eta2, E0), E0, rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(obs.M_b_paper(1e3, alpha, eta2, E0), eta2 / alpha, rel_tol=1e-9,
                        abs_tol=1e-12)
    assert math.isclose(obs.M_b_tight(1e3, alpha, eta2, E0), eta2 / alpha, rel_tol=1e-9,
                        abs_tol=1e-12)
    # (20) as printed: sqrt((E0^2 - eta2^2/alpha^2) e^{-alpha t} + eta2^2/alpha^2); the printed
    # form cancels when E0 ~ eta2/alpha, hence the absolute tolerance (sqrt of round-off)
    ref = math.sqrt(max(0.0, (E0**2 - (eta2 / alpha) ** 2) * math.exp(-alpha * t)
                        + (eta2 / alpha) ** 2))
    assert math.isclose(mp, ref, rel_tol=1e-9, abs_tol=1e-7 * (1 + E0 + eta2 / alpha))
