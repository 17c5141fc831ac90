"""replay.mcap and whatif.mcap place the bodies for Foxglove's 3D panel: /tf (tf2_msgs/TFMessage,
world -> base_link and world -> target) and PoseStamped topics with frame_id "world", in ENU.

Finding: the overlays carried the replay's signals (/quadlog/world, /quadlog/body, ...) but no
pose and no transform, so Foxglove's 3D panel had nothing to draw, and nothing in the file said
which pose was whose in which frame. The transforms are checked here against the logged mocap
poses converted to ENU by hand (x_enu = y_ned, y_enu = x_ned, z_enu = -z_ned; the attitude
R_enu_flu = T_W R_ned_frd T_B as the quaternion product q_W q q_B), not by quadlog's own
conversion.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from quadlog.bagio import LogWriter
from quadlog.bagio.msgdefs import MsgFactory
from quadlog.bagio.ros_types import TF_MSGTYPE, TfSerializer
from quadlog.cli.main import run
from quadlog.geometry import so3

#: T_W (ENU <-> NED) is the half turn about (x + y)/sqrt 2, T_B (FLU <-> FRD) about x
Q_W = np.array([1 / math.sqrt(2), 1 / math.sqrt(2), 0.0, 0.0])
Q_B = np.array([1.0, 0.0, 0.0, 0.0])


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def ned_pose_to_enu(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The independent conversion: position (y, x, -z), attitude q_W q q_B."""
    return np.array([p[1], p[0], -p[2]]), qmul(qmul(Q_W, q), Q_B)


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return abs(abs(float(np.dot(a, b))) - 1.0) < tol  # q and -q are one attitude


def decoded(path: Path, topics: list[str]) -> dict[str, list]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {t: [] for t in topics}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, ch, _, msg in reader.iter_decoded_messages(topics=topics):
            out[ch.topic].append(msg)
    return out


def stamp(h) -> int:
    return h.stamp.sec * 10**9 + h.stamp.nanosec


def xyz(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def xyzw(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w])


# -- the wire format ------------------------------------------------------------------------


@pytest.mark.parametrize("parent", ["world", "w", "world_ned", "abcd"])
@pytest.mark.parametrize("children", [["base_link", "target"], ["a", "bc", "target_frd"]])
def test_tf_bytes_are_rosbags_cdr(parent: str, children: list[str]) -> None:
    """The fast TFMessage serialiser writes rosbags' own CDR bytes, for every combination of
    present transforms and frame ids of every alignment."""
    f = MsgFactory(2)
    T = f.ts.types
    rng = np.random.default_rng(0)
    ser = TfSerializer(parent, children)
    for present in range(1, 2 ** len(children)):
        tfs = [rng.normal(size=7).tolist() if present >> k & 1 else None
               for k in range(len(children))]
        st = int(rng.integers(0, 2**40))
        ref = T[TF_MSGTYPE](transforms=[
            T["geometry_msgs/msg/TransformStamped"](
                header=f.header(st, parent), child_frame_id=c,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=f.vector3(np.array(t[:3])),
                    rotation=f.quaternion(np.array(t[3:]))))
            for c, t in zip(children, tfs, strict=True) if t is not None])
        assert ser.serialize(st, tfs) == bytes(f.ts.serialize_cdr(ref, TF_MSGTYPE))
    # a row with no finite transform is no message
    assert ser.rows(np.array([5]), [np.full((1, 7), np.nan)] * len(children)) == [None]


# -- replay.mcap ----------------------------------------------------------------------------


def _pose_log(path: Path, frames: str, rate: float = 50.0, seconds: float = 2.0) -> Path:
    """Mocap poses of both bodies only, turning and moving (the vehicle rolls, pitches and
    yaws), written in ``frames``."""
    n = int(rate * seconds)
    with LogWriter(path, fmt="mcap", frames=frames) as w:
        for k in range(n):
            t, u = 10**9 + int(k * 1e9 / rate), k / rate
            w.pose("mocap_vehicle", t, np.array([0.3 + 0.1 * u, -0.2 + 0.05 * u, -2.0 + 0.3 * u]),
                   so3.exp_so3(np.array([0.05 * np.sin(u), -0.04 * np.cos(2 * u), 0.3 + 0.2 * u])))
            w.pose("mocap_target", t, np.array([0.25 * u, 0.02 * np.sin(u), 0.0]),
                   so3.exp_so3(np.array([0.0, 0.0, -0.5 + 0.1 * u])))
    return path


@pytest.mark.parametrize("log_frames", ["ned_frd", "enu_flu"])
def test_replay_tf_is_the_logged_mocap_in_enu(tmp_path: Path, log_frames: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    log = _pose_log(tmp_path / "poses.mcap", log_frames)
    cfg = tmp_path / "frames.toml"
    cfg.write_text(f'[topics]\nframes = "{log_frames}"\n')
    out = tmp_path / "out"
    code = run(["replay", str(log), "-c", str(cfg), "-s", "mocap", "--rate", "50", "-q",
                "-o", str(out), "--no-report"])
    assert code == 0, capsys.readouterr().err
    logged = decoded(log, ["/mocap/quadrotor/pose", "/mocap/target/pose"])
    got = decoded(out / "replay.mcap", ["/tf", "/quadlog/vehicle_pose", "/quadlog/target_pose"])

    def in_enu(m) -> tuple[np.ndarray, np.ndarray]:
        p, q = xyz(m.pose.position), xyzw(m.pose.orientation)
        return ned_pose_to_enu(p, q) if log_frames == "ned_frd" else (p, q)

    want = {"base_link": {stamp(m.header): in_enu(m) for m in logged["/mocap/quadrotor/pose"]},
            "target": {stamp(m.header): in_enu(m) for m in logged["/mocap/target/pose"]}}
    checked = {"base_link": 0, "target": 0}
    for msg in got["/tf"]:
        assert {t.child_frame_id for t in msg.transforms} == {"base_link", "target"}
        for t in msg.transforms:
            assert t.header.frame_id == "world"
            ref = want[t.child_frame_id].get(stamp(t.header))
            if ref is None:
                continue
            np.testing.assert_allclose(xyz(t.transform.translation), ref[0], atol=1e-9)
            assert same_rotation(xyzw(t.transform.rotation), ref[1])
            checked[t.child_frame_id] += 1
    # the replay steps are the poses' stamps: every logged pose is checked (the first aside,
    # which has no velocity yet)
    n_log = len(logged["/mocap/quadrotor/pose"])
    assert min(checked.values()) >= n_log - 2
    # the PoseStamped topics carry the same poses, in frame "world"
    for topic, child in (("/quadlog/vehicle_pose", "base_link"), ("/quadlog/target_pose",
                                                                  "target")):
        assert len(got[topic]) == len(got["/tf"])
        for m in got[topic]:
            assert m.header.frame_id == "world"
            ref = want[child].get(stamp(m.header))
            if ref is not None:
                np.testing.assert_allclose(xyz(m.pose.position), ref[0], atol=1e-9)
                assert same_rotation(xyzw(m.pose.orientation), ref[1])
    # the metadata says whose poses they are
    from test_overlay_metadata import mcap_metadata

    meta = mcap_metadata(out / "replay.mcap")["quadlog"]
    assert meta["poses"].startswith("mocap, interpolated to the replay steps")
    assert "/tf: world -> base_link, world -> target" in meta["poses.topics"]


def test_every_replay_output_names_its_frames(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """summary.json, traces.parquet and the report's header say the paper's frames (z down),
    beside replay.mcap's record (ENU): nothing is left to guess from the numbers."""
    import json

    import pyarrow.parquet as pq

    from quadlog.report.sections import _header

    log = _pose_log(tmp_path / "poses.mcap", "enu_flu", seconds=1.0)
    out = tmp_path / "out"
    assert run(["replay", str(log), "-s", "mocap", "--rate", "50", "-q", "-o", str(out),
                "--no-report", "--no-overlay"]) == 0, capsys.readouterr().err
    d = json.loads((out / "summary.json").read_text())
    assert d["frames"]["world"].startswith("the paper's world frame, NED-like") and \
        "z down" in d["frames"]["world"] and d["frames"]["body"].startswith("FRD")
    meta = pq.read_schema(out / "traces.parquet").metadata
    assert json.loads(meta[b"quadlog.frames"]) == d["frames"]
    assert "<dt>Frames</dt><dd>the paper's: world z down" in _header(d, 1)


def test_an_overlay_without_poses_has_no_tf(tmp_path: Path) -> None:
    from quadlog.bagio.overlay import write_overlay

    tr = pd.DataFrame({"stamp_ns": np.arange(3, dtype=np.int64) * 10**7 + 10**9,
                       "h": [0.1, 0.2, 0.3]})
    stats = write_overlay(tmp_path / "o.mcap", tr)
    assert "/tf" not in stats.written and "/quadlog/vehicle_pose" not in stats.written


# -- whatif.mcap ----------------------------------------------------------------------------


def _run(name: str, role: str, stamps: np.ndarray, shift: float) -> SimpleNamespace:
    n = len(stamps)
    u = np.arange(n) / 100.0
    R = so3.exp_so3(np.column_stack([0.1 * np.sin(u), 0.05 * u, 0.4 + shift + 0.3 * u]))
    tr = {"stamp_ns": stamps, "f": np.full(n, 15.0), "f_applied": np.full(n, 15.0),
          "clearance_true_m": np.full(n, 0.1)}
    for i, a in enumerate("xyz"):
        tr[f"p_vehicle_{a}"] = np.array([0.1 + shift, -0.3, -1.5])[i] + 0.1 * u * (i + 1)
        tr[f"p_target_{a}"] = np.array([0.2 * u, 0.01 * u, 0.0 * u])[i]
        tr[f"s_true_{a}"] = tr[f"p_vehicle_{a}"] - tr[f"p_target_{a}"]
        tr[f"tau_{a}"] = tr[f"tau_applied_{a}"] = np.zeros(n)
    for i in range(3):
        for j in range(3):
            tr[f"R_{i}{j}"] = R[:, i, j]
    return SimpleNamespace(name=name, role=role, status="ok", config_hash="abc",
                           verdicts={"overall": {"status": "pass"}}, traces=pd.DataFrame(tr))


def test_whatif_tf_is_each_run_in_enu(tmp_path: Path) -> None:
    from quadlog.whatif.outputs import write_overlay

    stamps = 10**9 + np.arange(50, dtype=np.int64) * 10**7
    base, cand = _run("baseline", "baseline", stamps, 0.0), _run("off", "candidate",
                                                                  stamps[:30], 0.5)
    res = SimpleNamespace(log={"path": "x.mcap"}, baseline=base, candidates=[cand],
                          runs=[base, cand])
    write_overlay(tmp_path / "whatif.mcap", res)
    got = decoded(tmp_path / "whatif.mcap", ["/tf", "/quadlog/whatif/target",
                                             "/quadlog/whatif/off/pose"])
    assert len(got["/tf"]) == len(stamps)
    seen = {"baseline/base_link": 0, "off/base_link": 0, "target": 0}
    for msg in got["/tf"]:
        for t in msg.transforms:
            assert t.header.frame_id == "world"
            run_ = {"baseline/base_link": base, "off/base_link": cand}.get(t.child_frame_id)
            k = int(np.searchsorted(stamps, stamp(t.header)))
            if run_ is None:  # the target: its position, the world's axes
                p = np.array([base.traces[f"p_target_{a}"][k] for a in "xyz"])
                np.testing.assert_allclose(xyz(t.transform.translation),
                                           [p[1], p[0], -p[2]], atol=1e-12)
                assert same_rotation(xyzw(t.transform.rotation), np.array([0, 0, 0, 1.0]))
            else:
                row = run_.traces.iloc[k]
                p = np.array([row[f"p_vehicle_{a}"] for a in "xyz"])
                R = np.array([[row[f"R_{i}{j}"] for j in range(3)] for i in range(3)])
                ref_p, ref_q = ned_pose_to_enu(p, so3.matrix_to_quat_xyzw(R))
                np.testing.assert_allclose(xyz(t.transform.translation), ref_p, atol=1e-12)
                assert same_rotation(xyzw(t.transform.rotation), ref_q)
            seen[t.child_frame_id] += 1
    # the candidate stopped after 30 steps: its frame is not on the later messages
    assert seen == {"baseline/base_link": 50, "off/base_link": 30, "target": 50}
    assert len(got["/quadlog/whatif/off/pose"]) == 30
    assert all(m.header.frame_id == "world" for m in got["/quadlog/whatif/target"])
    from test_overlay_metadata import mcap_metadata

    meta = mcap_metadata(tmp_path / "whatif.mcap")["quadlog"]
    assert "world -> <run>/base_link per run" in meta["poses.topics"]
