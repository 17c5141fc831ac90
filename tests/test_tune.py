"""`quadlog tune` end to end on six simulated flyable landings (fixed seeds, different fan
winds): tuned on four, checked on the two it did not see, and on a seventh flown by the
simulator itself; its files; resume and reproducibility; exclusion; bad input before any
flight flies; the constraints from the figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from quadlog.cli.main import run
from quadlog.config import Config, read_toml

DURATION_S = 4.0
SEEDS = (11, 12, 13, 14, 15, 16)
#: the fan's wind at its reference distance [m/s]: a different disturbance on each flight
WINDS = (0.25, 0.40, 0.31, 0.36, 0.28, 0.34)
SPACE = ('[space]\n"controller.kp" = { low = 0.4, high = 1.6 }\n'
         '"controller.kv" = { low = 0.2, high = 1.0 }\n'
         '"controller.alpha" = { low = 1.0, high = 20.0, log = true }\n')
TRIALS = 12


def _scenario(wind: float):
    from quadlog.sim.scenario import get_scenario

    return get_scenario("landing_flyable").with_overrides(
        {"disturbance": {"fan": {"speed_ref": wind}}})


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def _simulate(args: tuple[Path, int, float]) -> Path:
    from quadlog.sim.runner import simulate_to_log

    p, seed, wind = args
    simulate_to_log(_scenario(wind), p, fmt="mcap", images="none", seed=seed,
                    duration_s=DURATION_S, estimator="noisy_truth")
    return p


@pytest.fixture(scope="module")
def landings(tmp_path_factory) -> list[Path]:
    from concurrent.futures import ProcessPoolExecutor

    d = tmp_path_factory.mktemp("tune_logs")
    jobs = [(d / f"land{seed}.mcap", seed, wind) for seed, wind in zip(SEEDS, WINDS,
                                                                        strict=True)]
    with ProcessPoolExecutor(2) as ex:
        out = list(ex.map(_simulate, jobs))
    (d / "space.toml").write_text(SPACE)
    return out


@pytest.fixture(scope="module")
def tuned(landings, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tune_out") / "t"
    code = run(["tune", *map(str, landings), "--space", str(landings[0].parent / "space.toml"),
                "-o", str(out), "--trials", str(TRIALS), "--seed", "3", "--holdout", "2",
                "-w", "2", "-q"])
    assert code == 0
    return out


def test_generalises_to_the_held_out_landings(tuned):
    d = json.loads((tuned / "tune.json").read_text())
    assert d["schema"] == "quadlog.tune/1"
    roles = {f["name"]: f["role"] for f in d["flights"]}
    assert [n for n, r in roles.items() if r == "holdout"] == ["land15", "land16"]
    assert all(f["used"] for f in d["flights"]), [f["excluded"] for f in d["flights"]]
    best = d["best"]
    assert best is not None and best["feasible"]
    assert all(not v for v in best["violations"].values())
    assert best["objective"] < d["baseline"]["objective"]
    h = d["holdout"]
    assert set(h["per_flight"]) == {"land15", "land16"}
    assert h["constraints_broken"] == 0, h["per_flight"]
    for p in h["per_flight"].values():
        assert p["figures"]["min_clearance_req_m"] >= 0.0
    assert h["improvement"] >= 0.05, h


def _sim_figures(cfg_overrides: dict, seed: int, wind: float) -> dict:
    """A flight the search never saw, flown by the simulator (not a re-flight), reduced to
    the same figures as a trial's."""
    from quadlog.sim.runner import simulate
    from quadlog.tune.constraints import flight_figures, requirements_gamma

    sc = _scenario(wind)
    if cfg_overrides:
        sc = sc.with_overrides({"config": cfg_overrides})
    r = simulate(sc, seed=seed, duration_s=DURATION_S, estimator="noisy_truth")
    cfg = sc.config
    tr = pd.DataFrame({"t_s": r.t_s, **{f"s_true_{a}": r.s_true[:, i] for i, a in
                                        enumerate("xyz")},
                       **{f"s_{a}": r.s[:, i] for i, a in enumerate("xyz")},
                       **{f"e_p_{a}": (r.s - cfg.controller.s_d_array)[:, i]
                          for i, a in enumerate("xyz")},
                       **{f"e_R_{a}": r.e_R[:, i] for i, a in enumerate("xyz")},
                       "f_applied": r.f_applied, "saturated": r.saturated,
                       **{f"tau_applied_{a}": r.tau_applied[:, i] for i, a in enumerate("xyz")}})
    return flight_figures(tr, cfg, requirements_gamma(cfg), "ok")


def test_the_tuned_config_flown_by_the_simulator_on_an_unseen_flight(tuned):
    from quadlog.tune.constraints import Constraints
    from quadlog.tune.objective import parse_objective

    best = read_toml(tuned / "best.toml")
    base = _sim_figures({}, 17, 0.33)
    new = _sim_figures(best, 17, 0.33)
    assert Constraints().violations(new) == [], new
    assert new["min_clearance_req_m"] >= 0.0
    o = parse_objective(None)
    norm, _ = o.normalisers(base)
    assert o.flight_score(new, norm) < o.baseline_value


def test_files(tuned, landings):
    from quadlog.batch.pipeline import load_pipeline

    d = json.loads((tuned / "tune.json").read_text())
    for k in ("space", "objective", "constraints", "search", "flights", "assumptions",
              "trials", "feasible", "pareto_front", "best", "holdout", "outputs"):
        assert k in d
    assert len(d["trials"]) == TRIALS and d["assumptions"]
    t0 = d["trials"][0]
    assert set(t0["values"]) == {"controller.kp", "controller.kv", "controller.alpha"}
    assert t0["overrides"] == {"controller": {k.split(".")[1]: v
                                              for k, v in t0["values"].items()}}
    assert set(t0["flights"]) == {"land11", "land12", "land13", "land14"}
    assert "min_clearance_req_m" in t0["flights"]["land11"]
    assert d["feasible"] == [t["number"] for t in d["trials"] if t["feasible"]]
    front = d["pareto_front"]
    assert front and d["best"]["number"] == front[0]["trial"]  # the front starts at the best
    for a, b in zip(front, front[1:], strict=False):
        assert a["objective"] <= b["objective"] and a["clearance_m"] < b["clearance_m"]
    for f in d["flights"]:
        assert f["fidelity"]["position_rmse_m"] < 0.05
    # best.toml: an overlay of the searched keys, applied on the flown config as whatif -c
    best = read_toml(tuned / "best.toml")
    assert set(best["controller"]) == {"kp", "kv", "alpha"}
    assert best["controller"]["kp"] == pytest.approx(d["best"]["values"]["controller.kp"])
    Config().with_overrides(best)
    pipe = load_pipeline(tuned / "regress.toml")
    (v,) = pipe.variants
    assert v.mode == "whatif" and v.overrides == best
    assert (tuned / "regress_tolerances.toml").is_file()
    html = (tuned / "report.html").read_text()
    assert "Pareto front" in html and "<svg" in html and "Held-out" in html
    assert "land15" in html and "fidelity" in html.lower()
    assert set(d["outputs"]["files"]) >= {"tune.json", "best.toml", "regress.toml",
                                          "report.html"}


def test_resumed_and_reproducible_whatever_the_workers(tuned, landings, capsys):
    """The same inputs ask for the same trials in the same order (batches of a fixed size,
    seeded): a rerun in the same folder with one worker and half the budget flies none of
    them again."""
    first = json.loads((tuned / "tune.json").read_text())
    code = run(["tune", *map(str, landings), "--space", str(landings[0].parent / "space.toml"),
                "-o", str(tuned), "--trials", "8", "--seed", "3", "--holdout", "2", "-w", "1",
                "--no-report", "-j"])
    assert code == 0
    again = json.loads(capsys.readouterr().out)
    assert [t["values"] for t in again["trials"]] == [t["values"] for t in
                                                      first["trials"][:8]]
    assert all(t["resumed"] for t in again["trials"])
    assert again["search"]["resumed_from"] >= TRIALS * 4
    # the trials file is the store; tune.json is rewritten for this run
    assert json.loads((tuned / "tune.json").read_text())["search"]["trials"] == 8


def test_a_departing_flight_is_excluded_with_the_reason(landings, tmp_path, capsys):
    """A baseline config that is not what flew (the defaults: Table I's gains, no motor
    model) re-flies another flight: its fidelity departs, the flight is excluded, and with
    no flight left the command exits 2 and says why (tune.json kept)."""
    code = run(["tune", str(landings[0]), "--space", str(landings[0].parent / "space.toml"),
                "--baseline-config", str(_write(tmp_path / "flown.toml", "")), "-o",
                str(tmp_path / "o"), "--trials", "2", "-w", "1", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "no flight left to search on" in err
    assert len(err.strip().splitlines()) == 1
    d = json.loads((tmp_path / "o" / "tune.json").read_text())
    (f,) = d["flights"]
    assert not f["used"] and ("departs" in f["excluded"] or "RMSE" in f["excluded"]
                              or "diverged" in f["excluded"])
    assert d["trials"] == [] and d["best"] is None


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


@pytest.mark.parametrize("args, words", [
    (["--space", "{d}/bad_space.toml"], "unknown key"),
    (["--space", "{d}/empty_space.toml"], "empty or reversed"),
    (["--space", "{d}/space.toml", "--estimator", "vision"], "estimator 'vision'"),
    (["--space", "{d}/space.toml", "--objective", "speed=1"], "unknown figure"),
])
def test_bad_input_exits_2_in_one_line_before_any_flight(landings, tmp_path, capsys, args,
                                                         words):
    d = landings[0].parent
    _write(d / "bad_space.toml", '[space]\n"controller.kpp" = { low = 0.4, high = 1.6 }\n')
    _write(d / "empty_space.toml", '[space]\n"controller.kp" = { low = 1.6, high = 1.6 }\n')
    out = tmp_path / "o"
    code = run(["tune", str(landings[0]), *[a.format(d=d) for a in args], "-o", str(out),
                "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and words in err and len(err.splitlines()) == 1, err
    assert not out.exists()  # nothing flown, nothing written


def test_a_file_that_is_not_a_log_exits_2(landings, tmp_path, capsys):
    bad = _write(tmp_path / "notalog.mcap", "hello")
    code = run(["tune", str(bad), "--space", str(landings[0].parent / "space.toml"), "-o",
                str(tmp_path / "o"), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "notalog.mcap" in err and len(err.splitlines()) == 1


# ---------------------------------------------------------------------------------------------
# constraints and fidelity, from the figures


def _traces(s_z: np.ndarray, saturated: np.ndarray | None = None) -> pd.DataFrame:
    n = len(s_z)
    t = np.arange(n) * 0.01
    return pd.DataFrame({"t_s": t, "s_true_x": 0.0, "s_true_y": 0.0, "s_true_z": s_z,
                         "s_x": 0.0, "s_y": 0.0, "s_z": s_z, "e_p_x": 0.0, "e_p_y": 0.0,
                         "e_p_z": s_z + 1.0, "f_applied": 15.0,
                         "saturated": np.zeros(n, bool) if saturated is None else saturated})


def test_clearance_is_judged_against_the_requirements_gamma_not_the_candidates():
    from quadlog.tune.constraints import Constraints, flight_figures, requirements_gamma

    assert requirements_gamma(Config()) == pytest.approx(0.7)
    assert requirements_gamma(Config().with_overrides(
        {"requirements": {"gamma_m": 0.5}})) == pytest.approx(0.5)
    # a candidate whose controller keeps only 0.3 m is still judged at the required 0.7 m
    cfg = Config().with_overrides({"controller": {"gamma": 0.3}})
    assert requirements_gamma(cfg) == pytest.approx(0.7)
    s_z = -np.linspace(1.0, 0.6, 200)  # comes down to 0.6 m above the target
    fig = flight_figures(_traces(s_z), cfg, requirements_gamma(cfg), "ok")
    assert fig["min_clearance_req_m"] == pytest.approx(-0.1)  # not +0.3 against its own 0.3
    assert fig["safety.min_clearance_true_m"] == pytest.approx(-0.1)  # whatif's, the same
    v = Constraints().violations(fig)
    assert any("clearance" in x for x in v)
    assert not any("clearance" in x for x in Constraints(margin_m=-0.2).violations(fig))


def test_attainable_share_divergence_and_settling():
    from quadlog.tune.constraints import Constraints, flight_figures

    c = Constraints()
    s_z = -np.ones(300)
    sat = np.zeros(300, bool)
    sat[:3] = True  # 1 %: inside on 99 % of the steps, allowed
    fig = flight_figures(_traces(s_z, sat), Config(), 0.7, "ok")
    assert fig["inside_fraction"] == pytest.approx(0.99)
    assert c.violations(fig) == []
    sat[:4] = True
    fig = flight_figures(_traces(s_z, sat), Config(), 0.7, "ok")
    assert any("attainable" in x for x in c.violations(fig))
    fig = flight_figures(_traces(-np.linspace(2.0, 1.5, 300)), Config(), 0.7, "ok")
    assert fig["settling_time_s"] is None
    assert any("settle" in x for x in c.violations(fig))
    fig = flight_figures(_traces(s_z), Config(), 0.7, "diverged", 2.0)
    assert any("diverged" in x for x in c.violations(fig))
    assert c.violations({"status": "failed", "detail": "boom"}) == [
        "the re-flight could not run: boom"]


def test_a_foreign_flight_is_used_only_when_allowed():
    from quadlog.tune.flights import Flight, judge_fidelity

    def flight():
        return Flight("px4", "px4.ulg", Config(), None, True, "", "PX4's controller",
                      [], {}, None, None, 10.0)

    f = flight()
    judge_fidelity(f, None, allow_foreign=False)
    assert not f.used and "--allow-foreign" in f.excluded
    f = flight()
    judge_fidelity(f, None, allow_foreign=True)
    assert f.used and f.fidelity["position_rmse_m"] is None
    assert any("reconstruction alone" in n for n in f.notes)
    assert math.isnan(float("nan"))


def test_values_the_config_rejects_are_infeasible_trials_with_the_reason(landings, tmp_path):
    """apf = true on a CBF flight: the config refuses both safety layers at once; the trial is
    infeasible, says why, and the search goes on."""
    from quadlog.tune import tune

    sp = _write(tmp_path / "s.toml", '[space]\n"controller.apf" = { choices = [true, false] }\n'
                                     '"controller.kp" = { low = 0.6, high = 0.9 }\n')
    r = tune([landings[0]], sp, trials=4, seed=1, workers=1, report=False)
    rejected = [t for t in r.trials if t.status == "rejected"]
    assert rejected and all(not t.feasible for t in rejected)
    assert all("cbf and apf" in (t.reason or "") for t in rejected)
    assert all(t.values["controller.apf"] for t in rejected)
    assert any(t.status == "flown" for t in r.trials)


def test_regress_toml_gates_the_best_against_each_flights_baseline(tuned, capsys):
    """The gate tune writes is a working pipeline: ``quadlog batch regress.toml`` re-flies each
    log with best.toml beside its baseline re-flight, and ``quadlog regress regress.toml``
    compares them on regress_tolerances.toml. tune's constraints (clearance above gamma with
    its margin, at most 1 % of the steps saturated, on every tuned flight) are what the safety
    and saturation rows check, so those rows pass on the tuned logs; the exit code says
    whether any row regressed, and with -j stdout is the JSON alone."""
    d = json.loads((tuned / "tune.json").read_text())
    gated = {f["name"] for f in d["flights"] if f["used"]}
    tuned_on = {f["name"] for f in d["flights"] if f["used"] and f["role"] == "search"}
    assert run(["batch", str(tuned / "regress.toml"), "-w", "2", "-q"]) == 0
    capsys.readouterr()
    code = run(["regress", str(tuned / "regress.toml"), "-j", "--all", "-q"])
    res = json.loads(capsys.readouterr().out)
    checks = res["checks"]
    logs = {Path(c["key"][0]).stem for c in checks}
    assert logs == gated and tuned_on, (gated, logs)
    for name in tuned_on:
        mine = {c["metric"]: c for c in checks if Path(c["key"][0]).stem == name}
        for metric in ("safety.time_below_gamma_true_s", "effort.saturated_fraction",
                       "verdicts.safety"):
            assert mine[metric]["status"] == "pass", mine[metric]
        assert {"tracking.steady_position_rmse_m", "tracking.settling_time_s"} <= set(mine)
    failed = [c for c in checks if c["status"] == "fail"]
    assert res["passed"] == (not failed) and code == (1 if failed else 0)
