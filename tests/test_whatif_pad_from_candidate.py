"""The pad ([replay] target_position) describes the flight, not the controller: given in a
candidate's -c file it is the flight's, for the baseline and every candidate; two candidates
with different pads are exit 2. Finding: on a PX4 flight without target mocap, a pad given in
-c was ignored and whatif exited 2 asking for the pad it had been given."""

from __future__ import annotations

from pathlib import Path

import pytest

from quadlog.cli.main import run
from quadlog.config import Config
from quadlog.errors import UsageError

ULOG = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-logs" / \
    "sample_px4_events.ulg"


def _cands(tmp_path: Path, *pads: list[float] | None):
    from quadlog.whatif.prepare import build_candidates

    raw = []
    for i, pad in enumerate(pads):
        p = tmp_path / f"c{i}.toml"
        body = "[controller]\nkp = 1.2\n"
        if pad is not None:
            body += f"[replay]\ntarget_position = {pad}\n"
        p.write_text(body)
        raw.append(p)
    return raw, build_candidates(Config(), raw)


def test_a_candidates_pad_is_the_flights_for_every_run(tmp_path):
    from quadlog.replay.inputs import fixed_target
    from quadlog.whatif.prepare import _pad_from_candidates

    raw, cands = _cands(tmp_path, [0.5, 0.0, 0.0], None)
    assert not fixed_target(cands[1].config)  # before: the second candidate had no pad
    base, cands2, note = _pad_from_candidates(Config(), cands, raw, None)
    assert fixed_target(base) and list(base.replay.target_position) == [0.5, 0.0, 0.0]
    assert all(list(c.config.replay.target_position) == [0.5, 0.0, 0.0] for c in cands2)
    assert [c.config.controller.kp for c in cands2] == [1.2, 1.2]
    assert note is not None and "c0.toml" in note


def test_different_pads_are_a_usage_error(tmp_path):
    from quadlog.whatif.prepare import _pad_from_candidates

    raw, cands = _cands(tmp_path, [0.5, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(UsageError, match="different pads"):
        _pad_from_candidates(Config(), cands, raw, None)


def test_no_pad_anywhere_changes_nothing(tmp_path):
    from quadlog.whatif.prepare import _pad_from_candidates

    raw, cands = _cands(tmp_path, None)
    base, cands2, note = _pad_from_candidates(Config(), cands, raw, None)
    assert note is None and cands2 is cands


@pytest.mark.skipif(not ULOG.is_file(), reason="../shared (the real PX4 logs) not present")
def test_a_px4_flight_flies_with_the_pad_from_c(tmp_path, capsys):
    pad = tmp_path / "pad.toml"
    pad.write_text("[replay]\ntarget_position = [0.0, 0.0, 0.0]\n")
    code = run(["whatif", str(ULOG), "-c", str(pad), "--config-base", "defaults", "-o",
                str(tmp_path / "wi"), "--no-report"])
    cap = capsys.readouterr()
    said = cap.out + cap.err
    assert code in (0, 1), said  # flown (its verdicts may fail), not refused
    assert "is taken from" in said and (tmp_path / "wi" / "whatif.json").is_file()
