"""The what-if's figures that say how firm they are: commanded and applied peak torque under
two names (``peak_torque_Nm`` was the lagged motors' output while the simulator's applied-wrench
topic holds the limited setpoint before the lag), and the settling time's margin to the band
edge with a "fragile" flag (a settling time a few mm inside the band flipped by 51 % with a
candidate that moved the tag off-centre)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from quadlog.config import load_config
from quadlog.whatif.figures import FRAGILE_SHARE, run_figures, settling_margin


def test_commanded_and_applied_peak_torque_are_two_figures() -> None:
    n = 200
    t = np.arange(n) * 0.005
    tau_cmd = np.zeros((n, 3))
    tau_cmd[50] = [3.0, 4.0, 0.0]  # a 5 N m command spike the limits and the lag flatten
    tau_app = np.zeros((n, 3))
    tau_app[50:60, 0] = 1.2
    tr = pd.DataFrame({"t_s": t, "s_z": np.full(n, -1.0), "f_applied": np.full(n, 10.0),
                       "dt_s": np.full(n, 0.005),
                       **{f"tau_{a}": tau_cmd[:, i] for i, a in enumerate("xyz")},
                       **{f"tau_applied_{a}": tau_app[:, i] for i, a in enumerate("xyz")}})
    eff = run_figures(tr, load_config())["effort"]
    assert eff["peak_torque_commanded_Nm"] == pytest.approx(5.0)
    assert eff["peak_torque_applied_Nm"] == pytest.approx(1.2)
    assert eff["peak_torque_Nm"] == eff["peak_torque_applied_Nm"]


def test_a_settling_time_just_inside_the_band_is_fragile() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    band = 0.05
    decay = 0.3 * np.exp(-2.0 * t)
    for steady, fragile in ((band - 0.003, True), (0.01, False)):
        err = decay + steady
        from quadlog.metrics.tracking import settling_time

        ts = settling_time(t, err, band)
        got = settling_margin(t, err, ts, band)
        assert got["settling_margin_m"] == pytest.approx(band - float(err[t >= got[
            "settling_margin_window_s"][0] - 1e-9].max()))
        assert got["settling_fragile"] is fragile, (steady, got)
        assert (got["settling_margin_m"] < FRAGILE_SHARE * band) is fragile
    none = settling_margin(t, np.full_like(t, 1.0), None, band)
    assert none["settling_margin_m"] is None and none["settling_fragile"] is None
