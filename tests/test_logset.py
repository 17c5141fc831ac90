"""Which paths are one log (quadlog.bagio.logset): a folder of logs is several flights (replay
and info stop, listing them; batch gives one row per log), several files are one log only where
they are the parts of one recording (the same topics, spans that abut within 1 s), and nothing
is merged silently."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from quadlog.bagio import LogWriter, open_log
from quadlog.cli.main import run
from quadlog.errors import UsageError

S = 1_000_000_000


def _flight(path: Path, t0_s: float, t1_s: float, *, fmt: str = "mcap",
            extra_topic: bool = False) -> Path:
    """An IMU and a vehicle pose at 50 Hz from t0 to t1 (log time) [s]."""
    names = {"imu": "/imu/data", "mocap_vehicle": "/mocap/quadrotor/pose"}
    if extra_topic:
        names["mocap_target"] = "/mocap/target/pose"
    with LogWriter(path, fmt=fmt, topics=names) as w:
        for t in np.arange(t0_s, t1_s, 0.02):
            ns = int(round(t * S))
            w.imu(ns, np.eye(3), np.zeros(3), np.array([0.0, 0.0, 9.81]))
            w.pose("mocap_vehicle", ns, np.array([0.0, 0.0, 1.0]), np.eye(3))
            if extra_topic:
                w.pose("mocap_target", ns, np.zeros(3), np.eye(3))
    return path


@pytest.fixture(scope="module")
def two_flights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder (no metadata.yaml) of two flights recorded at the same time of day."""
    d = tmp_path_factory.mktemp("flights")
    _flight(d / "a.mcap", 10.0, 12.0)
    _flight(d / "b.bag", 10.5, 12.5, fmt="bag")
    (d / "notes.toml").write_text("# not a log\n")
    return d


def test_replay_of_a_folder_of_logs_stops_listing_them(two_flights: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    out = tmp_path / "out"
    assert run(["replay", str(two_flights), "-s", "mocap", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds 2 logs and no metadata.yaml" in err
    assert "a.mcap, b.bag" in err and "overlap by 1.48 s" in err and "quadlog batch" in err
    assert not (out / "summary.json").exists()
    assert run(["info", str(two_flights), "-j"]) == 2


def test_two_flights_given_as_one_log_are_refused(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    a = _flight(tmp_path / "a.mcap", 0.0, 1.0)
    later = _flight(tmp_path / "later.mcap", 30.0, 31.0)
    other = _flight(tmp_path / "other.mcap", 1.0, 2.0, extra_topic=True)
    assert run(["info", str(a), str(later)]) == 2
    assert "later.mcap starts 29 s after a.mcap ends" in capsys.readouterr().err
    with pytest.raises(UsageError, match=r"a.mcap and other.mcap have different topics \(only "
                                         r"in other.mcap: /mocap/target/pose\)"):
        open_log([a, other])


def test_the_parts_of_one_recording_are_one_log(tmp_path: Path) -> None:
    """A recording split in two (the second part starting 20 ms after the first ends), given
    in either order or as a folder of its parts, is one log in start-time order."""
    d = tmp_path / "split"
    d.mkdir()
    p1 = _flight(d / "rec_1.bag", 1.0, 2.0, fmt="bag")
    p0 = _flight(d / "rec_0.bag", 0.0, 1.0, fmt="bag")
    for given in ([p1, p0], d):
        with open_log(given) as lg:
            assert lg.duration_s == pytest.approx(1.98, abs=1e-6)
            assert lg.check_stamps()["/imu/data"].count == 100
            assert any("2 files read as one recording" in w and "rec_0.bag, rec_1.bag" in w
                       for w in lg.warnings)
            imu = lg.read("imu")
            assert len(imu) == 100 and (np.diff(imu.stamp_ns) > 0).all()


def test_batch_expands_a_folder_into_one_row_per_log(two_flights: Path, tmp_path: Path
                                                     ) -> None:
    from test_batch_executor import fake_replay

    from quadlog.batch import run_batch
    from quadlog.batch.executor import run_replay_task
    from quadlog.batch.pipeline import adhoc_pipeline

    pipe = adhoc_pipeline([two_flights], out_dir=tmp_path / "b")
    assert [p.name for p in pipe.resolve_logs()] == ["a.mcap", "b.bag"]
    res = run_batch(pipe, workers=1,
                    task_fn=functools.partial(run_replay_task, replay_fn=fake_replay))
    assert len(res.rows) == 2 and {r["status"] for r in res.rows} == {"ok"}


def test_the_storage_files_one_metadata_lists_are_one_recording(tmp_path: Path) -> None:
    """A rosbag2 bag split in storage files: given as files, they are the one recording its
    metadata.yaml lists (whatever their spans); files of another folder are not."""
    from quadlog.bagio.logset import _listed_by_one_metadata

    d = tmp_path / "bag"
    d.mkdir()
    for n in ("bag_0.db3", "bag_1.db3"):
        (d / n).write_bytes(b"")
    (d / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  relative_file_paths: [bag_0.db3, bag_1.db3]\n")
    assert _listed_by_one_metadata([d / "bag_1.db3", d / "bag_0.db3"])
    other = tmp_path / "x.db3"
    other.write_bytes(b"")
    assert not _listed_by_one_metadata([d / "bag_0.db3", other])
    (d / "metadata.yaml").write_text("not: rosbag2\n")
    assert not _listed_by_one_metadata([d / "bag_0.db3", d / "bag_1.db3"])
