"""A file the writer fails on for another reason than the disk (a fault in the writer, not a
full disk) is named in summary.json and the folder is partial, never complete. Finding: such a
replay.mcap left only a warning and summary.json said outputs.complete true."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "landing_flyable_cbf_on.mcap"


def test_a_faulty_overlay_writer_leaves_a_partial_folder(tmp_path, monkeypatch):
    from quadlog.bagio import overlay
    from quadlog.replay import replay
    from quadlog.replay.outputs import check_run_dir

    def broken(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        raise TypeError("a fault in the writer")

    monkeypatch.setattr(overlay.OverlayWriter, "add", broken)
    out = tmp_path / "run"
    replay(SAMPLE, state_source="logged", out_dir=out, report=False)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["outputs"]["complete"] is False
    assert doc["outputs"]["not_written"] == ["replay.mcap"]
    assert not (out / "replay.mcap").exists()
    assert any("replay.mcap not written: TypeError" in w for w in doc["warnings"])
    state, why = check_run_dir(out)
    assert state == "partial" and "replay.mcap" in why[0]


def test_every_file_written_is_complete(tmp_path):
    from quadlog.replay import replay
    from quadlog.replay.outputs import check_run_dir

    out = tmp_path / "run"
    replay(SAMPLE, state_source="logged", out_dir=out, report=False)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["outputs"]["complete"] is True and "not_written" not in doc["outputs"]
    assert check_run_dir(out) == ("complete", [])


if not SAMPLE.is_file():  # pragma: no cover - the sample is in the repository
    pytest.skip("no bundled sample", allow_module_level=True)


def test_a_faulty_whatif_overlay_leaves_a_partial_folder(tmp_path, monkeypatch):
    from quadlog.whatif import outputs
    from quadlog.whatif.api import whatif

    def broken(path, res, frames="enu_flu"):  # noqa: ANN001, ANN202
        raise TypeError("a fault in the writer")

    monkeypatch.setattr(outputs, "write_overlay", broken)
    out = tmp_path / "wi"
    cand = tmp_path / "kp.toml"
    cand.write_text("[controller]\nkp = 1.2\n")
    whatif(SAMPLE, [cand], out_dir=out, report=False)
    doc = json.loads((out / "whatif.json").read_text())
    assert doc["outputs"]["complete"] is False
    assert doc["outputs"]["not_written"] == ["whatif.mcap"]
    state, why = outputs.check_whatif_dir(out)
    assert state == "partial" and "whatif.mcap" in why[0]
