"""One tracking reference: whole-run and steady RMSE, settling and the position-error chart use
the reachable reference (the CBF-feasible s_d', the APF's settled mean); the raw s_d's figure
keeps its own name; a what-if measures every candidate on the baseline's reference; regress
compares an older baseline by the figure's meaning.

Findings: "tracking RMSE 0.414 m includes the transient" was measured against the unreachable
s_d while steady RMSE and settling used s_d' (against which the whole-run RMSE is 0.123 m); the
e_p chart showed a constant -0.4 m beside "settled"; in a what-if, CBF-off "won" on position
RMSE only because it was allowed to reach the unsafe reference.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from quadlog.batch.regress import Entry, compare, parse_tolerances
from quadlog.config import Config

K = ("log1", "paper", "logged")


def _hold(gamma: float = 0.7, n: int = 400, z: float | None = None) -> pd.DataFrame:
    """Traces of a run that sits at s_z = z (default -gamma) under s_d = [0, 0, -0.4]."""
    t = np.linspace(0.0, 4.0, n)
    zz = np.full(n, -gamma if z is None else z)
    d = {"t_s": t, "stamp_ns": (t * 1e9).astype(np.int64)}
    for a, v in zip("xyz", (np.zeros(n), np.zeros(n), zz), strict=True):
        d[f"s_{a}"] = v
        d[f"s_true_{a}"] = v
        d[f"e_p_{a}"] = v - (-0.4 if a == "z" else 0.0)
        d[f"e_R_{a}"] = np.zeros(n)
        d[f"e_Omega_{a}"] = np.zeros(n)
    d["f"] = np.full(n, 14.7)
    return pd.DataFrame(d)


def test_a_whatif_measures_every_candidate_on_the_baselines_reference():
    from quadlog.whatif.figures import run_figures

    base = Config().with_overrides({"controller": {"s_d": [0.0, 0.0, -0.4]}})
    off = base.with_overrides({"controller": {"cbf": False}})
    b = run_figures(_hold(), base)
    assert b["tracking"]["position_reference"] == "cbf_feasible"
    assert b["tracking"]["position_rmse_m"] == 0.0  # on s_d'
    ref = ("cbf_feasible", np.asarray(b["tracking"]["position_s_ref_m"]))
    # the CBF-off candidate reaches s_d (0.4 m above, inside gamma): on its own reference it
    # would score 0 and "win"; on the baseline's it is 0.3 m off the reachable reference
    own = run_figures(_hold(z=-0.4), off)
    assert own["tracking"]["position_rmse_m"] == 0.0
    same = run_figures(_hold(z=-0.4), off, ref)
    assert same["tracking"]["position_rmse_m"] == pytest.approx(0.3)
    assert same["tracking"]["position_reference"] == "cbf_feasible"


def _summ(schema: str, rmse: float, rmse_sd: float | None = None) -> dict:
    trk: dict = {"position_rmse_m": rmse}
    if rmse_sd is not None:
        trk["position_rmse_sd_m"] = rmse_sd
    return {"schema": schema, "state_source": "logged", "tracking": trk,
            "verdicts": {"overall": {"status": "pass"}}}


def test_regress_compares_an_older_baseline_by_the_figures_meaning():
    tol = parse_tolerances({"metrics": {"tracking.position_rmse_m": {
        "direction": "lower_is_better", "abs": 0.005, "rel": 0.05}}})
    old = Entry(K, "log1", "ok", None, _summ("quadlog.summary/2", 0.414))
    new = Entry(K, "log1", "ok", None, _summ("quadlog.summary/3", 0.123, 0.414))
    comp = compare({K: old}, {K: new}, tol)
    # 0.414 -> 0.123 would be an "improvement" of another figure; by meaning it is unchanged
    (chk,) = comp.checks
    assert chk.status == "pass"
    assert chk.baseline == 0.414 and chk.candidate == 0.414
    assert "by meaning" in chk.detail
    assert any("quadlog baseline update" in n for n in comp.notes)
    # an s_d figure that really grew is still a regression
    worse = Entry(K, "log1", "ok", None, _summ("quadlog.summary/3", 0.123, 0.6))
    assert not compare({K: old}, {K: worse}, tol).passed
    # same schema: no translation
    comp2 = compare({K: new}, {K: new}, tol)
    assert comp2.checks[0].baseline == 0.123 and not comp2.notes


def test_the_position_error_chart_uses_the_reachable_reference():
    from quadlog.report.model import Run
    from quadlog.report.panels_flight import _error_axis, panel_position_errors

    df = _hold()
    summ = {"tracking": {"position_reference": "cbf_feasible",
                         "position_s_ref_m": [0.0, 0.0, -0.7]}}
    run = Run("r", df, df["t_s"].to_numpy(), summ)
    z = _error_axis(2, "z")(run)
    assert np.allclose(z, 0.0)  # e_p_z would be a constant -0.3 m beside "settled"
    assert np.allclose(df["e_p_z"], -0.3)

    class _Ctx:
        runs = [run]
        summary = summ

    p = panel_position_errors(_Ctx())  # type: ignore[arg-type]
    assert "s_d'" in p.title and "unreachable" in p.caption
