"""A divergence in plain sight.

Finding: summary.divergence said the replayed controller diverged at t = 0.02 s, but the
verdict table read "different controller" and the key figures showed "thrust RMSE 3.1e+04 N",
a -5e5 N spike and a correction of 3e5 m/s^2 as ordinary numbers: "other controller"
pre-empted "diverged". Now commands_match is "diverged" (with the reason when another
controller flew), the replayed controller's figures are taken up to the divergence and say so,
and values no vehicle can produce are flagged where they are shown."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadlog.cli.main import run
from quadlog.metrics.verdicts import DIFFERENT_CONTROLLER, commands_verdict, overall_of

DIV = {"diverged": True, "t_s": 0.02, "state": "V_T_Nm", "peak": {"V_T_Nm": 5e5},
       "bounds": {"V_T_Nm": 28.3}, "window_s": 0.1}
CMD = {"present": True, "n_compared": 2, "up_to_s": 0.02,
       "thrust": {"rmse_N": 3.1e4, "rms_N": 15.0},
       "torque": {"rmse_Nm": [7.7e3, 416.0, 1.2e3], "rms_norm_Nm": 1.0, "norm_rmse_Nm": 8e3},
       "replayed_plausible": False, "replayed_max_abs_thrust_N": 5e5,
       "replayed_far_outside_share": 1.0, "t_max_N": 8.0}


def test_another_controllers_diverged_replay_is_diverged() -> None:
    v = commands_verdict(CMD, 0.05, 0.01, "mocap", "PX4's controller (vehicle_thrust_setpoint)",
                         rel_tol=1e-6, divergence=DIV)
    assert v["status"] == "diverged" and v["reason"] == DIFFERENT_CONTROLLER
    assert v["detail"].startswith("replay diverged at t = 0.02 s; commands not comparable")
    # the figures say they stop at the divergence, and the absurd thrust is flagged in place
    assert "thrust RMSE 3.1e+04 N [implausible: the replayed commands reach |f| 5e+05 N" \
        in v["detail"]
    assert "(up to the divergence at t = 0.02 s)" in v["detail"]
    # a different controller's log does not fail because the paper's stack diverged on it
    assert overall_of({"commands_match": v,
                       "safety": {"status": "pass", "detail": ""}})["status"] == "pass"
    # the same controller's diverged replay is diverged (and fails), labelled the same way
    w = commands_verdict(CMD, 0.05, 0.01, "mocap", None, rel_tol=1e-6, divergence=DIV)
    assert w["status"] == "diverged" and "[implausible" in w["detail"]
    assert "(up to the divergence at t = 0.02 s)" in w["detail"]
    assert overall_of({"commands_match": w})["status"] == "fail"
    # diverged before the first step judged: said, not "no commands"
    empty = dict(CMD, n_compared=0, thrust={"rmse_N": None}, torque={"rmse_Nm": [None] * 3})
    e = commands_verdict(empty, 0.05, 0.01, "mocap", "PX4's controller", divergence=DIV)
    assert e["status"] == "diverged" and "before the first step judged" in e["detail"]


def test_divergence_cuts_the_figures_end_to_end(tmp_path: Path) -> None:
    import warnings

    from test_replay_files import write_flight
    from test_replay_loop import closed_loop_log

    from quadlog.replay import replay

    log, cfg = closed_loop_log(duration_s=1.0)
    p = write_flight(tmp_path / "f.mcap", "mcap", log, cfg, images=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # open loop on mocap inputs, Table I's gains: V_T (36) leaves its bound at 0.3 s
        r = replay(p, config=cfg, state_source="mocap")
    d = r.summary.to_dict()
    div = d["divergence"]
    assert div["diverged"] and 0.2 < div["t_s"] < 0.5
    c = d["commands"]
    assert c["up_to_s"] == div["t_s"]
    assert c["n_compared"] == int((r.traces["t_s"] < div["t_s"]).sum())
    assert c["n_compared"] < len(r.traces)  # the steps after it are not in the figures
    assert d["safety"]["cbf_up_to_s"] == div["t_s"]
    v = d["verdicts"]["commands_match"]
    assert v["status"] == "diverged" and "(up to the divergence at t = " in v["detail"]


@pytest.fixture(scope="module")
def px4_events(shared_dir: Path) -> Path:
    p = shared_dir / "data" / "real-logs" / "sample_px4_events.ulg"
    if not p.is_file():
        pytest.skip(f"{p} not present")
    return p


def test_real_px4_log_divergence_is_named(px4_events: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    pad = tmp_path / "pad.toml"
    pad.write_text("[replay]\ntarget_position = [0.0, 0.0, 0.0]\n")
    out = tmp_path / "o"
    assert run(["replay", str(px4_events), "-c", str(pad), "-o", str(out), "--no-report",
                "--no-overlay", "--whole-log"]) == 0
    text = capsys.readouterr().out
    d = json.loads((out / "summary.json").read_text())
    v = d["verdicts"]["commands_match"]
    assert d["divergence"]["diverged"]
    assert v["status"] == "diverged" and v["reason"] == DIFFERENT_CONTROLLER
    assert v["detail"].startswith("replay diverged at t = ")
    assert "[implausible: the replayed commands reach" in v["detail"]
    assert d["commands"]["up_to_s"] == d["divergence"]["t_s"]
    # the table shows it as diverged, the key figures say where they stop
    assert "│ diverged" in text and "up to the divergence at t =" in text
    assert "commands_match" not in d["verdicts"]["overall"]["detail"]
