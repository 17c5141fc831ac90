"""A literal log path holding glob characters is used as given.

Finding: ``quadlog batch 'fl[1].mcap' other.mcap`` dropped the existing fl[1].mcap silently (it
was taken as a pattern matching ``fl1.mcap``), and a missing log with such a name was dropped
instead of becoming a failed row.
"""

from __future__ import annotations

from pathlib import Path

from quadlog.batch import adhoc_pipeline


def test_existing_path_with_brackets_is_used_as_given(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("fl[1].mcap").write_bytes(b"x")
    Path("other.mcap").write_bytes(b"y")
    pipe = adhoc_pipeline(["fl[1].mcap", "other.mcap"])
    assert [p.name for p in pipe.resolve_logs()] == ["fl[1].mcap", "other.mcap"]


def test_missing_path_with_brackets_is_a_failed_row_not_dropped(tmp_path, monkeypatch):
    from quadlog.batch import run_batch

    monkeypatch.chdir(tmp_path)
    Path("other.mcap").write_bytes(b"y")
    pipe = adhoc_pipeline(["gone[2].mcap", "other.mcap"], out_dir=tmp_path / "o")
    assert [p.name for p in pipe.resolve_logs()] == ["gone[2].mcap", "other.mcap"]
    res = run_batch(pipe, workers=1)
    rows = {r["log"]: r for r in res.rows}
    assert rows["gone[2].mcap"]["status"] == "failed"
    assert "not found" in rows["gone[2].mcap"]["reason"]


def test_a_pattern_that_matches_is_still_expanded(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for n in ("a1.mcap", "a2.mcap"):
        Path(n).write_bytes(b"x")
    assert [p.name for p in adhoc_pipeline(["a[12].mcap"]).resolve_logs()] == ["a1.mcap",
                                                                                "a2.mcap"]
