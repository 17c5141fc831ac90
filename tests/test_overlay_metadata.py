"""replay.mcap and whatif.mcap say what they are and in which frames (an MCAP metadata record).

Finding: a Foxglove user opening replay.mcap or whatif.mcap had no way to know the frame
convention of /quadlog/world (ENU, REP-103, or the paper's NED), which log was replayed, with
which config, nor what the verdicts were: the file carried no metadata record. The replay's
and the what-if's records are checked in tests/test_replay_files.py
(test_outputs_written_and_consistent) and tests/test_whatif_api.py
(test_cli_writes_every_file_with_the_schema), on the files those tests already write.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from quadlog.bagio.overlay import write_overlay


def mcap_metadata(path: Path) -> dict[str, dict[str, str]]:
    """Every metadata record of an MCAP file, by name (read with the mcap library)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


def _traces() -> pd.DataFrame:
    return pd.DataFrame({"stamp_ns": np.arange(3, dtype=np.int64) * 10**7 + 10**9,
                         "h": [0.1, 0.2, 0.3]})


def test_an_overlay_names_its_frames(tmp_path):
    write_overlay(tmp_path / "o.mcap", _traces())
    m = mcap_metadata(tmp_path / "o.mcap")["quadlog"]
    assert m["frames"] == "ENU world / FLU body (REP-103)"
    assert (m["frame_id.world"], m["frame_id.body"], m["frame_id.target"]) == (
        "world", "base_link", "target")


def test_an_unconverted_overlay_says_ned(tmp_path):
    write_overlay(tmp_path / "o.mcap", _traces(), frames="ned_frd")
    m = mcap_metadata(tmp_path / "o.mcap")["quadlog"]
    assert m["frames"] == "NED world / FRD body (the paper's frames, unconverted)"
    assert (m["frame_id.world"], m["frame_id.body"]) == ("world_ned", "base_link_frd")
