"""The observer bounds (20) and ERRATA's tight bound over a column of times, compiled: the
controller's own functions (quadlog.controllers.observer, compiled inside this loop as the
kernel compiles them), not a second, vectorised copy of the formulas. Imported only when a
summary needs the bounds (it imports numba)."""

from __future__ import annotations

import numpy as np

from quadlog._jit import jit
from quadlog.controllers import kernel as _kernel  # noqa: F401 - registers the laws as jitable
from quadlog.controllers import observer as _obs


@jit
def bounds(t: np.ndarray, alpha: float, eta2: float, E0: float) -> tuple[np.ndarray, np.ndarray]:
    """(M_b_paper, M_b_tight) at each t [s since the observer started]."""
    n = t.shape[0]
    a = np.empty(n)
    b = np.empty(n)
    for i in range(n):
        a[i] = _obs.M_b_paper(t[i], alpha, eta2, E0)
        b[i] = _obs.M_b_tight(t[i], alpha, eta2, E0)
    return a, b
