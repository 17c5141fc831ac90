"""Short verdicts: one sentence of detail (about 200 characters at most) with units, the rest in
``details``; a pass that rests on assumed constants is "pass-assumed" (a pass, flagged), never
"PASS ... exceeded"; clearance written as "0.089 m above gamma (0.7 m)".

Findings: observer_bound said PASS, then "with the measured ones the bound is exceeded";
"minimum clearance 0.089 m (gamma 0.7 m)" read as if 0.089 < 0.7; "CBF active 0.998" had no
unit; verdict texts ran to 600 characters.
"""

from __future__ import annotations

import json

import pytest

from quadlog.cli.main import run
from quadlog.metrics.verdicts import (
    PASS_ASSUMED,
    observer_verdict,
    overall_of,
    plausibility_verdict,
    safety_verdict,
)

LIMIT = 200


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """2 s of a CBF-on landing (s_d below gamma), replayed logged."""
    from quadlog.sim import get_scenario, simulate_to_log

    d = tmp_path_factory.mktemp("short")
    p = d / "landing.mcap"
    simulate_to_log(get_scenario("landing").replace(duration_s=2.0), p, fmt="mcap",
                    images="none", estimator="noisy_truth")
    return p


def test_every_verdict_of_a_replay_is_one_short_sentence(sim, tmp_path, capsys):
    out = tmp_path / "r"
    capsys.readouterr()
    assert run(["replay", str(sim), "-s", "logged", "-o", str(out), "--no-overlay"]) == 0
    printed = capsys.readouterr().out
    d = json.loads((out / "summary.json").read_text())
    for name, v in d["verdicts"].items():
        assert len(v["detail"]) <= LIMIT, (name, len(v["detail"]), v["detail"])
        assert all(isinstance(x, str) for x in v.get("details", []))
    assert any(v.get("details") for v in d["verdicts"].values())
    assert " % of the steps" in printed  # CBF active as a share, with its unit
    html = (out / "report.html").read_text()
    assert "<details><summary>more</summary>" in html  # the rest behind the expander


def test_clearance_reads_above_or_below_gamma():
    v = safety_verdict({"min_clearance_true_m": 0.089, "true_source": "mocap"}, 0.7)
    assert v["status"] == "pass" and "0.089 m above gamma (0.7 m)" in v["detail"]
    v = safety_verdict({"min_clearance_true_m": -0.015, "true_source": "mocap"}, 0.7, 0.3)
    assert v["status"] == "fail" and "0.015 m below gamma (0.7 m)" in v["detail"]
    assert "the flight's controller used 0.3 m" in v["detail"]


def _obs(measured_ratio: float, E0: float = 0.15) -> dict:
    return {"eta_f_source": "truth", "bound_violations": 0, "max_error_over_bound": 0.5,
            "assumed_constants": {"E0": 4.0, "eta2": 5.0},
            "measured_constants": {"E0": E0, "eta2": 0.14, "source": "truth",
                                   "max_error_over_bound": measured_ratio,
                                   "max_error_over_tight_bound": measured_ratio}}


def test_a_pass_on_assumed_constants_is_pass_assumed_and_counts_as_a_pass_with_a_flag():
    v = observer_verdict(_obs(16.9))
    assert v["status"] == PASS_ASSUMED
    assert "exceeded" not in v["detail"] and "PASS" not in v["detail"]
    assert "assumed" in v["detail"] and len(v["detail"]) <= LIMIT
    assert observer_verdict(_obs(0.4))["status"] == "pass"
    over = observer_verdict(_obs(0.4, E0=9.0))  # the measured E0 exceeds the assumed 4
    assert over["status"] == PASS_ASSUMED and "E0" in over["detail"]
    ov = overall_of({"observer_bound": v, "safety": {"status": "pass", "detail": ""}})
    assert ov["status"] == "pass" and ov["flags"] == ["observer_bound: pass-assumed"]
    assert overall_of({"observer_bound": v, "safety": {"status": "fail", "detail": ""}}
                      )["status"] == "fail"


def test_an_expected_pass_is_met_by_pass_assumed():
    from quadlog.batch.index import outcome

    row = {"status": "ok", "observer_bound": PASS_ASSUMED}
    assert outcome(row, {"observer_bound": "pass"}) == "as expected"
    assert outcome(row, {"observer_bound": "fail"}).startswith("unexpected")


def test_plausibility_is_short_with_the_figures_in_details():
    feas = {"plausible": False, "of": "the log's commands", "max_abs_thrust_N": 15.2,
            "max_abs_torque_Nm": [734.0, 402.0, 304.0], "outside_share": 0.942,
            "far_outside_share": 0.712, "t_max_N": 8.0,
            "hover_authority_Nm": {"x": 2.6, "xy_diagonal": 1.8}}
    v = plausibility_verdict(feas)
    assert v["status"] == "fail" and len(v["detail"]) <= LIMIT
    assert "94.2 %" in v["detail"] and any("734" in x for x in v["details"])
