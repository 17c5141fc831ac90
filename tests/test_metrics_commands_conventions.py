"""Commands of other conventions: a log without torque is compared on its thrust; a log flown
by another controller gets an informative "different controller" verdict, never a fail."""

from __future__ import annotations

import numpy as np

from quadlog.metrics import verdicts
from quadlog.metrics.commands import compare_commands
from quadlog.metrics.verdicts import commands_verdict


def _cmp(tau_log: np.ndarray) -> dict:
    t = np.linspace(0, 1, 101)
    f_log = np.full(101, 14.7)
    f = f_log + 0.01
    return {"present": True, **compare_commands(t, f_log, tau_log, f, np.zeros((101, 3)),
                                                thrust_tol_N=0.05, torque_tol_Nm=0.01,
                                                max_lag_s=0.0)}


def test_thrust_only_log_is_compared_on_thrust() -> None:
    c = _cmp(np.full((101, 3), np.nan))  # AttitudeTarget: thrust + body rates, no torque
    assert c["n_compared"] == 101 and c["torque"]["rmse_Nm"] == [None] * 3
    v = commands_verdict(c, 0.05, 0.01)
    assert v["status"] == "pass" and "torque not in the log" in v["detail"]
    bad = dict(c, thrust=dict(c["thrust"], rmse_N=1.0))
    assert commands_verdict(bad, 0.05, 0.01)["status"] == "fail"


def test_other_controller_is_informative_not_fail() -> None:
    c = _cmp(np.ones((101, 3)))  # far from the replayed zero torque: a fail on our own stack
    assert commands_verdict(c, 0.05, 0.01)["status"] == "fail"
    v = commands_verdict(c, 0.05, 0.01, other_controller="PX4's controller")
    assert v["status"] == "n/a" and v["reason"] == "different controller"
    assert v["detail"].startswith("different controller: informative only")
    assert v["details"][0].startswith("the log was flown by PX4's")
    out = verdicts({"commands": {**c, "controller": "PX4's controller"},
                    "safety": {"min_clearance_m": 0.3}}, gamma=0.7, thrust_tol_N=0.05,
                   torque_tol_Nm=0.01, settle_band_m=0.1)
    assert out["commands_match"]["reason"] == "different controller"
    assert out["overall"]["status"] == "pass"
