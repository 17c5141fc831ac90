"""Damaged logs made inside the tests: every one gives ONE clear line naming the file, what is
wrong and what was recovered, and through the CLI exit code 2 without a traceback."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log
from quadlog.cli.main import run
from quadlog.errors import LogReadError
from quadlog.geometry import so3

N = 3000  # enough messages for several chunks


def _write(path: Path, fmt: str, compression: str | None = None) -> Path:
    rng = np.random.default_rng(1)
    R = so3.exp_so3(rng.normal(size=(N, 3)) * 0.3)
    with LogWriter(path, fmt=fmt, compression=compression, chunk_size=16 * 1024,
                   overwrite=True) as w:
        for i in range(N):
            t = 10**9 + i * 5_000_000
            w.imu(t, R[i], rng.normal(size=3), rng.normal(size=3))
            if i % 2 == 0:
                w.pose("mocap_vehicle", t, rng.normal(size=3), R[i])
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("damaged")
    return {"mcap": _write(d / "ok.mcap", "mcap"), "bag": _write(d / "ok.bag", "bag", "bz2"),
            "ros2": _write(d / "ok_ros2", "ros2")}


def _cli_fails(path: Path, capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    code = run(["info", str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    assert str(path) in lines[0]
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _cut(src: Path, dst: Path, keep: int) -> Path:
    dst.write_bytes(src.read_bytes()[:keep])
    return dst


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
@pytest.mark.parametrize("where", ["half", "last_byte"])
def test_truncated(logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
                   fmt: str, where: str) -> None:
    src = logs[fmt]
    size = src.stat().st_size
    keep = size // 2 if where == "half" else size - 1
    bad = _cut(src, tmp_path / f"cut_{where}.{fmt}", keep)
    with pytest.raises(LogReadError) as ei:
        with open_log(bad) as log:
            log.check_stamps()
    err = ei.value
    assert "\n" not in str(err) and str(bad) in str(err)
    assert err.recovered is not None and "messages recovered" in str(err)
    total = N + N // 2
    if where == "half":
        assert 0 < err.recovered < total
    # recovery mode: the messages before the damage are read, and the count agrees
    with open_log(bad, recover=True) as log:
        topics = log.check_stamps()
        got = sum(t.count or 0 for t in topics.values())
        assert any("recovered" in w or "skipped" in w or "stopped" in w for w in log.warnings)
        if err.recovered:
            assert got >= err.recovered
            imu = log.read("imu")
            assert len(imu) > 0 and np.all(np.isfinite(imu.R))
        assert got <= total
    _cli_fails(bad, capsys, "recovered")


def test_truncated_mcap_recovers_what_precedes_the_cut(logs: dict[str, Path],
                                                       tmp_path: Path) -> None:
    """The recovered prefix equals the first messages of the intact file."""
    bad = _cut(logs["mcap"], tmp_path / "half.mcap", logs["mcap"].stat().st_size // 2)
    with open_log(logs["mcap"]) as good, open_log(bad, recover=True) as part:
        a, b = good.read("imu"), part.read("imu")
    assert 0 < len(b) < len(a)
    assert np.array_equal(a.stamp_ns[: len(b)], b.stamp_ns)
    assert np.array_equal(a.omega[: len(b)], b.omega)


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_flipped_byte_in_compressed_chunk(logs: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str], fmt: str) -> None:
    data = bytearray(logs[fmt].read_bytes())
    i = len(data) // 3  # inside a compressed chunk (the index/summary sits at the end)
    data[i] ^= 0xFF
    bad = tmp_path / f"flipped.{fmt}"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogReadError) as ei:
        with open_log(bad) as log:
            log.check_stamps()
    text = str(ei.value)
    assert str(bad) in text and "\n" not in text
    assert "damaged" in text or "corrupt" in text
    _cli_fails(bad, capsys)
    # recovery skips the damaged chunk and keeps every other one
    with open_log(bad, recover=True) as log:
        imu = log.read("imu")
        assert any("skipped" in w for w in log.warnings), log.warnings
    assert ei.value.recovered is not None and ei.value.recovered <= len(imu) < N
    assert np.all(np.diff(imu.stamp_ns) > 0)


@pytest.mark.parametrize("ext,content,needle", [
    (".mcap", b"", "empty file"),
    (".bag", b"", "empty file"),
    (".mcap", b"\x89MCAP0\r\n", "MCAP"),
    (".bag", b"#ROSBAG V2.0\n", "ends right after the"),
    (".mcap", b"this is not a log at all" * 10, "not an MCAP file"),
    (".bag", b"this is not a log at all" * 10, "not a ROS1 bag"),
    (".db3", b"this is not a log at all" * 10, "not a sqlite3"),
])
def test_bad_files(tmp_path: Path, capsys: pytest.CaptureFixture[str], ext: str,
                   content: bytes, needle: str) -> None:
    bad = tmp_path / f"bad{ext}"
    bad.write_bytes(content)
    with pytest.raises(LogReadError, match=needle):
        with open_log(bad) as log:
            log.check_stamps()
    _cli_fails(bad, capsys, needle)


def test_folder_without_metadata(logs: dict[str, Path], tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "not_a_bag"
    empty.mkdir()
    (empty / "notes.txt").write_text("hello")
    with pytest.raises(LogReadError, match="no metadata.yaml"):
        open_log(empty)
    _cli_fails(empty, capsys, "no metadata.yaml")
    shutil.copy(logs["bag"], empty / "split_0.bag")
    with pytest.raises(LogReadError, match="1 ROS1 .bag file"):
        open_log(empty)
    # with its storage file still there, the folder is read from the storage, with a warning
    partial = tmp_path / "no_meta"
    shutil.copytree(logs["ros2"], partial)
    (partial / "metadata.yaml").unlink()
    with open_log(partial) as log:
        assert any("no metadata.yaml" in w for w in log.warnings)
        assert len(log.read("imu")) == N


def test_metadata_promising_more_than_storage(logs: dict[str, Path], tmp_path: Path) -> None:
    folder = tmp_path / "short"
    shutil.copytree(logs["ros2"], folder)
    meta = (folder / "metadata.yaml").read_text()
    meta = meta.replace(f"message_count: {N}\n", f"message_count: {N + 5}\n", 1)
    (folder / "metadata.yaml").write_text(meta)
    with open_log(folder) as log:
        assert any("promises more messages" in w for w in log.warnings), log.warnings


def test_missing_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _cli_fails(tmp_path / "nope.mcap", capsys, "no such file")
