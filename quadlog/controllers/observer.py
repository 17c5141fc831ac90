"""EEQ observer (13) and its error bounds M_b (20) and the ERRATA's tighter bound.

    eta_hat = z + alpha e_v                                   (13), first line
    dz/dt   = -alpha (U_c + g e3 + z + alpha e_v)             (13), driven by the APPLIED U_c
                                                                    (ERRATA (13))

With e_eta = eta_hat - eta_f the error obeys de_eta/dt = -alpha e_eta - d(eta_f)/dt (15), so with
||d(eta_f)/dt|| <= eta2 and ||e_eta(0)|| <= E0:

    M_b(t)       = sqrt((E0^2 - eta2^2/alpha^2) e^{-alpha t} + eta2^2/alpha^2)     (20)
    M_b_tight(t) = (E0 - eta2/alpha) e^{-alpha t} + eta2/alpha                     (ERRATA)

The tight bound integrates d||e||/dt <= -alpha ||e|| + eta2 directly; it never exceeds (20):
M_b^2 - M_b_tight^2 = (E0 - eta2/alpha)^2 x (1 - x) >= 0 with x = e^{-alpha t}.

Discretisations of z over one controller period dt (inputs held over the period):
- ``z_step_euler``: forward Euler, the reference (ERRATA "Discretisation for replay").
- ``z_step_exact``: exact zero-order-hold solution of the linear ODE,
  z + w -> (z + w) e^{-alpha dt} with w = U_c + g e3 + alpha e_v.

Vectors are 3-tuples (any length-3 sequence is accepted); results are tuples of floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, float, float]


def eta_hat(z: Sequence[float], e_v: Sequence[float], alpha: float) -> Vec:
    """(13): estimate of eta_f [m/s^2] from the auxiliary state z and e_v [m/s]."""
    return (z[0] + alpha * e_v[0], z[1] + alpha * e_v[1], z[2] + alpha * e_v[2])


def z_dot(z: Sequence[float], e_v: Sequence[float], U_applied: Sequence[float],
          alpha: float, g: float) -> Vec:
    """(13): dz/dt [m/s^3] given the applied outer-loop command U_c [m/s^2]."""
    return (-alpha * (U_applied[0] + z[0] + alpha * e_v[0]),
            -alpha * (U_applied[1] + z[1] + alpha * e_v[1]),
            -alpha * (U_applied[2] + g + z[2] + alpha * e_v[2]))


def z_step_euler(z: Sequence[float], e_v: Sequence[float], U_applied: Sequence[float],
                 alpha: float, g: float, dt: float) -> Vec:
    """Forward-Euler update of z over dt [s] (the reference discretisation)."""
    a = alpha * dt
    return (z[0] - a * (U_applied[0] + z[0] + alpha * e_v[0]),
            z[1] - a * (U_applied[1] + z[1] + alpha * e_v[1]),
            z[2] - a * (U_applied[2] + g + z[2] + alpha * e_v[2]))


def z_step_exact(z: Sequence[float], e_v: Sequence[float], U_applied: Sequence[float],
                 alpha: float, g: float, dt: float) -> Vec:
    """Exact zero-order-hold update of z over dt [s] (U_c and e_v held over the period)."""
    q = math.exp(-alpha * dt)
    w0 = U_applied[0] + alpha * e_v[0]
    w1 = U_applied[1] + alpha * e_v[1]
    w2 = U_applied[2] + g + alpha * e_v[2]
    return ((z[0] + w0) * q - w0, (z[1] + w1) * q - w1, (z[2] + w2) * q - w2)


def M_b_paper(t_s: float, alpha: float, eta_dot_bound: float, err0_bound: float) -> float:
    """(20): bound [m/s^2] on ||eta_hat - eta_f|| at t_s seconds after the observer started."""
    if t_s < 0.0:
        t_s = 0.0
    # (E0^2 - ss) x + ss written as E0^2 x + ss (1 - x): same value, no cancellation
    x = math.exp(-alpha * t_s)
    ss = (eta_dot_bound / alpha) ** 2
    return math.sqrt(err0_bound * err0_bound * x - ss * math.expm1(-alpha * t_s))


def M_b_tight(t_s: float, alpha: float, eta_dot_bound: float, err0_bound: float) -> float:
    """ERRATA's tighter bound [m/s^2]: (E0 - eta2/alpha) e^{-alpha t} + eta2/alpha."""
    if t_s < 0.0:
        t_s = 0.0
    ss = eta_dot_bound / alpha
    return err0_bound * math.exp(-alpha * t_s) - ss * math.expm1(-alpha * t_s)
