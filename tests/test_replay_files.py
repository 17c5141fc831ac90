"""Replay through real log files: LogWriter -> file -> reader -> replay, every state source.

The flight is the closed loop of test_replay_loop.closed_loop_log (ControllerStack + a small
plant), written in the LOG_FORMAT.md layout, so a ``logged`` replay must reproduce the commands
to 1e-9 relative RMSE (same stack, same config, same stamps) and the vision replay must see
the tag it was rendered with.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_replay_loop import closed_loop_log

from quadlog.bagio.writer import LogWriter
from quadlog.errors import MissingTopicError
from quadlog.replay import SCHEMA, replay


def write_flight(path: Path, fmt: str, log, cfg, *, images: bool = True,
                 commands: bool = True) -> Path:
    from quadlog.camera import CameraModel

    with LogWriter(path, fmt=fmt, image_encoding="png") as w:
        im = log.read("imu")
        for t, R, om, a in zip(im.stamp_ns, im.R, im.omega, im.accel, strict=True):
            w.imu(int(t), R, om, a)
        if commands:
            c = log.read("command")
            for t, f, tau in zip(c.stamp_ns, c.f, c.tau, strict=True):
                w.command(int(t), float(f), tau)
        rs = log.read("relative_state")
        for t, s, ev in zip(rs.stamp_ns, rs.s, rs.e_v, strict=True):
            w.relative_state(int(t), s, ev)
        for role in ("mocap_vehicle", "mocap_target"):
            st = log.read(role)
            for t, p in zip(st.stamp_ns, st.p, strict=True):
                w.pose(role, int(t), p, np.eye(3))
        for role in ("truth_vehicle", "truth_target"):
            st = log.read(role)
            for t, p, v, R, om in zip(st.stamp_ns, st.p, st.v, st.R, st.omega, strict=True):
                w.truth_odom(role, int(t), p, v, R, om)
        te = log.read("truth_eta_f")
        for t, v in zip(te.stamp_ns, te.v, strict=True):
            w.truth_vector("truth_eta_f", int(t), v)
        if images and log.frames:
            w.camera_info(int(log.frames[0][0]), CameraModel.from_config(cfg.camera))
            for t, g in log.frames:
                w.image(int(t), g)
            tp = log.read("tag_pose")
            for t, tm, Rm in zip(tp.stamp_ns, tp.p, tp.R, strict=True):
                w.tag_pose(int(t), tm, Rm)
    return path


@pytest.fixture(scope="module")
def flight_files(tmp_path_factory):
    log, cfg = closed_loop_log(duration_s=2.0, frames_hz=20.0)
    d = tmp_path_factory.mktemp("flights")
    return {
        "mcap": write_flight(d / "flight.mcap", "mcap", log, cfg),
        "bag": write_flight(d / "flight.bag", "bag", log, cfg, images=False),
        "nocmd": write_flight(d / "nocmd.mcap", "mcap", log, cfg, images=False, commands=False),
    }, cfg


@pytest.mark.parametrize("kind", ["mcap", "bag"])
def test_logged_replay_of_a_file_matches_to_1e9(flight_files, kind):
    files, cfg = flight_files
    r = replay(files[kind], config=cfg, state_source="logged")
    c = r.summary.commands
    assert c["n_compared"] == 401
    assert c["thrust"]["rel_rmse"] <= 1e-9
    assert max(c["torque"]["rel_rmse"]) <= 1e-9
    assert r.summary.observer["eta_f_source"] == "truth"


def test_outputs_written_and_consistent(flight_files, tmp_path):
    files, cfg = flight_files
    out = tmp_path / "rep"
    r = replay(files["mcap"], config=cfg, state_source="detections", out_dir=out)
    d = json.loads((out / "summary.json").read_text())
    assert d["schema"] == SCHEMA
    assert d["state_source"] == "detections"
    for key in ("log", "config", "commands", "safety", "observer", "tracking", "warnings",
                "verdicts", "skipped"):
        assert key in d
    assert d["log"]["name"] == "flight" and d["log"]["size_bytes"] > 0
    assert len(d["commands"]["torque"]["rmse_Nm"]) == 3
    tr = pd.read_parquet(out / "traces.parquet")
    assert len(tr) == d["n_steps"] == len(r.traces)
    for col in ("stamp_ns", "t_s", "s_x", "e_v_z", "R_22", "Omega_x", "input_age_s",
                "vision_stale", "n_tags", "f", "tau_x", "U_c_z", "eta_hat_x", "M_b", "h",
                "f_log", "tau_log_z", "s_true_x", "e_v_true_x", "eta_f_true_x", "e_eta_norm",
                "p_vehicle_x", "p_target_z", "clearance_m", "clearance_true_m"):
        assert col in tr, col
    # detections + Kalman track the true relative position closely (exact tag poses logged)
    assert d["tracking"]["vision_rmse_m"] < 0.05
    # every artefact either exists or its absence is explained
    for name, what in (("report.html", "report.html"), ("replay.mcap", "replay.mcap")):
        assert (out / name).exists() or any(what in w for w in d["warnings"])
    # replay.mcap says what it is and in which frames (its "quadlog" metadata record)
    from test_overlay_metadata import mcap_metadata

    m = mcap_metadata(out / "replay.mcap")["quadlog"]
    assert (m["kind"], m["source_log"], m["config_hash"], m["state_source"]) == (
        "replay", d["log"]["path"], d["config_hash"], "detections")
    assert m["frames"] == "ENU world / FLU body (REP-103)"
    assert (m["frame_id.world"], m["frame_id.body"]) == ("world", "base_link")
    assert m["verdict"] == d["verdicts"]["overall"]["status"]
    assert {k: v for k, v in m.items() if k.startswith("verdict.")} == {
        f"verdict.{k}": v["status"] for k, v in d["verdicts"].items() if k != "overall"}


def test_vision_replay_detects_rendered_tag(flight_files, monkeypatch):
    from quadlog.replay import sources

    files, cfg = flight_files
    used = []
    close = sources.DetectionPipeline.close

    def record(self):
        used.append((self.worker_poses, self.local_poses))
        close(self)

    monkeypatch.setattr(sources.DetectionPipeline, "close", record)
    r = replay(files["mcap"], config=cfg, state_source="auto")
    # every target pose came solved from the detection workers, none was solved in the loop
    assert used and used[-1][0] > 30 and used[-1][1] == 0
    s = r.summary
    assert s.state_source == "vision"
    assert s.tracking["detection_rate"] > 0.9
    assert s.tracking["dropouts"] is not None
    assert s.tracking["vision_rmse_m"] < 0.05
    assert (r.traces["n_tags"] >= 0).all()


def test_vision_without_images_is_a_clear_error(flight_files):
    files, cfg = flight_files
    with pytest.raises(MissingTopicError) as ei:
        replay(files["bag"], config=cfg, state_source="vision")
    msg = str(ei.value)
    assert "flight.bag" in msg and "available state sources: logged, mocap" in msg


def test_log_without_commands(flight_files):
    files, cfg = flight_files
    r = replay(files["nocmd"], config=cfg, state_source="logged", rate_hz=100)
    assert not r.summary.commands["present"]
    assert r.summary.n_steps > 150
    assert any("no commands" in w for w in r.summary.warnings)


def test_simulator_log_replays_exactly_in_logged_mode(tmp_path):
    """`quadlog simulate`'s writer path (simulate_to_log) -> logged replay, same config."""
    sim = pytest.importorskip("quadlog.sim.runner")
    from quadlog.sim.scenario import get_scenario

    sc = get_scenario("landing").replace(duration_s=1.0)
    path = tmp_path / "sim.mcap"
    sim.simulate_to_log(sc, path, fmt="mcap", images="none", estimator="noisy_truth")
    r = replay(path, config=sc.config, state_source="logged")
    c = r.summary.commands
    assert c["n_compared"] >= 400
    assert c["thrust"]["rel_rmse"] <= 1e-9
    assert max(c["torque"]["rel_rmse"]) <= 1e-9
    assert r.summary.observer["eta_f_source"] == "truth"
    # without --config the replay uses the config the flight ran (/sim/config) and says so
    r0 = replay(path, state_source="logged")
    assert r0.summary.commands["thrust"]["rel_rmse"] <= 1e-9
    assert r0.summary.config_base == "flown"  # said in the console's config line
    # with another config it warns which keys differ
    other = sc.config.with_overrides({"controller": {"kr1": 30.0}})
    r1 = replay(path, config=other, state_source="logged")
    assert any("controller.kr1" in w for w in r1.summary.warnings)


@pytest.mark.parametrize(("source", "kind"), [("logged", "mcap"), ("detections", "mcap"),
                                              ("mocap", "bag")])
def test_scalar_streams_are_read_in_one_pass(flight_files, source, kind, monkeypatch):
    """The replay reads every scalar stream it needs (IMU, commands, the source's, the truth)
    in ONE pass over the file (Log.read_many), not one pass per role: on MCAP and ROS1 logs
    every pass decompresses all chunks again. Counted at the format source; /sim/config is
    not in these logs, and no images are read for these sources."""
    from quadlog.bagio.reader import Log

    files, cfg = flight_files
    passes: list[str] = []
    real_read_many, real_read = Log.read_many, Log.read

    def counting_read_many(self, roles, *a, **k):
        passes.append("read_many:" + ",".join(sorted(roles)))
        return real_read_many(self, roles, *a, **k)

    def counting_read(self, role, *a, **k):
        passes.append("read:" + role)
        return real_read(self, role, *a, **k)

    monkeypatch.setattr(Log, "read_many", counting_read_many)
    monkeypatch.setattr(Log, "read", counting_read)
    r = replay(files[kind], config=cfg, state_source=source)
    # every step replayed (the command figures of a diverged open-loop replay stop at the
    # divergence: commands.up_to_s)
    assert r.summary.n_steps == 401
    assert r.summary.commands["n_compared"] == 401 or r.summary.commands.get("up_to_s")
    reads = [p for p in passes if p.startswith("read_many")]
    assert len(reads) == 1, passes
    for role in ("imu", "command", "truth_vehicle", "truth_target", "truth_eta_f"):
        assert role in reads[0]
    # read() is read_many([role]) inside the reader: no other read reached the file
    assert [p for p in passes if p.startswith("read:")] == [], passes


def test_streams_fall_back_when_an_optional_stream_fails():
    """A truth stream that cannot be read must not fail the replay's joint read: the
    essential roles are then read together, the optional ones later one by one."""
    from quadlog.errors import LogReadError
    from quadlog.replay.api import _Streams

    calls = []

    class FakeLog:
        def read_many(self, roles, stamps="header", missing="raise"):
            calls.append(list(roles))
            if "truth_eta_f" in roles:
                raise LogReadError("topic /sim/eta_f cannot be decoded", path="x.mcap")
            return {r: f"stream:{r}" for r in roles}

        def read(self, role, stamps="header"):
            raise LogReadError(f"{role} cannot be decoded", path="x.mcap")

    st = _Streams(FakeLog(), "header", ["imu", "command"], ["truth_eta_f"])
    assert calls == [["imu", "command", "truth_eta_f"], ["imu", "command"]]
    assert st.read("imu") == "stream:imu"
    with pytest.raises(LogReadError, match="truth_eta_f"):
        st.read("truth_eta_f", stamps="header")


def test_no_space_for_the_spill_keeps_the_streams_in_memory_and_says_so(flight_files, tmp_path,
                                                                      monkeypatch):
    """A disk without room for the file-backed arrays (posix_fallocate fails): the replay
    keeps them on the heap, gives the same results, and the summary says why."""
    import errno
    import os

    files, cfg = flight_files
    mem = replay(files["mcap"], config=cfg, state_source="logged")

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "posix_fallocate", full)
    r = replay(files["mcap"], config=cfg, state_source="logged", out_dir=tmp_path / "o",
               report=False, overlay=False)
    notes = [w for w in r.summary.warnings if "cannot map files in" in w]
    assert len(notes) == 1 and "No space left on device" in notes[0], r.summary.warnings
    pd.testing.assert_frame_equal(r.traces, mem.traces, check_dtype=False, rtol=0, atol=0)
    assert r.summary.commands == mem.summary.commands


@pytest.mark.parametrize("source", ["mocap", "detections"])
def test_traces_written_while_replaying_equal_the_in_memory_ones(flight_files, tmp_path,
                                                                 monkeypatch, source):
    """With out_dir the input streams are file-backed (quadlog._spill, released after every
    block of steps), the rows go to traces.parquet (a row group per segment) and the summary
    is computed from the file's columns: the traces and the summary equal those of the
    in-memory replay (out_dir=None)."""
    import pyarrow.parquet as pq

    import quadlog._spill as spill_mod
    import quadlog.replay.api as api
    import quadlog.replay.loop as loop
    import quadlog.replay.sink as sink

    files, cfg = flight_files
    mem = replay(files["mcap"], config=cfg, state_source=source)
    monkeypatch.setattr(loop, "CHUNK_ROWS", 24)  # the loop hands over rows 24 at a time
    monkeypatch.setattr(sink, "SEGMENT_ROWS", 64)
    spills = []

    class Counting(spill_mod.Spill):
        def __init__(self, *a, **k):
            super().__init__(*a, release_every=1, **k)  # released after every batch
            spills.append(self)

    monkeypatch.setattr(api, "Spill", Counting)
    disk = replay(files["mcap"], config=cfg, state_source=source, out_dir=tmp_path / "rep",
                  report=False)
    assert len(spills) == 1 and spills[0].n_files > 20 and spills[0].note is None
    got = pq.ParquetFile(tmp_path / "rep" / "traces.parquet")
    assert got.metadata.num_row_groups >= len(mem.traces) // 64 > 1
    assert disk._traces is None  # not held in memory: read from the file on first use
    pd.testing.assert_frame_equal(disk.traces, mem.traces, check_dtype=False, rtol=0, atol=0)
    a, b = mem.summary.to_dict(), disk.summary.to_dict()
    a.pop("created_utc"), b.pop("created_utc")
    assert a == b
    assert (tmp_path / "rep" / "replay.mcap").stat().st_size > 0
