"""The report as the replay writes it: the raw IMU's spectra and raw-sensor panel, the camera
frames at the key moments with the tags detected on them again, and progress shown for every
phase (reading, loop, frames, overlay, report) without changing any output."""

from __future__ import annotations

import json
import re

import pytest
from test_replay_files import write_flight
from test_replay_loop import closed_loop_log
from test_report_html import charted, parse_figures, spec_of

from quadlog.replay import replay


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=2.0, frames_hz=20.0)
    d = tmp_path_factory.mktemp("flight")
    return write_flight(d / "flight.mcap", "mcap", log, cfg), cfg


def test_replay_report_has_spectra_raw_imu_and_key_frames(flight, tmp_path) -> None:
    path, cfg = flight
    out = tmp_path / "rep"
    replay(path, config=cfg, state_source="detections", out_dir=out)
    html = (out / "report.html").read_text(encoding="utf-8")
    drawn = charted(html)
    assert drawn["plot-spectra"][0] == ["accel_x", "accel_y", "accel_z"]
    assert drawn["plot-raw-imu"][0] == ["gyro_x", "gyro_y", "gyro_z"]
    # the replay hands over the vehicle's quad-X mixer: motor thrusts from both wrenches
    assert [x for x in drawn["plot-motors"][0] if x.startswith("T1")] == [
        "T1 from the recomputed wrench", "T1 from the logged wrench"]
    sp = spec_of(html)
    spectra = [p for p in sp["panels"] if p["panel"] == "plot-spectra"][0]["charts"][0]
    assert spectra["log"] and spectra["sync"] == "f" and spectra["xlabel"] == "frequency [Hz]"
    frames = parse_figures(html)["plot-frames"]
    assert frames.count("<img ") == 2
    assert "Minimum clearance" in frames and "Worst vision error" in frames
    # the rendered tag is found again on the chosen frames: its corners are drawn
    assert len(re.findall(r"<polygon points=", frames)) == 2
    assert "1 detection drawn" in frames


def test_progress_for_every_phase_changes_no_output(flight, tmp_path, monkeypatch) -> None:
    import quadlog.replay.progress as P

    seen: list[str] = []

    class Recorder(P.Phases):
        def __init__(self, enabled: bool, label: str = "replay") -> None:
            super().__init__(False, label)
            self.enabled = enabled

        def start(self, name: str, total: int | None = None) -> None:
            if self.enabled and name not in seen:
                seen.append(name)

    monkeypatch.setattr(P, "Phases", Recorder)
    import quadlog.replay.api as api

    monkeypatch.setattr(api, "Phases", Recorder)
    path, cfg = flight
    replay(path, config=cfg, state_source="logged", out_dir=tmp_path / "a", progress=True)
    assert seen[:2] == ["reading the log", "control loop (logged)"]
    assert {"camera frames at key moments", "writing replay.mcap",
            "writing report.html"} <= set(seen)
    seen.clear()
    replay(path, config=cfg, state_source="logged", out_dir=tmp_path / "b", progress=False)
    assert seen == []

    def strip(s: str) -> str:
        return re.sub(r'"created_utc": "[^"]*"', "", s)

    def summary(d: str) -> dict:
        # report.html shows the creation time, so its hash in the file list differs run to run
        doc = json.loads((tmp_path / d / "summary.json").read_text())
        doc.pop("created_utc")
        doc["outputs"]["files"].pop("report.html")
        return doc

    assert summary("a") == summary("b")
    assert (tmp_path / "a" / "report.html").stat().st_size > 0
    assert (tmp_path / "a" / "replay.mcap").read_bytes() == \
        (tmp_path / "b" / "replay.mcap").read_bytes()
