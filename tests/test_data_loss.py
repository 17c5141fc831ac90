"""Loss is never quiet: the warnings that say data the flight recorded was not read
(quadlog.errors.DataLoss) are printed by ``replay -q`` on stderr, listed in summary.json's
``data_loss``, make a batch row "partial" with the reason; ``--recover`` keeps the intact
messages of a cut uncompressed ROS1 chunk; an error caused by damage says "lost to the
damage"."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _ulog_writer import hover_ulog

from quadlog.bagio import LogWriter, open_log
from quadlog.cli.main import run
from quadlog.config import TopicsConfig, load_config
from quadlog.errors import DataLoss, LogReadError, MissingTopicError, data_loss


@pytest.fixture(scope="module")
def cut_ulog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1 s PX4 hover cut inside a record at 80 % of the file (as power loss cuts it), and a
    config with a fixed pad."""
    d = tmp_path_factory.mktemp("cut")
    from quadlog.bagio.ulog import cut_short_bytes

    good = hover_ulog(d / "hover.ulg", seconds=1.0).read_bytes()
    cut = d / "cut.ulg"
    n = int(len(good) * 0.8)
    cut.write_bytes(good[:n])
    while not cut_short_bytes(str(cut)):  # (not on a record boundary: inside a record)
        n += 1
        cut.write_bytes(good[:n])
    (d / "pad.toml").write_text("[replay]\ntarget_position = [0.0, 0.0, 0.0]\n")
    return cut


def test_quiet_replay_still_says_what_was_lost(cut_ulog: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    code = run(["replay", str(cut_ulog), "-c", str(cut_ulog.parent / "pad.toml"), "-s", "mocap",
                "-q", "-o", str(out), "--no-report", "--no-overlay", "--whole-log"])
    assert code == 0
    cap = capsys.readouterr()
    assert cap.out == ""  # -q: nothing on success ...
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("quadlog: data loss: ")]
    assert lines and "the file is cut short" in lines[0]  # ... but the loss, on stderr
    d = json.loads((out / "summary.json").read_text())
    assert any("the file is cut short" in w for w in d["data_loss"])
    assert set(d["data_loss"]) <= set(d["warnings"])


def test_a_batch_row_of_a_cut_log_is_partial(cut_ulog: Path, tmp_path: Path) -> None:
    from quadlog.batch.executor import ReplayTask, run_replay_task

    cfg = load_config(cut_ulog.parent / "pad.toml")
    task = ReplayTask("t", str(cut_ulog), cfg, "mocap", str(tmp_path / "run"),
                      keep=("summary.json",))
    res = run_replay_task(task)
    assert res.status == "partial"
    assert res.reason is not None and res.reason.startswith(
        "partial results: data loss: the file is cut short")
    again = run_replay_task(task)  # a partial run is not cached as ok: it stays partial
    assert not again.cached and again.status == "partial"


def _bag(path: Path, n: int = 400, target_from: int = 0, compression: str = "none") -> Path:
    """A ROS1 bag in one big chunk (uncompressed by default): IMU and vehicle pose at 200 Hz,
    the target's pose from message ``target_from`` on."""
    with LogWriter(path, fmt="bag", compression=compression, chunk_size=1 << 22) as w:
        for i in range(n):
            t = 10**9 + i * 5_000_000
            w.imu(t, np.eye(3), np.zeros(3), np.array([0.0, 0.0, 9.81]))
            w.pose("mocap_vehicle", t, np.array([0.0, 0.0, 1.0]), np.eye(3))
            if i >= target_from:
                w.pose("mocap_target", t, np.zeros(3), np.eye(3))
    return path


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_recover_keeps_the_intact_messages_of_a_cut_chunk(tmp_path: Path, compression: str
                                                          ) -> None:
    """Cut in the middle of its one chunk, the bag kept none of its messages; now the chunk's
    records before the cut (an lz4 chunk's complete frame blocks) are read."""
    full = _bag(tmp_path / "full.bag", n=1000 if compression == "lz4" else 400,
                compression=compression)
    data = full.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])  # the one chunk, cut in the middle
    with pytest.raises(LogReadError, match="first .* messages, before the cut, are intact; "
                                           "--recover reads them"):
        open_log(cut)
    with open_log(full) as a, open_log(cut, recover=True) as b:
        want, got = a.read("imu"), b.read("imu")
        assert 0.25 * len(want) < len(got) < len(want)  # (it kept none of them)
        np.testing.assert_array_equal(got.stamp_ns, want.stamp_ns[:len(got)])
        lost = data_loss(b.warnings)
        assert lost and "intact" in lost[0]


def test_an_error_caused_by_damage_says_so(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The target's pose starts after the cut: it is not "not in the log", it is lost."""
    full = _bag(tmp_path / "late.bag", target_from=300)
    data = full.read_bytes()
    cut = tmp_path / "late_cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with open_log(cut, recover=True) as lg, \
            pytest.raises(MissingTopicError, match="no topic for role relative_state .*lost to "
                                                   "the damage"):
        lg.topic_of("relative_state")
    with pytest.raises(MissingTopicError, match=r"role mocap_target: topic /late \(--topic\) is "
                                                r"not in the log.*lost to the damage"):
        open_log(cut, recover=True, topics=TopicsConfig(mocap_target="/late"),
                 origins={"mocap_target": "--topic"})
    assert run(["replay", str(cut), "--recover", "-s", "mocap", "-q", "-o",
                str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "lost to the damage" in err and err.count("\n") == 1
    with open_log(full) as lg:  # the intact log: no such note
        assert "lost to the damage" not in " ".join(lg.warnings)


def test_data_loss_is_a_warning_line_told_apart_by_its_type() -> None:
    w = ["a note", DataLoss("the file is cut short")]
    assert data_loss(w) == ["the file is cut short"] and "the file is cut short" in w
    assert json.dumps(w) == '["a note", "the file is cut short"]'


def test_info_lists_the_data_loss(cut_ulog: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["info", str(cut_ulog), "-j"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert any("the file is cut short" in w for w in d["data_loss"])
    assert run(["info", str(cut_ulog.parent / "hover.ulg"), "-j"]) == 0
    assert json.loads(capsys.readouterr().out)["data_loss"] == []


def test_quiet_replay_says_a_stream_ends_early(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """Commands that stop at 0.8 s of a 4 s flight: -q printed nothing."""
    from test_coverage_flight import _flight

    log = _flight(tmp_path / "cut.mcap", cut=True)
    assert run(["replay", str(log), "-s", "logged", "-q", "-o", str(tmp_path / "o"),
                "--no-report", "--no-overlay"]) == 0
    cap = capsys.readouterr()
    assert cap.out == ""
    assert "quadlog: data loss: partial: commands end at 0.80 s" in cap.err
