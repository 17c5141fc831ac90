"""Levant's differentiator (28) in the ERRATA form, on known signals."""

from __future__ import annotations

import math

import numpy as np

from quadlog.controllers.differentiator import levant_step_euler, levant_step_substeps

K = (10.0, 20.0, 30.0)   # Table I kx1, kx2, kx3


def _run(signal, d1, d2, rate_hz=500.0, T=30.0, t_skip=5.0, n_sub=1):
    dt = 1.0 / rate_hz
    x1, x2, x3 = (0.0,), (0.0,), (0.0,)
    e1, e2 = [], []
    for k in range(int(T * rate_hz)):
        t = k * dt
        if t > t_skip:
            e1.append(x2[0] - d1(t))
            e2.append(x3[0] - d2(t))
        if n_sub == 1:
            x1, x2, x3 = levant_step_euler(x1, x2, x3, (signal(t),), *K, dt)
        else:
            x1, x2, x3 = levant_step_substeps(x1, x2, x3, (signal(t),), *K, dt, n_sub)
    return math.sqrt(np.mean(np.square(e1))), math.sqrt(np.mean(np.square(e2)))


def test_recovers_first_and_second_derivative_of_sin() -> None:
    """ERRATA (28): RMS error of the first derivative ~0.0007 at 500 Hz after the transient."""
    rms1, rms2 = _run(math.sin, math.cos, lambda t: -math.sin(t))
    assert 1e-4 < rms1 < 3e-3          # same order of magnitude as ERRATA's 0.0007
    assert rms2 < 0.1                  # |d2/dt2 sin| <= 1; chattering ~ kx3 dt


def test_printed_exponents_do_not_differentiate() -> None:
    """The printed (28) (1/3 on the first line, 2/3 on the second) leaves an O(1) error."""
    dt = 1 / 500
    x1 = x2 = x3 = 0.0
    err = []
    for k in range(int(30 / dt)):
        t = k * dt
        if t > 5:
            err.append(x2 - math.cos(t))
        e = math.sin(t) - x1
        sg = math.copysign(1.0, e) if e else 0.0
        x1, x2, x3 = (x1 + dt * (K[0] * abs(e) ** (1 / 3) * sg + x2),
                      x2 + dt * (K[1] * abs(e) ** (2 / 3) * sg + x3), x3 + dt * K[2] * sg)
    assert math.sqrt(np.mean(np.square(err))) > 0.5


def test_polynomial_signal_exact_after_convergence() -> None:
    """A quadratic has a constant second derivative: x3 -> 2a, x2 -> 2a t + b."""
    a, b = 0.3, -0.2
    rms1, rms2 = _run(lambda t: a * t * t + b * t, lambda t: 2 * a * t + b, lambda t: 2 * a,
                      T=10.0, t_skip=5.0)
    assert rms1 < 2e-3 and rms2 < 0.1


def test_elementwise_on_a_matrix_signal() -> None:
    """Nine independent elements give the same result as nine scalar runs."""
    dt = 1 / 500
    rng = np.random.default_rng(0)
    w = rng.uniform(0.5, 2, 9)
    x1, x2, x3 = (0.0,) * 9, (0.0,) * 9, (0.0,) * 9
    s1 = [((0.0,), (0.0,), (0.0,)) for _ in range(9)]
    for k in range(2000):
        f = tuple(math.sin(wi * k * dt) for wi in w)
        x1, x2, x3 = levant_step_euler(x1, x2, x3, f, *K, dt)
        s1 = [levant_step_euler(*s, (f[i],), *K, dt) for i, s in enumerate(s1)]
    assert x2 == tuple(s[1][0] for s in s1)
    t = 1999 * dt
    np.testing.assert_allclose(x2, w * np.cos(w * t), atol=0.02)


def test_sign_zero_and_substeps_limit() -> None:
    # at e = 0 only the integrator chain moves
    x = levant_step_euler((1.0,), (2.0,), (3.0,), (1.0,), *K, 0.1)
    assert x == ((1.0 + 0.2,), (2.0 + 0.3,), (3.0,))
    # one sub-step is one Euler step
    a = levant_step_substeps((0.1,), (0.2,), (0.3,), (0.5,), *K, 0.01, 1)
    assert a == levant_step_euler((0.1,), (0.2,), (0.3,), (0.5,), *K, 0.01)
    # sub-stepping against a held (staircase) input tracks the staircase, not the signal:
    # documented as not better (differentiator.py)
    rms1_sub, _ = _run(math.sin, math.cos, lambda t: -math.sin(t), T=15.0, n_sub=8)
    assert rms1_sub < 0.05
