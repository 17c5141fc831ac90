"""Another controller flew: tracking is judged against the log's own setpoints.

Finding: a PX4 flight's tracking failed against the paper's target point although the log holds
PX4's own setpoints (trajectory_setpoint, vehicle_local_position_setpoint); now tracking is
judged against them (mavros setpoint topics too), else n/a with the reason, and each verdict
says which reference it used."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _ulog_writer import hover_ulog, status_topics

from quadlog.cli.main import run


def _pad(tmp_path: Path) -> Path:
    toml = tmp_path / "pad.toml"
    toml.write_text("[replay]\ntarget_position = [0.0, 0.0, 0.0]\n")
    return toml


def _replay(args: list[str], out: Path) -> dict:
    assert run(["replay", *args, "-q", "-o", str(out), "--no-report", "--no-overlay"]) == 0
    return json.loads((out / "summary.json").read_text())


def test_px4_setpoints_are_the_reference(tmp_path: Path) -> None:
    """A synthetic PX4 hover 1 m up whose trajectory_setpoint asks for 1.05 m: the tracking
    error is 5 cm against it (the paper's s_d would say otherwise)."""
    n = 20
    t = (1_000_000 + np.arange(n) * 100_000).astype(np.uint64)
    sp = {"trajectory_setpoint": (
        [("uint64_t", "timestamp"), ("float[3]", "position")],
        {"timestamp": t, "position": np.tile([0.0, 0.0, -1.05], (n, 1))})}
    ulg = hover_ulog(tmp_path / "h.ulg", extra={**sp, **status_topics(2.0, True, False)})
    d = _replay([str(ulg), "-c", str(_pad(tmp_path)), "-s", "mocap"], tmp_path / "o")
    s = d["tracking"]["setpoints"]
    assert s["topic"] == "trajectory_setpoint"
    assert s["rmse_m"] == pytest.approx(0.05, abs=1e-6)
    v = d["verdicts"]["tracking_converged"]
    assert v["status"] == "pass"
    assert v["detail"].startswith("against the log's own setpoints (trajectory_setpoint)")
    assert "target: the fixed pad [replay] target_position" in d["verdicts"]["safety"]["detail"]


def test_no_setpoints_is_na_with_the_reason(tmp_path: Path) -> None:
    ulg = hover_ulog(tmp_path / "h.ulg")
    d = _replay([str(ulg), "-c", str(_pad(tmp_path)), "-s", "mocap"], tmp_path / "o")
    v = d["verdicts"]["tracking_converged"]
    assert v["status"] == "n/a"
    assert "the log's own position setpoints, and there are none to use (no position " \
           "setpoint topic" in v["detail"]


def test_mavros_setpoints_in_the_hardware_like_flight(field_flight: dict, tmp_path: Path
                                                      ) -> None:
    """The mavros layout: /mavros/setpoint_position/local (ENU) against the vrpn pose; judged
    over the paper's controller's phase (--from offboard --to auto_land)."""
    d = _replay([str(field_flight["bag"]), "-c", str(field_flight["config"]), "-s", "mocap",
                 "--from", "offboard", "--to", "auto_land"], tmp_path / "o")
    res = field_flight["result"]
    w = d["window"]
    assert w["start_s"] == pytest.approx(res.modes[2][1], abs=0.01)
    assert w["end_s"] == pytest.approx(res.modes[3][1], abs=0.01)
    s = d["tracking"]["setpoints"]
    assert s["topic"] == "/mavros/setpoint_position/local"
    # converted to NED: the setpoint sits gamma = 0.7 m above the pad; the vehicle starts the
    # phase 1 m up, 0.3 m aside (an error of 0.42 m) and converges; a flipped z would put the
    # setpoint 0.7 m below the ground, 1.5 m or more from the vehicle
    assert s["rmse_m"] < 0.45 and s["max_m"] < 0.6
    assert d["verdicts"]["tracking_converged"]["detail"].startswith(
        "against the log's own setpoints (/mavros/setpoint_position/local)")
    # over the OFFBOARD phase the commands cover the window: no partial
    assert d["coverage"]["partial"] is None
    assert "pass" in {v["status"] for v in d["verdicts"].values()}


@pytest.fixture(scope="module")
def px4_events(shared_dir: Path) -> Path:
    p = shared_dir / "data" / "real-logs" / "sample_px4_events.ulg"
    if not p.is_file():
        pytest.skip(f"{p} not present")
    return p


def test_real_px4_flight_is_judged_on_its_setpoints(px4_events: Path, tmp_path: Path) -> None:
    d = _replay([str(px4_events), "-c", str(_pad(tmp_path))], tmp_path / "o")
    s = d["tracking"]["setpoints"]
    assert s["topic"] == "trajectory_setpoint" and s["n"] > 80  # 10 Hz over 8.5 s
    assert 0.05 < s["rmse_m"] < 0.3  # PX4 follows its own trajectory to a decimetre or so
    v = d["verdicts"]["tracking_converged"]
    assert v["detail"].startswith("against the log's own setpoints (trajectory_setpoint)")
    assert any("the paper's s_d is not its reference" in x for x in v["details"])
