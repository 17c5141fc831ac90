"""One bad input sample is skipped and counted; the replay goes on.

Findings: a log with 10 zero-length JPEG frames, or one corrupt JPEG, stopped the vision replay
("replay stopped at step ..."), and libjpeg's "Corrupt JPEG data" reached stderr but not the
summary; a NaN quaternion in the IMU stopped a detections replay ("predict: accel must be
finite"); six Inf mocap samples skipped every later step of a mocap replay (the running sums of
the filtered derivative carried the Inf) and the summary's true clearance came from the first
half of the flight only.
"""

from __future__ import annotations

import warnings as _w

import numpy as np
import pytest
from test_replay_files import write_flight
from test_replay_loop import FakeLog, closed_loop_log

from quadlog.replay import replay


def _corrupt(data: bytes) -> bytes:
    b = bytearray(data)
    for i in range(len(b) // 2, len(b) // 2 + 24):
        b[i] = 0xFF
    return bytes(b)


@pytest.fixture(scope="module")
def bad_frames_log(tmp_path_factory):
    """A 2 s flight, camera at 20 Hz as JPEG: frames 5-14 are empty, frame 20 is corrupt."""
    import test_replay_files as trf

    import quadlog.bagio.images as images

    log, cfg = closed_loop_log(duration_s=2.0, frames_hz=20.0)
    orig, orig_writer = images.encode_gray, trf.LogWriter
    n = {"k": 0}

    def encode(img, enc, q):
        n["k"] += 1
        data = orig(img, enc, q)
        return b"" if 5 <= n["k"] < 15 else (_corrupt(data) if n["k"] == 20 else data)

    d = tmp_path_factory.mktemp("badframes")
    images.encode_gray = encode
    trf.LogWriter = lambda p, fmt, image_encoding: orig_writer(p, fmt=fmt, image_encoding="jpeg")
    try:
        path = write_flight(d / "bad.mcap", "mcap", log, cfg)
    finally:
        images.encode_gray, trf.LogWriter = orig, orig_writer
    return path, cfg


def test_bad_camera_frames_are_skipped_counted_and_named(bad_frames_log, capfd):
    path, cfg = bad_frames_log
    r = replay(path, config=cfg, state_source="vision")
    s = r.summary
    assert s.n_steps == 401  # the whole flight, not the steps before the first bad frame
    assert s.skipped["bad_frames"] == 11
    text = "\n".join(s.warnings)
    assert "10 camera frames skipped" in text and "empty image" in text
    assert "1 camera frames skipped" in text and "Corrupt JPEG data" in text
    assert "replay stopped" not in text
    assert "Corrupt JPEG" not in capfd.readouterr().err  # in the summary, not on stderr


def test_nan_imu_quaternion_is_dropped_and_the_detections_replay_goes_on(tmp_path):
    log, cfg = closed_loop_log(duration_s=1.0, frames_hz=20.0)
    im = log.read("imu")
    im.R[[50, 51, 200]] = np.nan
    path = write_flight(tmp_path / "q.mcap", "mcap", log, cfg, images=True)
    r = replay(path, config=cfg, state_source="detections")
    s = r.summary
    text = "\n".join(s.warnings)
    assert "replay stopped" not in text, text
    assert s.n_steps == 201 and s.skipped["imu_bad_samples"] == 3
    assert "zero or non-finite orientation quaternion" in text


def test_reader_names_a_nan_quaternion_as_such(tmp_path):
    from quadlog.bagio import open_log

    log, cfg = closed_loop_log(duration_s=0.3)
    log.read("imu").R[3] = np.nan
    path = write_flight(tmp_path / "q.mcap", "mcap", log, cfg, images=False)
    with open_log(str(path)) as lg:
        lg.read("imu")
        text = "\n".join(lg.warnings)
    assert "zero or non-finite quaternion" in text


def _mocap_only(log):
    drop = ("truth_eta_f", "truth_vehicle", "truth_target", "relative_state")
    return FakeLog({k: log.read(k) for k in log.roles if k not in drop})


def test_inf_mocap_samples_are_dropped_one_by_one():
    log, cfg = closed_loop_log(duration_s=2.0)
    clean = replay("f.mcap", config=cfg, state_source="mocap", log=_mocap_only(log)).summary
    pv = log.read("mocap_vehicle")
    bad_i = [100, 101, 102, 200, 201, 202]
    pv.p[bad_i] = np.inf
    with _w.catch_warnings():
        _w.simplefilter("error", RuntimeWarning)  # no numpy warning leaks to stderr
        s = replay("f.mcap", config=cfg, state_source="mocap", log=_mocap_only(log)).summary
    assert s.n_steps == clean.n_steps == 401 and s.skipped["nan_steps"] == 0
    assert s.safety["min_clearance_true_m"] == pytest.approx(
        clean.safety["min_clearance_true_m"], abs=1e-3)
    assert any("6 mocap samples of the vehicle with a non-finite position" in w
               for w in s.warnings)


def test_mocap_derivative_restarts_around_a_dropped_sample():
    from quadlog.replay.sources import mocap_relative

    t = np.arange(0, 200, dtype=np.int64) * 10_000_000  # 100 Hz
    p = np.stack([np.sin(t * 1e-9), t * 1e-9, np.zeros(len(t))], axis=1)
    p[77] = np.nan
    ns, s, e_v = mocap_relative(t, p, t, np.zeros_like(p), 0.1)
    assert len(ns) == 199 and np.isfinite(e_v[2:-2]).all()
    assert e_v[100, 1] == pytest.approx(1.0, abs=1e-9)  # d(t)/dt
