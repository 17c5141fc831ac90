"""Configs are overlays everywhere; the verdicts judge the user's [requirements], never the log's.

Findings: ``quadlog replay landing_flyable_cbf_on.mcap -c kp.toml`` with ``[controller] kp =
1.3`` alone turned the motor model off and set kv back from 0.4 to 5.0 (thrust RMSE 415 N), in
replay and batch (whatif's -c was already a delta); with the CBF off, a log whose /sim/config
said gamma 0.3 and observer bounds of 1000 changed no command but turned safety and
observer_bound from fail to pass; a log's ``[camera] info_file`` made the replay open any local
path (/dev/zero: a MemoryError after 6 GB).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio.writer import LogWriter
from quadlog.cli.main import run
from quadlog.config import Config, to_toml


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """1 s of landing_flyable (motor model on, kv 0.4), and 2 s of a CBF-off landing whose
    controller flew gamma 0.3 m and observer bounds of 1000, reaching |s_z| < 0.7 m."""
    from quadlog.sim import get_scenario, simulate_to_log

    d = tmp_path_factory.mktemp("overlays")
    lf = d / "flyable.mcap"
    simulate_to_log(get_scenario("landing_flyable").replace(duration_s=1.0), lf, fmt="mcap",
                    images="none", estimator="noisy_truth")
    g03 = d / "g03.mcap"
    sc = get_scenario("landing").replace(duration_s=2.0)
    sc = sc.with_overrides({"config": {"controller": {
        "cbf": False, "gamma": 0.3, "eta_dot_bound": 1000.0, "eta_err0_bound": 1000.0,
        "s_d": [0.0, 0.0, -0.3]}}})
    simulate_to_log(sc, g03, fmt="mcap", images="none", estimator="noisy_truth")
    kp = d / "kp.toml"
    kp.write_text("[controller]\nkp = 1.3\n")
    return lf, g03, kp


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_a_kp_only_config_keeps_the_flown_motor_model_and_kv(flights, tmp_path, capsys):
    lf, _g, kp = flights
    out = tmp_path / "r"
    capsys.readouterr()
    assert run(["replay", str(lf), "-c", str(kp), "-s", "logged", "-o", str(out),
                "--no-report", "--no-overlay"]) == 0
    printed = capsys.readouterr().out
    d = _summary(out)
    c = d["config"]
    assert c["controller"]["kp"] == 1.3 and c["controller"]["kv"] == 0.4
    assert c["vehicle"]["motor_limits"] is True and c["vehicle"]["motor_lag"] is True
    assert d["commands"]["thrust"]["rmse_N"] < 5.0  # the flown gains (defaults: ~400 N)
    src = d["config_sources"]
    assert d["config_base"] == "flown"
    assert src["controller.kp"] == str(kp) and src["controller.kv"] == "log"
    assert src["replay.thrust_tol_N"] == "defaults"
    assert len(src) == sum(len(v) for v in c.values())  # every key
    # one console line with the base and the changed key
    line = next(ln for ln in printed.splitlines() if ln.startswith("config: "))
    assert "flown" in line and "kp.toml: controller.kp" in line


def test_config_base_defaults_starts_from_the_defaults(flights, tmp_path):
    lf, _g, kp = flights
    out = tmp_path / "r"
    assert run(["replay", str(lf), "-c", str(kp), "-s", "logged", "-o", str(out), "-q",
                "--no-report", "--no-overlay", "--config-base", "defaults"]) == 0
    d = _summary(out)
    assert d["config_base"] == "defaults"
    assert d["config"]["controller"]["kv"] == 5.0
    assert d["config_sources"]["controller.kv"] == "defaults"
    assert run(["replay", str(lf), "--config-base", "nope", "-o", str(out), "-q"]) == 2


def test_batch_applies_its_config_on_each_logs_flown_config(flights, tmp_path):
    from quadlog.batch import adhoc_pipeline, plan_tasks

    lf, _g, kp = flights
    (task,) = plan_tasks(adhoc_pipeline([lf], config=kp, out_dir=tmp_path / "b",
                                        state_sources=["logged"]))
    assert task.config.controller.kp == 1.3 and task.config.controller.kv == 0.4
    assert task.config.vehicle.motor_limits is True
    (task,) = plan_tasks(adhoc_pipeline([lf], config=kp, out_dir=tmp_path / "b",
                                        state_sources=["logged"], config_base="defaults"))
    assert task.config.controller.kv == 5.0 and task.config_base == "defaults"


def test_whatif_needs_a_flown_config_or_config_base_defaults(tmp_path, capsys):
    p = tmp_path / "real.mcap"
    with LogWriter(p, fmt="mcap") as w:
        w.imu(10**9, np.eye(3), np.zeros(3), np.zeros(3))
    capsys.readouterr()
    assert run(["whatif", str(p), "--sweep", "controller.kp=2", "-q", "-o",
                str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert "no flown config" in err and "--config-base defaults" in err
    assert err.count("\n") == 1


def test_whatif_on_assumed_defaults_says_assumed(flights, tmp_path):
    from quadlog.whatif import whatif

    lf, _g, kp = flights
    r = whatif(lf, candidates=[kp], config_base="defaults", workers=1,
               out_dir=tmp_path / "w", report=False, overlay=False, traces=False)
    d = json.loads((tmp_path / "w" / "whatif.json").read_text())
    assert d["baseline_config"] == {"base": "defaults", "assumed": True}
    assert d["baseline"]["config_source"].startswith("assumed")
    assert any(w.startswith("assumed baseline") for w in d["warnings"])
    assert r.baseline.config.controller.kv == 5.0
    assert r.candidates[0].config.controller.kp == 1.3


def test_a_logs_gamma_and_observer_bounds_do_not_judge_its_flight(flights, tmp_path):
    _lf, g03, _kp = flights
    out = tmp_path / "r"
    assert run(["replay", str(g03), "-s", "logged", "-o", str(out), "-q", "--no-report",
                "--no-overlay"]) == 0
    d = _summary(out)
    assert d["config"]["controller"]["gamma"] == 0.3  # the flown controller, replayed
    assert d["verdicts"]["commands_match"]["status"] == "pass"
    req = d["requirements"]
    assert req["gamma_m"] == 0.7 and req["flown_gamma_m"] == 0.3
    saf = d["verdicts"]["safety"]
    assert saf["status"] == "fail" and d["safety"]["min_clearance_true_m"] < 0
    assert "0.7 m" in saf["detail"] and "0.3 m" in saf["detail"]
    # M_b (20) judged with the paper's E0 = 4, eta2 = 5, not the flight's 1000 and 1000
    obs = d["observer"]
    assert obs["assumed_constants"] == {"E0": 4.0, "eta2": 5.0}
    # (20) lies between eta2/alpha and E0: at most 4 m/s^2 (with 1000 and 1000: >= 333)
    assert obs["M_b_final"] <= 4.0 + 1e-9
    assert any("1000" in x for x in d["verdicts"]["observer_bound"]["details"])


def test_requirements_come_from_the_users_side(flights, tmp_path):
    _lf, g03, _kp = flights
    req = tmp_path / "req.toml"
    req.write_text("[requirements]\ngamma_m = 0.25\n")
    out = tmp_path / "r"
    assert run(["replay", str(g03), "-s", "logged", "-c", str(req), "-o", str(out), "-q",
                "--no-report", "--no-overlay"]) == 0
    d = _summary(out)
    assert d["requirements"]["gamma_m"] == 0.25
    assert d["verdicts"]["safety"]["status"] == "pass"
    assert d["config_sources"]["requirements.gamma_m"] == str(req)


def _log_with_config(path: Path, text: str) -> Path:
    with LogWriter(path, fmt="mcap") as w:
        w.generic("/sim/config", "std_msgs/msg/String", {"data": text}, stamp_ns=10**9)
        w.imu(10**9, np.eye(3), np.zeros(3), np.zeros(3))
    return path


def test_no_file_path_and_no_requirement_is_taken_from_a_log(tmp_path):
    from quadlog.bagio import open_log
    from quadlog.replay.configs import resolve_config

    body = to_toml(Config(), comments=False, skip=("requirements",))
    body = body.replace('info_file = ""', 'info_file = "/dev/zero"')
    body += "\n[requirements]\ngamma_m = 0.01\neta_dot_bound = 1e6\n"
    p = _log_with_config(tmp_path / "evil.mcap", body)
    with open_log(p) as lg:
        src: dict = {}
        cfg, _notes = resolve_config(lg, p, None, sources=src)
    assert src["base"] == "flown"
    assert cfg.camera.info_file == ""
    assert cfg.requirements.gamma_m == 0.7 and cfg.requirements.eta_dot_bound == 5.0
    assert "camera.info_file" in src["log_ignored"]
    assert "requirements.gamma_m" in src["log_ignored"]


def test_a_scenario_config_as_the_flown_base_drops_requirements_and_paths():
    from quadlog.config_overlay import LOG, as_flown, key_sources

    cfg = Config().with_overrides({"requirements": {"gamma_m": 0.2},
                                   "camera": {"info_file": "/dev/zero"},
                                   "controller": {"kp": 2.0}}, source="scen.toml")
    f = as_flown(cfg)
    assert f.requirements.gamma_m == 0.7 and f.camera.info_file == ""
    assert f.controller.kp == 2.0 and key_sources(f)["controller.kp"] == LOG
    assert f.origins == ()


def test_bounds_for_recovers_the_time_since_reset_of_the_flown_bound():
    """(20) with other constants at the same time since the observer's (re)start, from the
    flown bound alone: equal to M_b_paper / M_b_tight at that time, resets included."""
    from quadlog.controllers.observer import M_b_paper, M_b_tight
    from quadlog.metrics.observer import bounds_for

    alpha = 3.0
    t = np.linspace(0.0, 4.0, 401)
    since = np.where(t < 2.0, t, t - 2.0)  # a reset (time jump) at t = 2 s
    flown = np.array([M_b_paper(x, alpha, 1000.0, 1000.0) for x in since])
    mb, mbt = bounds_for(t, flown, alpha, (1000.0, 1000.0), (4.0, 5.0))
    want = np.array([M_b_paper(x, alpha, 5.0, 4.0) for x in since])
    want_t = np.array([M_b_tight(x, alpha, 5.0, 4.0) for x in since])
    np.testing.assert_allclose(mb, want, rtol=1e-6)
    np.testing.assert_allclose(mbt, want_t, rtol=1e-6)
    same, _ = bounds_for(t, flown, alpha, (1000.0, 1000.0), (1000.0, 1000.0))
    assert same is flown or np.array_equal(same, flown)
    assert math.isfinite(float(mb[-1]))
