"""A replay that stops early keeps its partial results, flags them, and exits 2.

Finding: a replay that stopped at step 225 of 1475 exited 0, and safety and observer_bound read
"pass" on 15 % of the flight. A verdict computed on less than ``[replay] partial_share`` (default
90 %) of the flight is "partial" ("n/a (partial: 15 % of the flight) ..."), never a pass; the
early stop exits 2 with its reason.
"""

from __future__ import annotations

import json

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log

from quadlog.cli.main import run
from quadlog.metrics.verdicts import apply_partial, overall_of


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=1.0)
    d = tmp_path_factory.mktemp("partial")
    cfgp = d / "cfg.toml"
    cfgp.write_text('[controller]\ns_d = [0.0, 0.0, -0.5]\n')
    return write_flight(d / "f.mcap", "mcap", log, cfg, images=False), cfgp


def _stop_after(monkeypatch, n_ok: int) -> None:
    from quadlog.controllers import stack

    orig = stack.ControllerStack.step
    calls = {"n": 0}

    def step(self, *a, **k):
        calls["n"] += 1
        if calls["n"] > n_ok:
            raise ValueError("predict: accel must be finite")
        return orig(self, *a, **k)

    monkeypatch.setattr(stack.ControllerStack, "step", step)


def test_early_stop_exits_2_and_flags_every_verdict(flight, tmp_path, monkeypatch, capsys):
    log, cfgp = flight
    _stop_after(monkeypatch, 30)
    out = tmp_path / "o"
    code = run(["replay", str(log), "-c", str(cfgp), "-s", "logged", "--out", str(out), "-q"])
    err = capsys.readouterr().err
    assert code == 2
    assert "stopped before the end of the log" in err and "accel must be finite" in err
    assert "15 %" in err
    d = json.loads((out / "summary.json").read_text())  # the partial results are kept
    assert d["n_steps"] == 30 and d["coverage"]["grid_steps"] == 201
    assert "accel must be finite" in d["coverage"]["stopped"]
    st = {k: v["status"] for k, v in d["verdicts"].items()}
    assert "pass" not in st.values(), st
    assert st["safety"] == "partial"
    assert d["verdicts"]["safety"]["detail"].startswith("n/a (partial: 15 % of the flight)")
    assert st["overall"] in ("partial", "fail")


def test_a_complete_replay_is_not_partial(flight, tmp_path, capsys):
    log, cfgp = flight
    out = tmp_path / "o"
    assert run(["replay", str(log), "-c", str(cfgp), "-s", "logged", "--out", str(out),
                "-q", "--no-report", "--no-overlay"]) == 0
    d = json.loads((out / "summary.json").read_text())
    assert d["coverage"]["share"] == 1.0 and d["coverage"]["stopped"] is None
    assert d["verdicts"]["safety"]["status"] == "pass"


def test_partial_share_is_a_replay_config_key(flight, tmp_path, monkeypatch):
    log, cfgp = flight
    cfgp2 = tmp_path / "c.toml"
    cfgp2.write_text(cfgp.read_text() + "[replay]\npartial_share = 0.1\n")
    _stop_after(monkeypatch, 30)
    out = tmp_path / "o"
    assert run(["replay", str(log), "-c", str(cfgp2), "-s", "logged", "--out", str(out),
                "-q", "--no-report", "--no-overlay"]) == 2  # still an early stop
    d = json.loads((out / "summary.json").read_text())
    assert d["verdicts"]["safety"]["status"] == "pass"  # 15 % >= 10 %


def test_apply_partial_rules():
    v = {"safety": {"status": "pass", "detail": "clearance 0.3 m"},
         "observer_bound": {"status": "fail", "detail": "3 steps above M_b"},
         "tracking_converged": {"status": "n/a", "detail": "none"}}
    out = apply_partial({**v, "overall": overall_of(v)}, 0.153, 0.9)
    assert out["safety"] == {"status": "partial",
                             "detail": "n/a (partial: 15 % of the flight) clearance 0.3 m"}
    assert out["observer_bound"]["status"] == "fail"  # what failed, failed
    assert out["overall"]["status"] == "fail"
    only_pass = apply_partial({"safety": v["safety"]}, 0.5, 0.9)
    assert only_pass["overall"]["status"] == "partial"
    assert apply_partial({"safety": v["safety"]}, 0.95, 0.9)["safety"]["status"] == "pass"
    assert overall_of({"a": {"status": "diverged", "detail": "diverged at t = 3.21 s"}}
                      )["status"] == "fail"


def test_batch_task_of_an_early_stop_is_partial(flight, tmp_path, monkeypatch):
    from quadlog.batch.executor import ReplayTask, run_replay_task
    from quadlog.batch.index import make_row
    from quadlog.config import load_config

    log, cfgp = flight
    _stop_after(monkeypatch, 30)
    out = tmp_path / "b"
    task = ReplayTask(task_id="f.mcap/base/logged", log_path=str(log),
                      config=load_config(cfgp), state_source="logged", out_dir=str(out))
    res = run_replay_task(task)
    assert res.status == "partial" and "accel must be finite" in res.reason
    assert res.summary["coverage"]["steps"] == 30
    row = make_row(log="f.mcap", variant="base", state_source="logged", status=res.status,
                   reason=res.reason, summary=res.summary, report=None, config_hash="x",
                   metrics=["n_steps"])
    assert row["overall"] != "pass" and row["n_steps"] == 30
