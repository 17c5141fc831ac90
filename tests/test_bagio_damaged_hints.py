"""What a damaged log's error promises is what --recover gives, and a bag cut right after its
header is damaged (exit 2), like every other truncation."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log
from quadlog.cli.main import run
from quadlog.errors import LogReadError
from quadlog.geometry import so3

N = 3000


def _bag(path: Path) -> Path:
    rng = np.random.default_rng(1)
    R = so3.exp_so3(rng.normal(size=(N, 3)) * 0.3)
    with LogWriter(path, fmt="bag", compression="bz2", chunk_size=16 * 1024) as w:
        for i in range(N):
            t = 10**9 + i * 5_000_000
            w.imu(t, R[i], rng.normal(size=3), rng.normal(size=3))
            if i % 2 == 0:
                w.pose("mocap_vehicle", t, rng.normal(size=3), R[i])
    return path


def test_flipped_byte_error_says_what_recover_keeps(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    data = bytearray(_bag(tmp_path / "ok.bag").read_bytes())
    data[len(data) // 3] ^= 0xFF
    bad = tmp_path / "flipped.bag"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogReadError) as ei, open_log(bad) as lg:
        lg.check_stamps()
    text = str(ei.value)
    m = re.search(r"--recover skips the damaged chunk and keeps (\d+) messages", text)
    assert m, text
    with open_log(bad, recover=True) as lg:
        got = sum(t.count or 0 for t in lg.check_stamps().values())
    assert got == int(m.group(1)) and got > (ei.value.recovered or 0)
    assert "recover=True" not in text  # no Python API names in a CLI message
    assert run(["info", str(bad)]) == 2
    assert "--recover" in capsys.readouterr().err


def test_bag_cut_right_after_its_header(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    src = _bag(tmp_path / "ok.bag").read_bytes()
    # the bag header record: '#ROSBAG V2.0\n', then header length, header, data length, data
    hlen = int.from_bytes(src[13:17], "little")
    dlen = int.from_bytes(src[17 + hlen:21 + hlen], "little")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(src[: 21 + hlen + dlen])
    with pytest.raises(LogReadError, match="truncated: the bag header points to its index"):
        open_log(cut)
    assert run(["info", str(cut)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(cut) in err


def test_cut_files_promise_the_messages_before_the_cut(tmp_path: Path) -> None:
    """A cut file has nothing after the damage: the hint says --recover reads the messages
    before it, and does not promise a chunk skip."""
    bag = _bag(tmp_path / "ok.bag")
    for src in (bag,):
        cut = tmp_path / f"cut{src.suffix}"
        cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
        with pytest.raises(LogReadError) as ei, open_log(cut) as lg:
            lg.check_stamps()
        text = str(ei.value)
        assert "skips the damaged chunk" not in text
        if ei.value.recovered:
            assert "--recover reads them" in text
