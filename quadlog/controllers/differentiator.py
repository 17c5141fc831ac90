"""Levant's second-order sliding-mode differentiator (28), as corrected in ERRATA (28).

The printed (28) has the exponents swapped (1/3 on the first line, 2/3 on the second) and a
matrix norm; the differentiator that converges is Levant's, elementwise, with e = f - x1:

    dx1/dt = kx1 |e|^{2/3} sign(e) + x2
    dx2/dt = kx2 |e|^{1/3} sign(e) + x3        x2 ~ df/dt
    dx3/dt = kx3 sign(e)                       x3 ~ d2f/dt2

applied to each of the 9 elements of R_d (f = R_d). Initial values (ERRATA): x1 = R_d(0),
x2 = x3 = 0.

Discretisations over one controller period dt with f held (zero-order hold):
- ``levant_step_euler``: one forward-Euler step (the reference, ERRATA "Discretisation").
- ``levant_step_substeps``: ``n`` Euler sub-steps of dt/n with f held, offered by scheme
  "exact" through ``controller.exact_substeps`` (default 1, i.e. plain Euler). Sub-stepping
  does NOT help here: f = R_d is itself a zero-order-hold staircase, and the finer steps follow
  the staircase's jumps. Measured on sin t at 500 Hz, gains 10/20/30: RMS error of x2 after 5 s
  is 0.00075 with one Euler step per period and 0.0075 with 8 sub-steps (and 1.55 with the
  printed exponents). See tests/test_controllers_differentiator.py.

Works on any equal-length sequences (9 for R_d, 1 for a scalar signal); returns tuples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def levant_elem(a: float, b: float, c: float, y: float, kx1: float, kx2: float, kx3: float,
                dt: float) -> tuple[float, float, float]:
    """One forward-Euler step of (28) (ERRATA form) for one element: (x1, x2, x3) = (a, b, c)
    towards the held input y; returns the new (x1, x2, x3). The one implementation (compiled
    inside the controller stack's step)."""
    e = y - a
    if e > 0.0:
        r = math.cbrt(e)                   # |e|^{1/3}
        return a + kx1 * dt * r * r + dt * b, b + kx2 * dt * r + dt * c, c + kx3 * dt
    if e < 0.0:
        r = math.cbrt(-e)
        return a - kx1 * dt * r * r + dt * b, b - kx2 * dt * r + dt * c, c - kx3 * dt
    return a + dt * b, b + dt * c, c       # sign(0) = 0


def levant_elem_substeps(a: float, b: float, c: float, y: float, kx1: float, kx2: float,
                         kx3: float, dt: float, n: int) -> tuple[float, float, float]:
    """``n`` forward-Euler sub-steps of dt/n with y held, for one element."""
    h = dt / n
    for _ in range(n):
        a, b, c = levant_elem(a, b, c, y, kx1, kx2, kx3, h)
    return a, b, c


def levant_step_euler(x1: Sequence[float], x2: Sequence[float], x3: Sequence[float],
                      f: Sequence[float], kx1: float, kx2: float, kx3: float, dt: float
                      ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """One forward-Euler step of (28) for every element (:func:`levant_elem`); returns
    (x1, x2, x3)."""
    n1, n2, n3 = zip(*(levant_elem(a, b, c, y, kx1, kx2, kx3, dt)
                       for a, b, c, y in zip(x1, x2, x3, f, strict=True)), strict=True)
    return tuple(n1), tuple(n2), tuple(n3)


def levant_step_substeps(x1: Sequence[float], x2: Sequence[float], x3: Sequence[float],
                         f: Sequence[float], kx1: float, kx2: float, kx3: float, dt: float,
                         n: int) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """``n`` forward-Euler sub-steps of dt/n with f held (scheme "exact"), element by element
    (the elements are independent: the same floats as sub-stepping all of them together)."""
    n1, n2, n3 = zip(*(levant_elem_substeps(a, b, c, y, kx1, kx2, kx3, dt, n)
                       for a, b, c, y in zip(x1, x2, x3, f, strict=True)), strict=True)
    return tuple(n1), tuple(n2), tuple(n3)
