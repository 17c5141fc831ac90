"""The what-if's fidelity: measured against the recorded mocap positions (the raw samples at
the command stamps), never the reconstruction's own smoothed and clock-shifted track, and "n/a"
with the reason, no number, when the baseline diverged or less than 1 s was compared (a run
that stopped at once read "position RMSE 0 m ... departs: never" on one row)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from quadlog.whatif.api import FIDELITY_MIN_S, fidelity, recorded_positions
from quadlog.whatif.reflight import Reflight


def _run(t: np.ndarray, p: np.ndarray, status: str = "ok",
         diverged_t_s: float | None = None) -> tuple[Reflight, np.ndarray]:
    ns = (t * 1e9).astype(np.int64)
    tr = pd.DataFrame({"stamp_ns": ns, "t_s": t,
                       **{f"p_vehicle_{a}": p[:, i] for i, a in enumerate("xyz")}})
    return Reflight("baseline", "ideal", tr, status, diverged_t_s), ns


def test_fidelity_is_n_a_when_the_baseline_diverged_or_too_little_was_compared() -> None:
    t = np.arange(0, 3.0, 0.01)
    p = np.zeros((len(t), 3))
    r, ns = _run(t, p)
    ok = fidelity(r, p + 0.01, None, ns)
    assert ok["status"] == "ok" and ok["position_rmse_m"] == pytest.approx(math.sqrt(3) * 0.01)
    div, _ = _run(t[:9], p[:9], "diverged", 0.08)
    f = fidelity(div, p, None, ns)
    assert f["status"] == "n/a" and f["position_rmse_m"] is None
    assert f["departure_t_s"] is None and "diverged at t = 0.08 s" in f["note"]
    short, _ = _run(t[:50], p[:50])
    g = fidelity(short, p, None, ns)
    assert g["status"] == "n/a" and g["position_rmse_m"] is None
    assert f"less than {FIDELITY_MIN_S:g} s" in g["note"] and g["compared_s"] < 1.0


def test_recorded_positions_are_the_raw_samples_on_the_fitted_clock() -> None:
    ns = np.arange(0, 100, dtype=np.int64) * 10_000_000  # 100 Hz
    p = np.column_stack([ns * 1e-9, np.zeros(100), np.zeros(100)])
    p[7] = np.nan
    q = ns[10:20] + 5_000_000
    got = recorded_positions(ns, p, q)
    np.testing.assert_allclose(got[:, 0], q * 1e-9)
    shifted = recorded_positions(ns, p, q, offset_s=0.02)  # the stamps 20 ms late
    np.testing.assert_allclose(shifted[:, 0], q * 1e-9 + 0.02)
    assert np.isnan(recorded_positions(ns, p, ns[-1:] + 10**8)).all()
